#pragma once
/// \file Types.h
/// Data passed between the pipeline stages: one Step per processed sensor frame.

#include <mrpt/core/Clock.h>
#include <mrpt/poses/CPose3D.h>

#include <Eigen/Core>
#include <cmath>
#include <cstdint>
#include <functional>
#include <limits>
#include <memory>
#include <string>
#include <vector>

namespace dekf::core
{
/// Landmark identifier as carried by the observation; kNoId when the sensor gives none.
using LandmarkId = int64_t;
constexpr LandmarkId kNoId = -1;

/// Odometry between two consecutive steps, in the robot frame of the earlier step.
struct Motion
{
    enum class Kind
    {
        PoseIncrement,  ///< (dx, dy, dtheta) with covariance (CActionRobotMovement2D, odometry)
        WheelTravel     ///< travelled distance of each wheel (method.md eq. 8)
    };
    Kind kind = Kind::PoseIncrement;
    /// PoseIncrement: (dx_m, dy_m, dtheta_rad) in the frame of the earlier pose.
    Eigen::Vector3d delta = Eigen::Vector3d::Zero();
    /// PoseIncrement: covariance of `delta` (3x3). Zero means "not given by the source".
    Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
    bool has_cov = false;
    /// WheelTravel: left and right wheel travel in metres, their covariance and the wheel base.
    double ds_left_m = 0;
    double ds_right_m = 0;
    Eigen::Matrix2d wheel_cov = Eigen::Matrix2d::Zero();  ///< over (ds_right, ds_left)
    double wheel_base_m = 0;
};

/// A 6-DoF motion since the previous step, from a frontend that estimates one (visual
/// odometry): the robot's pose increment in the frame of the earlier pose, and the covariance
/// of its error (backend Se3Models.h: translation error added, rotation error on the right).
/// What `[backend] pose = se3` predicts with; the planar backend ignores it.
struct Motion6
{
    bool valid = false;
    Eigen::Matrix<double, 6, 1> delta = Eigen::Matrix<double, 6, 1>::Zero();  ///< (d_t, d_phi)
    Eigen::Matrix<double, 6, 6> cov = Eigen::Matrix<double, 6, 6>::Zero();
};

/// How a landmark observation is parameterised.
enum class ObservationModel
{
    RangeBearing2D,  ///< z = (range_m, bearing_rad) in the sensor frame, planar landmarks
    Point3D          ///< z = (x, y, z) of the landmark in the sensor frame, metres
};

/// One measured landmark.
struct LandmarkObservation
{
    LandmarkId id = kNoId;
    Eigen::VectorXd z;              ///< 2 or 3 components, see ObservationModel
    Eigen::MatrixXd R;              ///< covariance of z
    std::vector<float> descriptor;  ///< appearance descriptor (visual frontends), may be empty
    /// Visual frontends: keypoint pixel in the intensity image (NaN otherwise), detector
    /// response and keypoint size in pixels.
    double u_px = std::numeric_limits<double>::quiet_NaN();
    double v_px = std::numeric_limits<double>::quiet_NaN();
    double response = 0.0;
    double size_px = 0.0;
};

/// The images of one RGB-D frame in the pixel grid of the intensity camera, for the stages that
/// need more than the landmark observations (occlusion tests, dense mapping, rendering).
struct RgbdFrame
{
    int width = 0, height = 0;
    /// Pinhole intrinsics of the intensity camera (no distortion).
    double fx = 0, fy = 0, cx = 0, cy = 0;
    /// Pose of the intensity camera's optical frame (X right, Y down, Z forward) on the robot.
    mrpt::poses::CPose3D T_robot_camera;
    /// Depth along the optical axis in metres, row-major width x height, 0 = no depth. Resampled
    /// into the intensity grid, not smoothed, not range-gated beyond the sensor's own limits.
    std::vector<float> depth_m;
    /// Colour, row-major, 3 bytes per pixel in B, G, R order; empty when the frame has none.
    std::vector<uint8_t> bgr;

