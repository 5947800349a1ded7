// Issue 11: TUM RGB-D benchmark metrics on camera trajectories (ATE after SE(3) alignment, RPE
// over 1 s windows), one-to-one timestamp association and pose interpolation.
#include <dekf/core/Trajectory.h>
#include <gtest/gtest.h>

#include <cmath>

using namespace dekf::core;

namespace
{
StampedPose pose(double t, const Eigen::Isometry3d& T)
{
    StampedPose p;
    p.t = t;
    p.p = T.translation();
    p.q = Eigen::Quaterniond(T.rotation());
    return p;
}

Eigen::Isometry3d iso(double x, double y, double z, double yaw, double pitch, double roll)
{
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.linear() = (Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()) *
                  Eigen::AngleAxisd(pitch, Eigen::Vector3d::UnitY()) *
                  Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitX()))
                     .toRotationMatrix();
    T.translation() = Eigen::Vector3d(x, y, z);
    return T;
}

/// A curved 3-D path at 8 Hz for `seconds` (times exact in binary).
Trajectory curvedPath(double seconds)
{
    Trajectory tr;
    for (int k = 0; k <= static_cast<int>(seconds * 8); ++k)
    {
        const double t = 100.0 + 0.125 * k;
        const double s = 0.125 * k;
        tr.push_back(pose(t, iso(std::cos(0.3 * s) * 2, std::sin(0.3 * s) * 2, 0.1 * s, 0.3 * s,
                                 0.05 * std::sin(s), 0.02 * s)));
    }
    return tr;
}
}  // namespace

TEST(CameraMetrics, RigidOffsetGivesZeroAteAndRpe)
{
    const Trajectory gt = curvedPath(5.0);
    const Eigen::Isometry3d offset = iso(3.0, -1.0, 0.5, 1.0, 0.2, -0.3);
    Trajectory est;
    for (const auto& p : gt)
    {
        Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
        T.linear() = p.q.toRotationMatrix();
        T.translation() = p.p;
        est.push_back(pose(p.t, offset * T));
    }
    const auto e = evaluateCameraTrajectory(est, gt, 1e-3);
    EXPECT_EQ(e.pairs, gt.size());
    EXPECT_LT(e.ate_rmse_m, 1e-9);
    EXPECT_LT(e.rpe_trans_m_per_s, 1e-9);
    EXPECT_LT(e.rpe_rot_deg_per_s, 1e-6);
    // 41 poses at 8 Hz: windows start at the first 33; the last 8 have no pose within 10 % of
    // 1 s later (the nearest is 0.875 s or less).
    EXPECT_EQ(e.rpe_windows, 33u);
}

TEST(CameraMetrics, ConstantTranslationDriftGivesItsRate)
{
    // Ground truth moves 0.1 m forward per 0.1 s; the estimate 0.11 m: 0.1 m/s of drift.
    Trajectory gt, est;
    for (int k = 0; k <= 50; ++k)
    {
        const double t = 0.1 * k;
        gt.push_back(pose(t, iso(0.1 * k, 0, 0, 0, 0, 0)));
        est.push_back(pose(t, iso(0.11 * k, 0, 0, 0, 0, 0)));
    }
    const auto e = evaluateCameraTrajectory(est, gt, 1e-3);
    EXPECT_NEAR(e.rpe_trans_m_per_s, 0.1, 1e-9);
    EXPECT_NEAR(e.rpe_rot_deg_per_s, 0.0, 1e-9);
    // ATE of a straight line scaled by 1.1, aligned without scale: residuals 0.01 (k - 25) m.
    double s = 0;
    for (int k = 0; k <= 50; ++k) s += std::pow(0.01 * (k - 25), 2);
    EXPECT_NEAR(e.ate_rmse_m, std::sqrt(s / 51), 1e-9);
}

