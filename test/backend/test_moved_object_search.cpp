/// The rigid-move search behind the experimental moved-object search (MovedObjectSearch.h): an
/// upright move (yaw about the vertical, translation) that carries several map landmarks onto
/// observations, found among look-alike candidate pairs.
#include <dekf/backend/MovedObjectSearch.h>
#include <gtest/gtest.h>

#include <Eigen/Geometry>

#include <cmath>
#include <random>

using namespace dekf::backend;

namespace
{
constexpr double kSigmaM = 0.01;  // 1 cm per axis, observation and landmark together

Eigen::Vector3d moved(const Eigen::Vector3d& p, double yaw, const Eigen::Vector3d& t)
{
    return Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()) * p + t;
}

MoveCandidate candidate(size_t step, size_t obs, dekf::core::LandmarkId id,
                        const Eigen::Vector3d& p_map, const Eigen::Vector3d& p_obs)
{
    MoveCandidate c;
    c.step = step;
    c.obs = obs;
    c.id = id;
    c.p_map = p_map;
    c.p_obs = p_obs;
    c.S = Eigen::Matrix3d::Identity() * kSigmaM * kSigmaM;
    return c;
}

/// Six landmarks of a 0.8 m box moved by (yaw, t), observed with noise, and `distractors`
/// pairs of random landmarks and random observations in a 6 x 6 x 2 m room.
std::vector<MoveCandidate> scene(double yaw, const Eigen::Vector3d& t, int distractors,
                                 std::mt19937& rng)
{
    std::normal_distribution<double> noise(0.0, kSigmaM / std::sqrt(2.0));
    std::uniform_real_distribution<double> room(0.0, 6.0), height(0.0, 2.0);
    const std::vector<Eigen::Vector3d> box = {{1.0, 1.0, 0.1}, {1.8, 1.0, 0.1}, {1.0, 1.6, 0.5},
                                              {1.8, 1.6, 0.8}, {1.4, 1.3, 0.8}, {1.1, 1.5, 0.3}};
    std::vector<MoveCandidate> c;
    for (size_t k = 0; k < box.size(); ++k)
    {
        const Eigen::Vector3d n(noise(rng), noise(rng), noise(rng));
        const Eigen::Vector3d m(noise(rng), noise(rng), noise(rng));
        c.push_back(
            candidate(0, k, static_cast<int64_t>(k), box[k] + m, moved(box[k], yaw, t) + n));
    }
    for (int k = 0; k < distractors; ++k)
        c.push_back(candidate(0, 100 + k, 100 + k, {room(rng), room(rng), height(rng)},
                              {room(rng), room(rng), height(rng)}));
    return c;
}
}  // namespace

TEST(RigidMove, FindsAnUprightMoveAmongLookAlikes)
{
    std::mt19937 rng(7);
    const double yaw = 0.5;
    const Eigen::Vector3d t(1.2, -0.7, 0.0);
    const auto c = scene(yaw, t, 60, rng);
    RigidMoveParams p;
    p.min_inliers = 4;
    const RigidMove mv = findRigidMove(c, p);
    ASSERT_EQ(mv.inliers.size(), 6u);
    for (size_t k = 0; k < 6; ++k) EXPECT_EQ(mv.inliers[k], k);
    EXPECT_NEAR(mv.yaw, yaw, 0.05);
    // The move maps the box's landmarks to within a few centimetres of where they went.
    for (size_t k = 0; k < 6; ++k)
        EXPECT_LT((moved(c[k].p_map, mv.yaw, mv.t) - c[k].p_obs).norm(), 0.05);
}

TEST(RigidMove, PureTranslationNeedsNoYawBaseline)
{
    // Landmarks stacked on one vertical line fix no yaw: the translation-only hypotheses find
    // them.
    std::vector<MoveCandidate> c;
    const Eigen::Vector3d t(0.0, 1.5, 0.0);
    for (int k = 0; k < 4; ++k)
    {
        const Eigen::Vector3d p(2.0, 2.0, 0.2 + 0.2 * k);
        c.push_back(candidate(0, k, k, p, p + t));
    }
    RigidMoveParams p;
    p.min_inliers = 4;
    const RigidMove mv = findRigidMove(c, p);
    ASSERT_EQ(mv.inliers.size(), 4u);
    EXPECT_NEAR(mv.yaw, 0.0, 1e-12);
    EXPECT_LT((mv.t - t).norm(), 1e-9);
}

TEST(RigidMove, RandomPairsMakeNoMove)
{
    std::mt19937 rng(11);
    std::vector<MoveCandidate> c = scene(0.0, Eigen::Vector3d::Zero(), 80, rng);
    c.erase(c.begin(), c.begin() + 6);  // distractors only
    RigidMoveParams p;
    p.min_inliers = 4;
    EXPECT_TRUE(findRigidMove(c, p).inliers.empty());
}

TEST(RigidMove, OneCandidatePerLandmarkAndPerObservation)
{
    // The same landmark seen by two observations and the same observation offered two
    // landmarks count once each: three candidates but two distinct pairs.
    const Eigen::Vector3d t(1.0, 0.0, 0.0);
    const Eigen::Vector3d a(0.0, 0.0, 0.5), b(0.5, 0.0, 0.5);
    std::vector<MoveCandidate> c = {candidate(0, 0, 1, a, a + t), candidate(1, 0, 1, a, a + t),
                                    candidate(0, 1, 2, b, b + t), candidate(0, 1, 3, b, b + t)};
    RigidMoveParams p;
    p.min_inliers = 3;
    EXPECT_TRUE(findRigidMove(c, p).inliers.empty());
    p.min_inliers = 2;
    EXPECT_EQ(findRigidMove(c, p).inliers.size(), 2u);
}

TEST(RigidMove, OneBodyStaysWithinItsExtent)
{
    // Two pairs of landmarks 5 m apart moved by the same translation are not one body.
    const Eigen::Vector3d t(0.0, 1.0, 0.0);
    std::vector<MoveCandidate> c;
    const std::vector<Eigen::Vector3d> pts = {
        {0.0, 0.0, 0.3}, {0.4, 0.0, 0.6}, {5.0, 0.0, 0.3}, {5.4, 0.0, 0.6}};
    for (size_t k = 0; k < pts.size(); ++k)
        c.push_back(candidate(0, k, static_cast<int64_t>(k), pts[k], pts[k] + t));
    RigidMoveParams p;
    p.min_inliers = 3;
    p.extent_m = 1.5;
    EXPECT_TRUE(findRigidMove(c, p).inliers.empty());
    p.extent_m = 10.0;
    EXPECT_EQ(findRigidMove(c, p).inliers.size(), 4u);
}
