#pragma once
/// \file PoseConsensus.h
/// Which robot pose the majority of a frame's landmark matches supports (issue 12, "drift is not
/// a move"). At a loop closure after long drift every old landmark can fail its individual
/// chi-square gate by the same rigid error; an object that moved fails it by its own one. A
/// robust fit of the planar robot pose to the frame's 3D-3D matches (observation in the sensor
/// frame against the landmark in the world) separates the two: the matches consistent with the
/// fitted pose are the majority, the rest are change candidates. A frame without such a majority
/// confirms nothing, and its gate failures and misses are no evidence of change.

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstdint>
#include <vector>

namespace dekf::backend
{
/// One match of the frame: a 3-D observation and the landmark it was associated with.
struct ConsensusMatch
{
    Eigen::Vector3d z = Eigen::Vector3d::Zero();      ///< observation, sensor frame
    Eigen::Matrix3d R = Eigen::Matrix3d::Identity();  ///< its covariance
    Eigen::Vector3d l = Eigen::Vector3d::Zero();      ///< landmark mean, world frame
    Eigen::Matrix3d P_l = Eigen::Matrix3d::Zero();    ///< landmark covariance
};

struct ConsensusParams
{
    /// A match supports a pose when its residual (observation and landmark covariances, not the
    /// robot's) lies inside this chi-square probability, 3 DoF.
    double inlier_probability = 0.999;
    /// Two-point hypotheses drawn (all pairs when there are fewer).
    int iterations = 100;
    /// A consensus needs at least this many matches and this share of them. Three: the least
    /// that fixes a planar pose with one match to spare; a majority: a moved object covers less
    /// of a frame than the static room in the scenes this is meant for, and a minority that
    /// moves together cannot outvote the room.
    int min_inliers = 3;
    double min_share = 0.5;
    /// Gauss-Newton steps of the refit over the inliers (each re-selects them).
    int refine_iterations = 3;
    /// Hypothesis pairs closer than this (m, in the plane) are skipped: they do not fix the yaw.
    double min_pair_distance_m = 0.2;
};

struct PoseConsensus
{
    bool confirmed = false;
    /// Robot pose (x, y, theta) the inliers support, and its covariance (inverse information of
    /// the inliers).
    Eigen::Vector3d pose = Eigen::Vector3d::Zero();
    Eigen::Matrix3d cov = Eigen::Matrix3d::Identity();
    std::vector<bool> inlier;  ///< per match
    size_t inliers = 0;
    /// findPoseConsensusSe3: the 6-DoF pose and the covariance of its error (Se3Models.h).
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    Eigen::Matrix<double, 6, 6> cov6 = Eigen::Matrix<double, 6, 6>::Identity();
};

/// Robust planar fit of the robot pose to `matches` seen from a sensor at `T_robot_sensor` on the
/// robot. `x_pred` is the filter's pose (the refit starts there when no hypothesis is needed).
/// Deterministic: hypotheses come from a generator seeded with `seed`.
PoseConsensus findPoseConsensus(const Eigen::Vector3d& x_pred,
                                const Eigen::Isometry3d& T_robot_sensor,
                                const std::vector<ConsensusMatch>& matches,
                                const ConsensusParams& p, uint64_t seed);

/// The same for a 6-DoF pose (pose = se3): three-point rigid fits as hypotheses (the
/// filter's pose first), a Gauss-Newton refit of (delta_t, delta_theta) over the inliers.
/// Fills T and cov6; `pose` is its (x, y, yaw). Deterministic like the planar one.
PoseConsensus findPoseConsensusSe3(const Eigen::Isometry3d& x_pred,
                                   const Eigen::Isometry3d& T_robot_sensor,
                                   const std::vector<ConsensusMatch>& matches,
                                   const ConsensusParams& p, uint64_t seed);

}  // namespace dekf::backend