    float depthAt(int u, int v) const
    {
        if (u < 0 || v < 0 || u >= width || v >= height) return 0.0f;
        return depth_m[static_cast<size_t>(v) * width + u];
    }
    bool hasColour() const { return !bgr.empty(); }

    /// A point of this image to describe: pixel and detector keypoint size, pixels.
    struct ImagePoint
    {
        double u_px = 0, v_px = 0, size_px = 0;
    };
    /// The frontend's descriptors at given points of this image, in the observations'
    /// descriptor space: one per point, empty where none can be computed. Unset when the
    /// frontend offers none. Callable from another thread than the frontend's.
    std::function<std::vector<std::vector<float>>(const std::vector<ImagePoint>&)> describe;
};

/// Where the sensor sees: used for the expected set Z^e_t (method.md section 3).
struct SensorFieldOfView
{
    double min_range_m = 0.0;
    double max_range_m = std::numeric_limits<double>::infinity();
    double fov_h_rad = 2 * M_PI;  ///< full horizontal aperture
    double fov_v_rad = M_PI;      ///< full vertical aperture (Point3D only)
};

/// Where a step's motion came from.
enum class MotionSource
{
    None,      ///< no motion: the pose is carried over unchanged (said in summary.json)
    Odometry,  ///< the rawlog's odometry
    Visual,    ///< visual odometry (frame-to-frame RGB-D motion)
    Fused      ///< odometry and visual odometry, checked against each other and fused
};
const char* toString(MotionSource s);

/// What a frontend that reads or estimates motion says about one step's motion.
struct MotionReport
{
    bool reported = false;  ///< false: the frontend does not report (the 2-D frontends)
    MotionSource source = MotionSource::None;
    std::string why_none;  ///< why there is no motion (source None, not the first step)
    bool odometry_ok = false;
    bool visual_tried = false;
    bool visual_ok = false;
    size_t visual_matches = 0, visual_inliers = 0;
    double visual_chi2_per_dof = 0;
    /// Visual odometry's 6-DoF estimate (when visual_ok): the current intensity camera's optical
    /// frame in the previous one's, p_prev = T p_cur.
    Eigen::Matrix4d visual_T_prev_cur = Eigen::Matrix4d::Identity();
    /// Odometry and visual odometry disagreed beyond the fusion gate (visual odometry used).
    bool disagreed = false;
    /// Planar check: roll, pitch and height of the robot (sensor base) since the first frame,
    /// from the chained 6-DoF visual odometry. A planar robot keeps them near zero.
    bool has_chain = false;
    double chain_roll_rad = 0, chain_pitch_rad = 0, chain_z_m = 0;
    /// Online odometry calibration in effect (1, 1, 0 until estimated).
    double odometry_scale_xy = 1, odometry_scale_phi = 1, odometry_phi_per_m = 0;
};

/// One processed frame: the odometry since the previous frame and what the sensor saw.
struct Step
{
    size_t index = 0;  ///< 0-based step number
    mrpt::Clock::time_point stamp{};
    std::string source;           ///< "file.rawlog record 12" for messages
    std::vector<Motion> motions;  ///< odometry since the previous step, in order
    /// 6-DoF motion since the previous step, when the frontend estimated one (pose = se3).
    Motion6 motion6;
    ObservationModel model = ObservationModel::RangeBearing2D;
    mrpt::poses::CPose3D T_robot_sensor;  ///< sensor pose on the robot
    SensorFieldOfView fov;
    bool fov_from_source = false;  ///< true when the rawlog declared the sensor limits
    /// False for a step that carries odometry only (no sensor reading, so no expected set).
    bool sensed = true;
    std::vector<LandmarkObservation> observations;
    /// RGB-D frontends: the frame the observations come from (null for other sensors).
    std::shared_ptr<const RgbdFrame> rgbd;
    /// Where `motions` came from (frontends that report it).
    MotionReport motion;
};

/// Seconds since the epoch of a time point (for TUM files and reports).
inline double toSeconds(mrpt::Clock::time_point t)
{
    return mrpt::Clock::toDouble(t);
}

}  // namespace dekf::core
