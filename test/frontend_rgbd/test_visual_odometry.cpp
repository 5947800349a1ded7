/// Issue 11: frame-to-frame visual odometry (VisualOdometry) on synthetic matched point sets
/// with known motion: accuracy, outliers, an honest covariance (NEES in the chi-square band),
/// failures that say why, and the planar robot motion it gives.

#include <dekf/core/Trajectory.h>
#include <dekf/frontend/rgbd/VisualOdometry.h>
#include <gtest/gtest.h>

#include <cmath>
#include <random>

namespace dekf::frontend
{
namespace
{
Eigen::Isometry3d motion(double rx, double ry, double rz, double tx, double ty, double tz)
{
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.linear() = (Eigen::AngleAxisd(rz, Eigen::Vector3d::UnitZ()) *
                  Eigen::AngleAxisd(ry, Eigen::Vector3d::UnitY()) *
                  Eigen::AngleAxisd(rx, Eigen::Vector3d::UnitX()))
                     .toRotationMatrix();
    T.translation() = Eigen::Vector3d(tx, ty, tz);
    return T;
}

/// Two frames seeing `n` points of a room 1-4 m in front of the camera; the current camera is
/// at T_prev_cur in the previous one. Depth-dependent noise as the frontend's model
/// (sigma_z = k z^2, lateral from a pixel at fx = 525). `outliers` of the current points are
/// replaced by random ones. Descriptors are distinct random vectors, shared by both frames.
std::pair<VoFrame, VoFrame> framePair(const Eigen::Isometry3d& T_prev_cur, int n, int outliers,
                                      std::mt19937_64& rng)
{
    std::uniform_real_distribution<double> U(-1.0, 1.0);
    std::normal_distribution<double> G(0.0, 1.0);
    VoFrame a, b;
    a.descriptors.create(n, 64, CV_32F);
    b.descriptors.create(n, 64, CV_32F);
    auto noisy = [&](const Eigen::Vector3d& p, Eigen::Matrix3d& C)
    {
        const double z = p.z();
        const double sl = z / 525.0, sz = 0.0028 * z * z;
        C = Eigen::Vector3d(sl * sl, sl * sl, sz * sz).asDiagonal();
        return Eigen::Vector3d(p.x() + sl * G(rng), p.y() + sl * G(rng), p.z() + sz * G(rng));
    };
    for (int i = 0; i < n; ++i)
    {
        const double z = 2.5 + 1.5 * U(rng);
        const Eigen::Vector3d pw(U(rng) * 0.6 * z, U(rng) * 0.45 * z, z);  // in the previous cam
        Eigen::Matrix3d Ca, Cb;
        a.p.push_back(noisy(pw, Ca));
        a.cov.push_back(Ca);
        Eigen::Vector3d pc = T_prev_cur.inverse() * pw;
        if (i < outliers) pc = Eigen::Vector3d(U(rng) * 2, U(rng) * 1.5, 2.5 + 1.5 * U(rng));
        b.p.push_back(noisy(pc, Cb));
        b.cov.push_back(Cb);
        for (int k = 0; k < 64; ++k)
        {
            const float v = static_cast<float>(U(rng));
            a.descriptors.at<float>(i, k) = v;
            b.descriptors.at<float>(i, k) = v + 0.01f * static_cast<float>(G(rng));
        }
    }
    return {a, b};
}

/// Error of an estimate as the left perturbation (rotation vector, translation).
Eigen::Matrix<double, 6, 1> errorOf(const Eigen::Isometry3d& est, const Eigen::Isometry3d& truth)
{
    const Eigen::Isometry3d E = est * truth.inverse();
    Eigen::Matrix<double, 6, 1> e;
    const Eigen::AngleAxisd aa(E.linear());
    e.head<3>() = aa.axis() * aa.angle();
    e.tail<3>() = E.translation();
    return e;
}
}  // namespace

TEST(VisualOdometry, RecoversAKnownMotionWithOutliers)
{
    std::mt19937_64 rng(3);
    const Eigen::Isometry3d truth = motion(0.01, -0.03, 0.005, 0.04, -0.01, 0.08);
    const auto [a, b] = framePair(truth, 300, 90, rng);  // 30 % outliers
    const VisualOdometry vo;
    const VoEstimate e = vo.estimate(a, b, 1);
    ASSERT_TRUE(e.ok) << e.why;
    EXPECT_EQ(e.matches, 300u);
    EXPECT_GE(e.inliers, 200u);
    EXPECT_LE(e.inliers, 215u);  // the outliers are out
    const auto err = errorOf(e.T_prev_cur, truth);
    EXPECT_LT(err.head<3>().norm() * 180 / M_PI, 0.2);
    EXPECT_LT(err.tail<3>().norm(), 0.005);
    // Deterministic for a given seed.
    const VoEstimate e2 = vo.estimate(a, b, 1);
    EXPECT_TRUE(e2.T_prev_cur.isApprox(e.T_prev_cur, 0));
}

TEST(VisualOdometry, CovarianceIsConsistent)
{
    // NEES of the 6-DoF error over many trials lies in the 95 % chi-square band of its mean.
    std::mt19937_64 rng(11);
    const VisualOdometry vo;
    const int trials = 200;
    double nees_sum = 0;
    int ok = 0;
    for (int k = 0; k < trials; ++k)
    {
        const Eigen::Isometry3d truth = motion(0.02 * std::sin(k), 0.03 * std::cos(k), 0.01,
                                               0.05 * std::cos(k), 0.01, 0.1 * std::sin(k));
        const auto [a, b] = framePair(truth, 150, 20, rng);
        const VoEstimate e = vo.estimate(a, b, static_cast<uint64_t>(k));
        if (!e.ok) continue;
        ++ok;
        const auto err = errorOf(e.T_prev_cur, truth);
        nees_sum += err.dot(e.cov.ldlt().solve(err));
    }
    ASSERT_EQ(ok, trials);
    const double mean = nees_sum / ok;
    const double lo = core::chi2Quantile(0.025, 6.0 * ok) / ok;
    const double hi = core::chi2Quantile(0.975, 6.0 * ok) / ok;
    std::printf("visual odometry NEES mean %.2f over %d trials (band %.2f..%.2f, 6 DoF)\n", mean,
                ok, lo, hi);
    EXPECT_GT(mean, lo);
    EXPECT_LT(mean, hi);
}

TEST(VisualOdometry, FailsWithAReason)
{
    std::mt19937_64 rng(5);
    const VisualOdometry vo;
    // Too few matches.
    {
        const auto [a, b] = framePair(motion(0, 0, 0, 0.05, 0, 0), 8, 0, rng);
        const VoEstimate e = vo.estimate(a, b, 0);
        EXPECT_FALSE(e.ok);
        EXPECT_NE(e.why.find("matches"), std::string::npos) << e.why;
    }
    // No consistent motion: every current point is random.
    {
        const auto [a, b] = framePair(motion(0, 0, 0, 0.05, 0, 0), 200, 200, rng);
        const VoEstimate e = vo.estimate(a, b, 0);
        EXPECT_FALSE(e.ok);
        EXPECT_TRUE(e.why.find("inliers") != std::string::npos ||
                    e.why.find("no consistent rigid motion") != std::string::npos)
            << e.why;
    }
    // Empty frames (no features): no crash, no estimate.
    {
        VoFrame a, b;
        EXPECT_FALSE(vo.estimate(a, b, 0).ok);
    }
}

TEST(VisualOdometry, PlanarRobotMotionFromTheCamera)
{
    // A camera 0.8 m up, looking forward and 10 degrees down, on a robot that drives 0.1 m and
    // turns 5 degrees: the camera motion maps back to exactly that planar motion.
    Eigen::Isometry3d T_rc = Eigen::Isometry3d::Identity();
    Eigen::Matrix3d R0;  // optical (x right, y down, z forward) in the robot (x fwd, y left, z up)
    R0 << 0, 0, 1, -1, 0, 0, 0, -1, 0;
    T_rc.linear() = Eigen::AngleAxisd(10 * M_PI / 180, Eigen::Vector3d::UnitY()) * R0;
    T_rc.translation() = Eigen::Vector3d(0.1, 0.02, 0.8);
    const Eigen::Isometry3d T_robot = motion(0, 0, 5 * M_PI / 180, 0.1, 0.004, 0);
    const Eigen::Isometry3d T_cam = T_rc.inverse() * T_robot * T_rc;
    Eigen::Matrix<double, 6, 6> C = Eigen::Matrix<double, 6, 6>::Zero();
    C.diagonal() << 1e-6, 2e-6, 3e-6, 1e-6, 1e-6, 4e-6;
    const PlanarMotion pm = planarRobotMotion(T_rc, T_cam, C);
    EXPECT_NEAR(pm.delta.x(), 0.1, 1e-9);
    EXPECT_NEAR(pm.delta.y(), 0.004, 1e-9);
    EXPECT_NEAR(pm.delta.z(), 5 * M_PI / 180, 1e-9);
    EXPECT_NEAR(pm.T_robot.translation().z(), 0, 1e-9);
    // The covariance: symmetric positive definite, and its yaw variance is the camera rotation
    // variance about the robot's vertical axis (the optical frame's -y, tilted by 10 deg).
    EXPECT_TRUE(pm.cov.isApprox(pm.cov.transpose()));
    EXPECT_GT(pm.cov.ldlt().vectorD().minCoeff(), 0);
    const Eigen::Vector3d up_in_cam = T_rc.linear().transpose() * Eigen::Vector3d::UnitZ();
    EXPECT_NEAR(pm.cov(2, 2), up_in_cam.dot(C.topLeftCorner<3, 3>() * up_in_cam), 1e-12);
}

}  // namespace dekf::frontend
