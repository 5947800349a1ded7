// Issue 2: every analytic Jacobian of the motion and observation models matches central
// differences (GTSAM-style checks that fail on a mismatch).
#include <dekf/backend/Models.h>
#include <gtest/gtest.h>

#include "JacobianCheck.h"

#include <functional>
#include <random>

using namespace dekf::backend;
using Eigen::MatrixXd;
using Eigen::VectorXd;

namespace
{
/// Central-difference Jacobian of f at x.
MatrixXd numericJacobian(const std::function<VectorXd(const VectorXd&)>& f, const VectorXd& x,
                         bool wrap_last_output_angle = false, int angle_row = -1)
{
    const double h = 1e-6;
    const VectorXd f0 = f(x);
    MatrixXd J(f0.size(), x.size());
    for (Eigen::Index i = 0; i < x.size(); ++i)
    {
        VectorXd a = x, b = x;
        a[i] += h;
        b[i] -= h;
        VectorXd d = f(a) - f(b);
        if (wrap_last_output_angle && angle_row >= 0) d[angle_row] = wrapAngle(d[angle_row]);
        J.col(i) = d / (2 * h);
    }
    return J;
}

using dekf::test::expectJacobianClose;

const mrpt::poses::CPose3D kCamera(0.12, -0.05, 0.4, -90.0 * M_PI / 180, 0.0, -100.0 * M_PI / 180);
}  // namespace

class ModelJacobians : public ::testing::TestWithParam<int>
{
   protected:
    std::mt19937 rng{static_cast<unsigned>(GetParam())};
    double u(double a, double b) { return std::uniform_real_distribution<double>(a, b)(rng); }
    Vec3 randomPose() { return Vec3(u(-10, 10), u(-10, 10), u(-M_PI, M_PI)); }
};

TEST_P(ModelJacobians, ComposePose)
{
    const Vec3 x = randomPose(), du(u(-1, 1), u(-1, 1), u(-0.5, 0.5));
    Mat3 F_x, F_u;
    composePose(x, du, &F_x, &F_u);
    expectJacobianClose(
        F_x,
        numericJacobian([&](const VectorXd& v) -> VectorXd { return composePose(v, du); }, x, true,
                        2),
        "F_x");
    expectJacobianClose(
        F_u,
        numericJacobian([&](const VectorXd& v) -> VectorXd { return composePose(x, v); }, du, true,
                        2),
        "F_u");
}

TEST_P(ModelJacobians, WheelMotionEq8)
{
    const Vec3 x = randomPose();
    const double b = u(0.3, 1.0), dr = u(-0.3, 0.5), dl = u(-0.3, 0.5);
    Mat3 F_x;
    Mat32 F_w;
    wheelMotion(x, dr, dl, b, &F_x, &F_w);
    expectJacobianClose(
        F_x,
        numericJacobian([&](const VectorXd& v) -> VectorXd { return wheelMotion(v, dr, dl, b); }, x,
                        true, 2),
        "F_x");
    expectJacobianClose(F_w,
                        numericJacobian([&](const VectorXd& w) -> VectorXd
                                        { return wheelMotion(x, w[0], w[1], b); },
                                        Eigen::Vector2d(dr, dl), true, 2),
                        "F_w");
}

TEST_P(ModelJacobians, RangeBearing)
{
    const Vec3 x = randomPose(), s(u(-0.5, 0.5), u(-0.5, 0.5), u(-1, 1));
    const Vec2 l = x.head<2>() + Vec2(u(2, 20), u(-20, 20));
    Mat23 H_x;
    Mat2 H_l;
    rangeBearing(x, l, s, &H_x, &H_l);
    expectJacobianClose(
        H_x,
        numericJacobian([&](const VectorXd& v) -> VectorXd { return rangeBearing(v, l, s); }, x,
                        true, 1),
        "H_x");
    expectJacobianClose(
        H_l,
        numericJacobian([&](const VectorXd& v) -> VectorXd { return rangeBearing(x, v, s); }, l,
                        true, 1),
        "H_l");
}

