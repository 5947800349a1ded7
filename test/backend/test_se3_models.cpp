// Issue 13: the 6-DoF pose's Jacobians match central differences taken through the same
// perturbations the filter uses (Se3Models.h): delta_t additive in the world, delta_theta on
// the right, increment errors (e_t additive, e_phi on the right).
#include <dekf/backend/Se3Models.h>
#include <gtest/gtest.h>

#include "JacobianCheck.h"

#include <functional>
#include <random>

using namespace dekf::backend;
using Eigen::MatrixXd;
using Eigen::VectorXd;

namespace
{
constexpr double kH = 1e-6;

/// Central differences of f(e) at e = 0, with f's outputs compared through `minus`.
MatrixXd numericJacobian(int n_in, const std::function<VectorXd(const VectorXd&)>& f)
{
    const VectorXd f0 = f(VectorXd::Zero(n_in));
    MatrixXd J(f0.size(), n_in);
    for (int i = 0; i < n_in; ++i)
    {
        VectorXd a = VectorXd::Zero(n_in), b = VectorXd::Zero(n_in);
        a[i] = kH;
        b[i] = -kH;
        J.col(i) = (f(a) - f(b)) / (2 * kH);
    }
    return J;
}

using dekf::test::expectJacobianClose;

const mrpt::poses::CPose3D kCamera(0.12, -0.05, 0.4, -90.0 * M_PI / 180, 0.0, -100.0 * M_PI / 180);
}  // namespace

class Se3Jacobians : public ::testing::TestWithParam<int>
{
   protected:
    std::mt19937 rng{static_cast<unsigned>(GetParam())};
    double u(double a, double b) { return std::uniform_real_distribution<double>(a, b)(rng); }
    Vec3 v3(double a) { return Vec3(u(-a, a), u(-a, a), u(-a, a)); }
    /// Any orientation, including upside down and yaw near pi.
    Pose3 randomPose()
    {
        Pose3 p = Pose3::Identity();
        p.linear() = expSO3(v3(M_PI));
        p.translation() = v3(10);
        return p;
    }
};

TEST_P(Se3Jacobians, ComposeSe3)
{
    const Pose3 x = randomPose();
    Vec6 du;
    du << v3(0.5), v3(0.4);
    Mat6 F_x, F_u;
    const Pose3 x1 = composeSe3(x, du, &F_x, &F_u);
    expectJacobianClose(F_x,
                        numericJacobian(6,
                                        [&](const VectorXd& e) -> VectorXd
                                        { return localSe3(x1, composeSe3(retractSe3(x, e), du)); }),
                        "F_x");
    expectJacobianClose(F_u,
                        numericJacobian(6,
                                        [&](const VectorXd& e) -> VectorXd
                                        {
                                            // The increment's own error: translation added,
                                            // rotation on the right.
                                            Vec6 ue = du;
                                            ue.head<3>() += e.head<3>();
                                            const Pose3 xe = composeSe3(x, ue);
                                            Pose3 out = xe;
                                            out.linear() = xe.linear() * expSO3(e.tail<3>());
                                            return localSe3(x1, out);
                                        }),
                        "F_u");
}

TEST_P(Se3Jacobians, PointInSensor)
{
    const Pose3 x = randomPose();
    const Vec3 l = x * (kCamera.getRotationMatrix().asEigen() * Vec3(u(-1, 1), u(-1, 1), u(1, 4)) +
                        Vec3(kCamera.x(), kCamera.y(), kCamera.z()));
    Mat36 H_x;
    Mat3 H_l;
    pointInSensorSe3(x, l, kCamera, &H_x, &H_l);
    expectJacobianClose(H_x,
                        numericJacobian(6,
                                        [&](const VectorXd& e) -> VectorXd
                                        { return pointInSensorSe3(retractSe3(x, e), l, kCamera); }),
                        "H_x");
    expectJacobianClose(
        H_l,
        numericJacobian(
            3, [&](const VectorXd& e) -> VectorXd { return pointInSensorSe3(x, l + e, kCamera); }),
        "H_l");
}

TEST_P(Se3Jacobians, PointInSensorInverse)
{
    const Pose3 x = randomPose();
    const Vec3 z(u(-1, 1), u(-1, 1), u(0.5, 5));
    Mat36 G_x;
    Mat3 G_z;
    const Vec3 p = pointInSensorSe3Inverse(x, z, kCamera, &G_x, &G_z);
    EXPECT_LT((pointInSensorSe3(x, p, kCamera) - z).norm(), 1e-9);
    expectJacobianClose(
        G_x,
        numericJacobian(6,
                        [&](const VectorXd& e) -> VectorXd
                        { return pointInSensorSe3Inverse(retractSe3(x, e), z, kCamera); }),
        "G_x");
    expectJacobianClose(G_z,
                        numericJacobian(3,
                                        [&](const VectorXd& e) -> VectorXd
                                        { return pointInSensorSe3Inverse(x, z + e, kCamera); }),
                        "G_z");
}

TEST_P(Se3Jacobians, ResetJacobian)
{
    // Folding delta into the pose: the old error e (about x) becomes G e about x (+) delta.
    const Pose3 x = randomPose();
    Vec6 d;
    d << v3(0.2), v3(0.05);
    const Pose3 xd = retractSe3(x, d);
    const MatrixXd J = numericJacobian(
        6, [&](const VectorXd& e) -> VectorXd { return localSe3(xd, retractSe3(x, d + Vec6(e))); });
    // First order in delta_theta: compare with a tolerance of its square.
    const double tol = 0.05 * 0.05;
    EXPECT_LT((resetJacobianSe3(d) - J).cwiseAbs().maxCoeff(), tol) << J;
    EXPECT_GT((Mat6::Identity() - J).cwiseAbs().maxCoeff(),
              10 * (resetJacobianSe3(d) - J).cwiseAbs().maxCoeff())
        << "the reset Jacobian should be closer than the identity";
}

INSTANTIATE_TEST_SUITE_P(RandomPoses, Se3Jacobians, ::testing::Range(1, 21));

TEST(Se3Models, PlanarPoseAndMrptAgree)
{
    const Vec3 x(1.5, -2.0, 2.8);
    const mrpt::poses::CPose3D T(1.5, -2.0, 0.0, 2.8, 0.0, 0.0);
    const Vec3 p(0.3, 4.0, 1.2);
    // The same world point seen from the planar pose through both models.
    EXPECT_LT(
        (pointInSensorSe3(poseFromPlanar(x), p, kCamera) - pointInSensor(x, p, kCamera)).norm(),
        1e-12);
    EXPECT_LT((toPose3(T).matrix() - poseFromPlanar(x).matrix()).cwiseAbs().maxCoeff(), 1e-12);
}

TEST(Se3Models, LogInvertsExpUpToPi)
{
    for (const double a : {0.0, 1e-9, 0.3, 2.0, 3.1})
    {
        const Vec3 w = a * Vec3(1, -2, 0.5).normalized();
        EXPECT_LT((logSO3(expSO3(w)) - w).norm(), 1e-9) << a;
    }
}