TEST(CameraMetrics, ConstantRotationDriftGivesItsRate)
{
    // At 8 Hz the estimate rolls 1.25 degrees per frame about the direction of travel (10 deg/s),
    // the truth not.
    Trajectory gt, est;
    for (int k = 0; k <= 24; ++k)
    {
        const double t = 0.125 * k;
        gt.push_back(pose(t, iso(0.05 * k, 0, 0, 0, 0, 0)));
        est.push_back(pose(t, iso(0.05 * k, 0, 0, 0, 0, 1.25 * k * M_PI / 180)));
    }
    const auto e = evaluateCameraTrajectory(est, gt, 1e-3);
    EXPECT_NEAR(e.rpe_rot_deg_per_s, 10.0, 1e-6);
    // The roll is about the direction of travel: no translation error.
    EXPECT_NEAR(e.rpe_trans_m_per_s, 0.0, 1e-9);
    EXPECT_EQ(e.rpe_windows, 17u);  // 25 poses, 8 per window
}

TEST(CameraMetrics, WindowRateUsesItsActualDuration)
{
    // 0.32 s frames: the pose closest to t + 1 s is 0.96 s later (within 10 %), not 1.28 s;
    // the last poses have none within 10 % and start no window.
    Trajectory gt, est;
    for (int k = 0; k <= 10; ++k)
    {
        const double t = 0.32 * k;
        gt.push_back(pose(t, iso(0.32 * k, 0, 0, 0, 0, 0)));
        est.push_back(pose(t, iso(0.352 * k, 0, 0, 0, 0, 0)));
    }
    const auto e = evaluateCameraTrajectory(est, gt, 1e-3);
    EXPECT_NEAR(e.rpe_trans_m_per_s, 0.1, 1e-9);  // 0.096 m over 0.96 s
    EXPECT_EQ(e.rpe_windows, 8u);
}

TEST(CameraMetrics, UnmatchedTimesAreLeftOut)
{
    const Trajectory gt = curvedPath(3.0);
    Trajectory est = gt;
    for (auto& p : est) p.t += 0.05;  // beyond max_dt
    const auto e = evaluateCameraTrajectory(est, gt, 0.01);
    EXPECT_EQ(e.pairs, 0u);
    EXPECT_TRUE(std::isnan(e.ate_rmse_m));
    EXPECT_TRUE(std::isnan(e.rpe_trans_m_per_s));
}

TEST(AssociateOneToOne, ClosestPairsFirstEachOnce)
{
    // b = 1.005 is closest to both a = 1.0 and a = 1.008: it goes to 1.008 (3 ms), and 1.0 takes
    // 0.99 (10 ms). 2.0 has no partner within 15 ms.
    const std::vector<double> a{1.0, 1.008, 2.0}, b{1.005, 0.99, 2.5};
    const auto p = associateOneToOne(a, b, 0.015);
    ASSERT_EQ(p.size(), 2u);
    EXPECT_EQ(p[0], std::make_pair(size_t{0}, size_t{1}));
    EXPECT_EQ(p[1], std::make_pair(size_t{1}, size_t{0}));
    EXPECT_TRUE(associateOneToOne(a, {}, 1.0).empty());
}

TEST(InterpolatePose, LinearPositionSlerpOrientation)
{
    Trajectory tr{pose(1.0, iso(0, 0, 0, 0, 0, 0)), pose(2.0, iso(2, 4, -2, M_PI / 2, 0, 0))};
    const auto m = interpolatePose(tr, 1.25);
    ASSERT_TRUE(m.has_value());
    EXPECT_NEAR((m->p - Eigen::Vector3d(0.5, 1.0, -0.5)).norm(), 0, 1e-12);
    EXPECT_NEAR(m->yaw(), M_PI / 8, 1e-12);
    EXPECT_TRUE(interpolatePose(tr, 2.0).has_value());
    EXPECT_FALSE(interpolatePose(tr, 0.999).has_value());
    EXPECT_FALSE(interpolatePose(tr, 2.001).has_value());
}