TEST_P(ModelJacobians, RangeBearingInverse)
{
    const Vec3 x = randomPose(), s(u(-0.5, 0.5), u(-0.5, 0.5), u(-1, 1));
    const Vec2 z(u(1, 30), u(-1.5, 1.5));
    Mat23 G_x;
    Mat2 G_z;
    const Vec2 l = rangeBearingInverse(x, z, s, &G_x, &G_z);
    expectJacobianClose(
        G_x,
        numericJacobian([&](const VectorXd& v) -> VectorXd { return rangeBearingInverse(v, z, s); },
                        x),
        "G_x");
    expectJacobianClose(
        G_z,
        numericJacobian([&](const VectorXd& v) -> VectorXd { return rangeBearingInverse(x, v, s); },
                        z),
        "G_z");
    // Inverse and forward models agree.
    const Vec2 z2 = rangeBearing(x, l, s);
    EXPECT_NEAR(z2[0], z[0], 1e-9);
    EXPECT_NEAR(wrapAngle(z2[1] - z[1]), 0.0, 1e-9);
}

TEST_P(ModelJacobians, PointInSensor)
{
    const Vec3 x = randomPose();
    const Vec3 p(u(-10, 10), u(-10, 10), u(0, 2));
    Mat3 H_x, H_l;
    pointInSensor(x, p, kCamera, &H_x, &H_l);
    expectJacobianClose(
        H_x,
        numericJacobian([&](const VectorXd& v) -> VectorXd { return pointInSensor(v, p, kCamera); },
                        x),
        "H_x");
    expectJacobianClose(
        H_l,
        numericJacobian([&](const VectorXd& v) -> VectorXd { return pointInSensor(x, v, kCamera); },
                        p),
        "H_l");
}

TEST_P(ModelJacobians, PointInSensorInverse)
{
    const Vec3 x = randomPose(), z(u(-1, 1), u(-1, 1), u(0.5, 4));
    Mat3 G_x, G_z;
    const Vec3 p = pointInSensorInverse(x, z, kCamera, &G_x, &G_z);
    expectJacobianClose(
        G_x,
        numericJacobian(
            [&](const VectorXd& v) -> VectorXd { return pointInSensorInverse(v, z, kCamera); }, x),
        "G_x");
    expectJacobianClose(
        G_z,
        numericJacobian(
            [&](const VectorXd& v) -> VectorXd { return pointInSensorInverse(x, v, kCamera); }, z),
        "G_z");
    EXPECT_LT((pointInSensor(x, p, kCamera) - z).norm(), 1e-9);
}

TEST(Models, PointInSensorMatchesMrptPoseComposition)
{
    // The 3D model agrees with MRPT's own pose algebra: p_sensor = (T_world_robot (+) T_rs)^-1 p.
    const Vec3 x(1.5, -2.0, 0.7);
    const Vec3 p(3.0, 1.0, 0.8);
    const mrpt::poses::CPose3D T_wr(x[0], x[1], 0, x[2], 0, 0);
    const mrpt::poses::CPose3D T_ws = T_wr + kCamera;
    double lx, ly, lz;
    T_ws.inverseComposePoint(p[0], p[1], p[2], lx, ly, lz);
    const Vec3 z = pointInSensor(x, p, kCamera);
    EXPECT_NEAR(z[0], lx, 1e-12);
    EXPECT_NEAR(z[1], ly, 1e-12);
    EXPECT_NEAR(z[2], lz, 1e-12);
}

TEST(Models, WheelMotionStraightAndTurn)
{
    // Equal travel: straight line. Opposite travel: turn on the spot by (ds_r - ds_l) / b.
    const Vec3 a = wheelMotion(Vec3(1, 2, 0.5), 0.3, 0.3, 0.5);
    EXPECT_NEAR(a[0], 1 + 0.3 * std::cos(0.5), 1e-12);
    EXPECT_NEAR(a[1], 2 + 0.3 * std::sin(0.5), 1e-12);
    EXPECT_NEAR(a[2], 0.5, 1e-12);
    const Vec3 b = wheelMotion(Vec3(1, 2, 0.5), 0.1, -0.1, 0.5);
    EXPECT_NEAR(b[0], 1, 1e-12);
    EXPECT_NEAR(b[2], 0.5 + 0.4, 1e-12);
}

INSTANTIATE_TEST_SUITE_P(RandomPoints, ModelJacobians, ::testing::Range(1, 21));
