#pragma once
/// \file JacobianCheck.h
/// The comparison of an analytic Jacobian with a numerical one, shared by the model tests.
#include <gtest/gtest.h>

#include <Eigen/Core>
#include <algorithm>

namespace dekf::test
{
/// Fails (naming `what`, printing both) unless the two agree to 1e-6 relative to the numerical
/// one's largest entry (absolute below 1).
inline void expectJacobianClose(const Eigen::MatrixXd& analytic, const Eigen::MatrixXd& numeric,
                                const char* what)
{
    ASSERT_EQ(analytic.rows(), numeric.rows()) << what;
    ASSERT_EQ(analytic.cols(), numeric.cols()) << what;
    const double err = (analytic - numeric).cwiseAbs().maxCoeff();
    EXPECT_LT(err, 1e-6 * std::max(1.0, numeric.cwiseAbs().maxCoeff()))
        << what << "\nanalytic:\n"
        << analytic << "\nnumeric:\n"
        << numeric;
}
}  // namespace dekf::test
