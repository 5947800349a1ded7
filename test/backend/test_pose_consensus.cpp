/// Issue 12 ("drift is not a move"): the robust planar fit of the robot pose to a frame's
/// landmark matches. Synthetic frames: a room's static landmarks seen from a known pose, a
/// filter pose that drifted, and some landmarks of an object that moved.
#include <dekf/backend/PoseConsensus.h>
#include <gtest/gtest.h>

#include <cmath>
#include <random>

using namespace dekf::backend;

namespace
{
/// Camera 0.8 m up, looking along the robot's x (optical: z forward, x right, y down).
Eigen::Isometry3d cameraOnRobot()
{
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    Eigen::Matrix3d R;
    R << 0, 0, 1, -1, 0, 0, 0, -1, 0;  // columns: optical x, y, z in the robot frame
    T.linear() = R;
    T.translation() << 0.1, 0.0, 0.8;
    return T;
}

struct Frame
{
    std::vector<ConsensusMatch> matches;
    std::vector<bool> moved;
};

/// `n_static` landmarks in front of the robot at `x_true`, `n_moved` of them on an object that
/// was shifted by `shift` (the map still has their old place), noise sigma_z per axis.
Frame makeFrame(const Eigen::Vector3d& x_true, int n_static, int n_moved,
                const Eigen::Vector3d& shift, std::mt19937_64& rng, double sigma_z = 0.01,
                double sigma_l = 0.01)
{
    std::normal_distribution<double> g(0, 1);
    std::uniform_real_distribution<double> u(0, 1);
    const Eigen::Isometry3d T_rs = cameraOnRobot();
    Eigen::Isometry3d T_wr = Eigen::Isometry3d::Identity();
    T_wr.linear() = Eigen::AngleAxisd(x_true[2], Eigen::Vector3d::UnitZ()).toRotationMatrix();
    T_wr.translation() << x_true[0], x_true[1], 0;
    const Eigen::Isometry3d T_ws = T_wr * T_rs;
    Frame f;
    for (int i = 0; i < n_static + n_moved; ++i)
    {
        // A point 1-4 m ahead within a 50 deg cone, 0.1-2 m high (robot frame).
        const double r = 1 + 3 * u(rng), a = (u(rng) - 0.5) * 0.9;
        const Eigen::Vector3d p_r(r * std::cos(a), r * std::sin(a), 0.1 + 1.9 * u(rng));
        Eigen::Vector3d l_true = T_wr * p_r;
        const bool moved = i >= n_static;
        ConsensusMatch m;
        m.R = Eigen::Matrix3d::Identity() * sigma_z * sigma_z;
        m.P_l = Eigen::Matrix3d::Identity() * sigma_l * sigma_l;
        // The map's landmark: its true (old) place plus its error.
        const Eigen::Vector3d old_place = moved ? Eigen::Vector3d(l_true - shift) : l_true;
        m.l = old_place + sigma_l * Eigen::Vector3d(g(rng), g(rng), g(rng));
        m.z = T_ws.inverse() * l_true + sigma_z * Eigen::Vector3d(g(rng), g(rng), g(rng));
        f.matches.push_back(m);
        f.moved.push_back(moved);
    }
    return f;
}
}  // namespace

TEST(PoseConsensus, DriftedFilterPoseIsCorrectedAndEveryStaticMatchSupportsIt)
{
    std::mt19937_64 rng(1);
    const Eigen::Vector3d x_true(2.0, 1.0, 0.4);
    // 15 cm and 3 deg of drift: far outside a few-millimetre gate.
    const Eigen::Vector3d x_pred = x_true + Eigen::Vector3d(0.12, -0.09, 3 * M_PI / 180);
    const auto f = makeFrame(x_true, 30, 0, Eigen::Vector3d::Zero(), rng);
    const auto c = findPoseConsensus(x_pred, cameraOnRobot(), f.matches, ConsensusParams{}, 7);
    ASSERT_TRUE(c.confirmed);
    EXPECT_GE(c.inliers, 29u);
    EXPECT_LT((c.pose.head<2>() - x_true.head<2>()).norm(), 0.01);
    EXPECT_LT(std::abs(c.pose[2] - x_true[2]), 0.3 * M_PI / 180);
}

