#pragma once
/// \file Trajectory.h
/// Timestamped poses, TUM trajectory files, and the evaluation metrics of method.md section 8.

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <limits>
#include <optional>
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
/// A rigid pose at time t as a StampedPose (quaternion of its linear part, normalised), and back.
StampedPose stampedPose(double t, const Eigen::Isometry3d& T);
Eigen::Isometry3d isometryOf(const StampedPose& p);

/// "timestamp tx ty tz qx qy qz qw" per line; throws naming file and line on bad input.
Trajectory readTum(const std::string& path);
void writeTum(const std::string& path, const Trajectory& traj);
std::string formatTumLine(const StampedPose& p);

/// Pairs of indices (estimate, reference) whose timestamps differ by at most `max_dt_s`.
std::vector<std::pair<size_t, size_t>> associateByTime(const Trajectory& est, const Trajectory& ref,
                                                       double max_dt_s);

/// One-to-one association of two lists of timestamps (seconds, any order), as the TUM RGB-D
/// benchmark's associate.py: every pair with |a - b| <= max_dt_s is a candidate; the closest
/// pairs are taken first, each element at most once. Returns (index in a, index in b), sorted by
/// the index in a. Ties in the time difference go to the lower index in a, then in b.
std::vector<std::pair<size_t, size_t>> associateOneToOne(const std::vector<double>& a,
                                                         const std::vector<double>& b,
                                                         double max_dt_s);

/// The pose of `traj` (sorted by time) at time t: position linear, orientation slerp between the
/// two poses around t; nullopt outside [front().t, back().t] (an exact end time is inside).
std::optional<StampedPose> interpolatePose(const Trajectory& traj, double t);

/// Closed-form rigid alignment (Umeyama, no scale) of est onto ref: ref ~ R est + t.
struct RigidAlignment
{
    Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
    Eigen::Vector3d t = Eigen::Vector3d::Zero();
};
RigidAlignment alignRigid(const std::vector<Eigen::Vector3d>& est,
                          const std::vector<Eigen::Vector3d>& ref);
/// The same on point columns (3 x N each, N >= 3; fewer give the identity).
RigidAlignment alignRigid(const Eigen::Matrix3Xd& est, const Eigen::Matrix3Xd& ref);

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

/// Full 6-DoF trajectory errors with the TUM RGB-D benchmark's definitions (Sturm et al. 2012;
/// evaluate_ate.py, evaluate_rpe.py), for camera trajectories. Definitions in docs/apps.md.
struct CameraTrajectoryErrors
{
    size_t pairs = 0;  ///< estimate/reference poses associated one-to-one by time
    /// Translation RMSE after the rigid (SE(3), no scale) alignment of the estimate onto the
    /// reference (Umeyama); NaN with fewer than 3 pairs.
    double ate_rmse_m = std::numeric_limits<double>::quiet_NaN();
    /// Relative pose error over windows of about `rpe_window_s`: for each pair i, the pair j
    /// closest to t_i + window (within 10 % of the window), E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)
    /// with Q the reference and P the estimate; RMSE over i of |trans(E)| / (t_j - t_i) and of
    /// angle(E) / (t_j - t_i). NaN without any window.
    double rpe_trans_m_per_s = std::numeric_limits<double>::quiet_NaN();
    double rpe_rot_deg_per_s = std::numeric_limits<double>::quiet_NaN();
    size_t rpe_windows = 0;
};
CameraTrajectoryErrors evaluateCameraTrajectory(const Trajectory& est, const Trajectory& ref,
                                                double max_dt_s, double rpe_window_s = 1.0);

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
