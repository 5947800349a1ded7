#pragma once
/// \file Trajectory.h
/// Timestamped poses, TUM trajectory files, and the evaluation metrics of method.md section 8.

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <string>
#include <vector>

namespace dekf::core
{
struct StampedPose
{
    double t = 0;  ///< seconds
    Eigen::Vector3d p = Eigen::Vector3d::Zero();
    Eigen::Quaterniond q = Eigen::Quaterniond::Identity();
    double yaw() const;
};
using Trajectory = std::vector<StampedPose>;

/// Planar pose (x, y, theta) at time t as a StampedPose with z = 0.
StampedPose planarPose(double t, double x, double y, double theta);

/// "timestamp tx ty tz qx qy qz qw" per line; throws naming file and line on bad input.
Trajectory readTum(const std::string& path);
void writeTum(const std::string& path, const Trajectory& traj);
std::string formatTumLine(const StampedPose& p);

/// Pairs of indices (estimate, reference) whose timestamps differ by at most `max_dt_s`.
std::vector<std::pair<size_t, size_t>> associateByTime(const Trajectory& est, const Trajectory& ref,
                                                       double max_dt_s);

/// Closed-form rigid alignment (Umeyama, no scale) of est onto ref: ref ~ R est + t.
struct RigidAlignment
{
    Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
    Eigen::Vector3d t = Eigen::Vector3d::Zero();
};
RigidAlignment alignRigid(const std::vector<Eigen::Vector3d>& est,
                          const std::vector<Eigen::Vector3d>& ref);

struct TrajectoryErrors
{
    size_t matched = 0;
    double ate_rmse_m = 0;        ///< after rigid alignment
    double unaligned_mean_m = 0;  ///< the paper's robot location error
    double unaligned_rmse_m = 0;
    double rpe_trans_m = 0;  ///< RMSE of relative translation error over `rpe_delta` poses
};
TrajectoryErrors evaluateTrajectory(const Trajectory& est, const Trajectory& ref,
                                    double max_dt_s = 1e-3, size_t rpe_delta = 1);

/// Mean, standard deviation and 95 % confidence half-width (Student t) of a sample.
struct SampleStats
{
    size_t n = 0;
    double mean = 0, stddev = 0, ci95 = 0;
};
SampleStats sampleStats(const std::vector<double>& v);

/// Two-sided quantile of the chi-square distribution: P(X <= x) = p with `dof` degrees.
double chi2Quantile(double p, double dof);

}  // namespace dekf::core