TEST(PoseConsensus, ObjectMovedAgainstTheMajorityIsTheOutlierSetEvenWithDrift)
{
    for (uint64_t seed = 1; seed <= 20; ++seed)
    {
        SCOPED_TRACE(seed);
        std::mt19937_64 rng(seed);
        const Eigen::Vector3d x_true(3.0, 2.0, -1.0);
        const Eigen::Vector3d x_pred = x_true + Eigen::Vector3d(-0.1, 0.15, -2 * M_PI / 180);
        // An object carried 0.6 m: 10 of its landmarks against 25 of the room.
        const auto f = makeFrame(x_true, 25, 10, Eigen::Vector3d(0.6, -0.2, 0), rng);
        const auto c =
            findPoseConsensus(x_pred, cameraOnRobot(), f.matches, ConsensusParams{}, seed);
        ASSERT_TRUE(c.confirmed);
        size_t wrong = 0;
        for (size_t i = 0; i < f.matches.size(); ++i) wrong += c.inlier[i] == f.moved[i];
        EXPECT_LE(wrong, 1u);
        EXPECT_LT((c.pose.head<2>() - x_true.head<2>()).norm(), 0.02);
    }
}

TEST(PoseConsensus, NoMajorityConfirmsNothing)
{
    std::mt19937_64 rng(3);
    const Eigen::Vector3d x(1, 1, 0);
    auto f = makeFrame(x, 12, 0, Eigen::Vector3d::Zero(), rng);
    // Every landmark displaced by its own random 0.3-1 m: no pose explains more than a pair.
    std::uniform_real_distribution<double> u(-1, 1);
    for (auto& m : f.matches) m.l += Eigen::Vector3d(u(rng), u(rng), 0).normalized() * 0.6;
    const auto c = findPoseConsensus(x, cameraOnRobot(), f.matches, ConsensusParams{}, 1);
    EXPECT_FALSE(c.confirmed);
    EXPECT_LT(c.inliers, 6u);
    // Two matches are too few whatever they say.
    f.matches.resize(2);
    EXPECT_FALSE(findPoseConsensus(x, cameraOnRobot(), f.matches, ConsensusParams{}, 1).confirmed);
}

TEST(PoseConsensus, SameSeedSameResultAndConsistentCovariance)
{
    // NEES of the fitted pose over 300 frames of 40 matches (3 DoF: mean 3, 95 % band of the
    // mean about 2.8-3.2 for 300 draws).
    double nees = 0;
    const int trials = 300;
    for (int t = 0; t < trials; ++t)
    {
        std::mt19937_64 rng(100 + t);
        const Eigen::Vector3d x_true(1.5, -0.5, 0.1 * t);
        const Eigen::Vector3d x_pred = x_true + Eigen::Vector3d(0.05, 0.05, 0.02);
        const auto f = makeFrame(x_true, 40, 0, Eigen::Vector3d::Zero(), rng);
        const auto c = findPoseConsensus(x_pred, cameraOnRobot(), f.matches, ConsensusParams{}, t);
        const auto c2 = findPoseConsensus(x_pred, cameraOnRobot(), f.matches, ConsensusParams{}, t);
        ASSERT_EQ(c.pose, c2.pose);
        ASSERT_EQ(c.inlier, c2.inlier);
        Eigen::Vector3d e = c.pose - x_true;
        e[2] = std::atan2(std::sin(e[2]), std::cos(e[2]));
        nees += e.dot(c.cov.inverse() * e);
    }
    nees /= trials;
    EXPECT_GT(nees, 2.6);
    EXPECT_LT(nees, 3.4);
}
