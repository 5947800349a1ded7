#pragma once
/// \file VisualOdometry.h
/// Frame-to-frame RGB-D motion from the frontend's own features: descriptor matches between
/// consecutive frames (ratio test, one-to-one), a RANSAC rigid fit over their 3-D points
/// (three-point closed form, Mahalanobis inlier test with both points' covariances), then a
/// Gauss-Newton refinement of the 6-DoF motion over the inliers, whose inverse information is
/// the estimate's covariance. docs/frontend_rgbd.md ("Motion") has the measured comparison with
/// OpenCV's rgbd odometry, which this was chosen over.

#include <dekf/core/Config.h>

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <opencv2/core.hpp>

#include <cstdint>
#include <string>
#include <vector>

namespace dekf::frontend
{
/// `[visual_odometry]` keys (docs/frontend_rgbd.md).
struct VisualOdometryParams
{
    /// Nearest / second-nearest descriptor distance ratio for a match.
    double match_ratio = 0.8;
    /// RANSAC hypotheses (three matches each).
    int ransac_iterations = 200;
    /// A match is an inlier when its Mahalanobis distance (both points' covariances) is inside
    /// this chi-square probability (3 DoF).
    double inlier_probability = 0.99;
    /// Fewer inliers than this, or an inlier share below min_inlier_ratio: no estimate.
    int min_inliers = 12;
    double min_inlier_ratio = 0.25;
    /// Gauss-Newton iterations of the refinement (each re-selects the inliers).
    int refine_iterations = 5;
    /// A fitted motion above these is rejected as a failure (per frame, metres and degrees).
    double max_translation_m = 0.5;
    double max_rotation_deg = 45;

    static VisualOdometryParams load(const core::Config& cfg, const std::string& section);
};

/// The features of one frame that visual odometry matches: points in the camera's optical frame
/// (X right, Y down, Z forward), their covariances, and one descriptor row per point.
struct VoFrame
{
    std::vector<Eigen::Vector3d> p;
    std::vector<Eigen::Matrix3d> cov;
    cv::Mat descriptors;  ///< CV_32F (L2) or CV_8U (Hamming), one row per point
    int norm = cv::NORM_L2;
    size_t size() const { return p.size(); }
};

/// One frame-to-frame estimate.
struct VoEstimate
{
    bool ok = false;
    std::string why;  ///< why not ok
    /// Pose of the current camera in the previous camera's frame: p_prev = T * p_cur.
    Eigen::Isometry3d T_prev_cur = Eigen::Isometry3d::Identity();
    /// Covariance of the left perturbation (rotation, translation) of T_prev_cur:
    /// T = exp(xi) T_hat with xi = (phi, rho), in the previous camera's frame.
    Eigen::Matrix<double, 6, 6> cov = Eigen::Matrix<double, 6, 6>::Identity();
    size_t matches = 0;
    size_t inliers = 0;
    /// Mean squared Mahalanobis residual of the inliers per DoF after refinement (1 when the
    /// point covariances are right).
    double chi2_per_dof = 0;
};

/// Stateless estimator (thread-safe). Deterministic: RANSAC draws from a generator seeded with
/// `seed` (the frontend passes the frame index).
class VisualOdometry
{
   public:
    explicit VisualOdometry(VisualOdometryParams p = {}) : p_(p) {}
    VoEstimate estimate(const VoFrame& prev, const VoFrame& cur, uint64_t seed) const;
    const VisualOdometryParams& params() const { return p_; }

   private:
    VisualOdometryParams p_;
};

/// The robot's motion from a camera motion: T_robot0_robot1 = T_rc T_c0c1 T_rc^-1, and its
/// planar part (dx, dy, dyaw) with covariance, plus what the planar model leaves out.
struct PlanarMotion
{
    Eigen::Vector3d delta = Eigen::Vector3d::Zero();  ///< (dx_m, dy_m, dyaw_rad), robot frame
    Eigen::Matrix3d cov = Eigen::Matrix3d::Identity();
    Eigen::Isometry3d T_robot = Eigen::Isometry3d::Identity();  ///< full 6-DoF robot motion
    /// T_robot as (d_t, d_phi) with the covariance of its error (translation error added,
    /// rotation error on the right: the backend's se3 convention, core::Motion6).
    Eigen::Matrix<double, 6, 1> delta6 = Eigen::Matrix<double, 6, 1>::Zero();
    Eigen::Matrix<double, 6, 6> cov6 = Eigen::Matrix<double, 6, 6>::Identity();
};
PlanarMotion planarRobotMotion(const Eigen::Isometry3d& T_robot_camera,
                               const Eigen::Isometry3d& T_prev_cur,
                               const Eigen::Matrix<double, 6, 6>& cov_camera);

}  // namespace dekf::frontend
