/// \file test_rank_update.cpp
/// Issue 16: the main filter's covariance update P -= W W^T with the AVX2 + FMA build of the
/// rank update (libdekf_backend_avx2.so) agrees with the baseline one, touches the lower
/// triangle only, and the switch between them works.

#include <gtest/gtest.h>

#include <random>

#include "simd/RankUpdate.h"

namespace dekf::backend
{
namespace
{
Eigen::MatrixXd randomMatrix(Eigen::Index rows, Eigen::Index cols, uint32_t seed)
{
    std::mt19937 rng(seed);
    std::normal_distribution<double> n(0.0, 1.0);
    Eigen::MatrixXd M(rows, cols);
    for (Eigen::Index j = 0; j < cols; ++j)
        for (Eigen::Index i = 0; i < rows; ++i) M(i, j) = n(rng);
    return M;
}

/// P (n x n, inside a larger buffer as EkfSlam keeps it) after P -= Wt^T Wt on the given path.
Eigen::MatrixXd updated(bool simd, const Eigen::MatrixXd& P0, const Eigen::MatrixXd& Wt)
{
    const bool was = simd::setRankUpdateSimd(simd);
    Eigen::MatrixXd buf = Eigen::MatrixXd::Constant(P0.rows() + 7, P0.cols() + 7, 42.0);
    buf.topLeftCorner(P0.rows(), P0.cols()) = P0;
    simd::lowerRankUpdate(buf.topLeftCorner(P0.rows(), P0.cols()), Wt, -1.0);
    simd::setRankUpdateSimd(was);
    // Outside the block: untouched.
    EXPECT_TRUE((buf.rightCols(7).array() == 42.0).all());
    EXPECT_TRUE((buf.bottomRows(7).array() == 42.0).all());
    return buf.topLeftCorner(P0.rows(), P0.cols());
}
}  // namespace

TEST(RankUpdate, SimdAndBaselineAgreeOnTheLowerTriangle)
{
    for (const auto& [n, m] : {std::pair<Eigen::Index, Eigen::Index>{3, 2}, {57, 9}, {600, 108}})
    {
        const Eigen::MatrixXd A = randomMatrix(n, n, 1);
        const Eigen::MatrixXd P0 = A * A.transpose() + Eigen::MatrixXd::Identity(n, n);
        const Eigen::MatrixXd Wt = 0.05 * randomMatrix(m, n, 2);
        const Eigen::MatrixXd expected = P0 - Wt.transpose() * Wt;
        const Eigen::MatrixXd base = updated(false, P0, Wt);
        const Eigen::MatrixXd fast = updated(true, P0, Wt);
        const Eigen::MatrixXd lower_expected = expected.triangularView<Eigen::Lower>();
        const double scale = expected.cwiseAbs().maxCoeff();
        EXPECT_LE((Eigen::MatrixXd(base.triangularView<Eigen::Lower>()) - lower_expected)
                      .cwiseAbs()
                      .maxCoeff(),
                  1e-13 * scale)
            << "n = " << n;
        EXPECT_LE((Eigen::MatrixXd(fast.triangularView<Eigen::Lower>()) - lower_expected)
                      .cwiseAbs()
                      .maxCoeff(),
                  1e-13 * scale)
            << "n = " << n;
        // The strict upper triangle is left as it was (EkfSlam mirrors the lower one on demand).
        const Eigen::MatrixXd up0 = P0.triangularView<Eigen::StrictlyUpper>();
        EXPECT_EQ(Eigen::MatrixXd(base.triangularView<Eigen::StrictlyUpper>()), up0);
        EXPECT_EQ(Eigen::MatrixXd(fast.triangularView<Eigen::StrictlyUpper>()), up0);
    }
}

TEST(RankUpdate, SwitchReportsThePathInUse)
{
    const bool was = simd::setRankUpdateSimd(false);
    EXPECT_FALSE(simd::rankUpdateSimd());
    simd::setRankUpdateSimd(true);
#if defined(__x86_64__)
    // On by request only where the CPU has AVX2 and FMA.
    EXPECT_EQ(simd::rankUpdateSimd(),
              __builtin_cpu_supports("avx2") != 0 && __builtin_cpu_supports("fma") != 0);
#endif
    simd::setRankUpdateSimd(was);
}
}  // namespace dekf::backend
