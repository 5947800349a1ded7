#pragma once
/// \file Depth.h
/// The depth side of the visual frontend (method.md section 5): smooth the depth image, keep
/// the reliable range, take a robust depth at each keypoint, back-project it through the camera
/// model of a `CObservation3DRangeScan` with a 3x3 covariance, and keep the features whose
/// response, size and descriptor make them usable landmarks.
///
/// Frames: `camera` is the optical frame of the intensity camera (X right, Y down, Z forward);
/// MRPT's depth frame is X forward, Y left, Z up; `robot` is the vehicle frame of
/// `CObservation3DRangeScan::sensorPose`. T_robot_camera = sensorPose (+)
/// relativePoseIntensityWRTDepth.

#include <mrpt/obs/CObservation3DRangeScan.h>
#include <mrpt/poses/CPose3D.h>

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include <array>
#include <optional>
#include <string>
#include <vector>

namespace dekf::core
{
class Config;
}

namespace dekf::frontend
{
/// Depth processing; INI section `[depth]`.
struct DepthParams
{
    /// Depth smoothing before use: none, median or bilateral.
    std::string smoothing = "median";
    /// Median kernel side in pixels (3 or 5).
    int median_kernel_px = 5;
    /// Bilateral filter: neighbourhood diameter, spatial and depth sigmas.
    int bilateral_diameter_px = 5;
    double bilateral_sigma_space_px = 2.0;
    double bilateral_sigma_depth_m = 0.03;
    /// Reliable depth range; depths outside are treated as holes.
    double min_depth_m = 0.5;
    double max_depth_m = 2.5;
    /// Robust depth at a keypoint: median over a (2 r + 1)^2 window ...
    int window_radius_px = 2;
    /// ... with at least this share of valid pixels ...
    double min_valid_fraction = 0.6;
    /// ... and a spread (max - min) of at most this fraction of the median (discontinuities).
    double max_depth_spread_ratio = 0.05;
    /// Keypoint position noise (1 sigma) in pixels ...
    double pixel_sigma_px = 1.0;
    /// ... or this fraction of the keypoint's size when that is larger: a keypoint found at a
    /// coarse scale is located on its texture only to a fraction of that scale. 0 = off.
    double pixel_sigma_per_size = 0.0;
    /// Depth noise sigma_d = depth_sigma_coeff_per_m * d^2 (Kinect class: ~0.0028 /m,
    /// Khoshelham and Elberink 2012).
    double depth_sigma_coeff_per_m = 0.0028;

    static DepthParams load(const core::Config& cfg, const std::string& section = "depth");
    void validate(const core::Config& cfg, const std::string& section = "depth") const;
};

/// Which features are kept; INI section `[selection]`.
struct SelectionParams
{
    /// Minimum detector response (Hessian determinant for SURF); 0 = keep all.
    double min_response = 0.0;
    /// Keypoint size bounds in pixels; max 0 = no upper bound.
    double min_size_px = 0.0;
    double max_size_px = 0.0;
    /// Within the frame: drop a feature whose nearest other descriptor is closer than
    /// frame_ratio x the second nearest (a near twin makes association ambiguous).
    double frame_ratio = 0.8;
    /// Against landmarks: nearest d1, second d2. d1 < landmark_ratio x d2 and d1 <=
    /// max_match_distance: re-observation of that landmark; d1 > max_match_distance: new;
    /// otherwise ambiguous, dropped.
    double landmark_ratio = 0.8;
    /// Descriptor distance (the detector's norm) below which a landmark can match.
    double max_match_distance = 0.3;

    static SelectionParams load(const core::Config& cfg, const std::string& section = "selection");
    void validate(const core::Config& cfg, const std::string& section = "selection") const;
};

/// Pinhole model of the intensity camera with optional lens distortion, and its pose on the
/// robot.
struct CameraModel
{
    double fx = 0, fy = 0, cx = 0, cy = 0;
    int width = 0, height = 0;
    /// Lens distortion k1, k2, p1, p2, k3 (OpenCV / MRPT TCamera::dist order; Brown-Conrady
    /// radial and tangential). All zero: the pinhole model, and backProject() takes its
    /// pinhole path unchanged.
    std::array<double, 5> dist{};
    mrpt::poses::CPose3D T_robot_camera;

    bool hasDistortion() const;
    /// Undistorted normalised coordinates (x, y) of the pixel (u, v): the ray is (x, y, 1).
    /// Inverts the distortion model iteratively (as cv::undistortPoints).
    Eigen::Vector2d undistortedNormalised(double u, double v) const;

    /// From an observation: intensity intrinsics, T_robot_camera = sensorPose (+)
    /// relativePoseIntensityWRTDepth.
    static CameraModel intensityCamera(const mrpt::obs::CObservation3DRangeScan& obs);
};

/// A keypoint with depth, its 3-D point and covariance.
struct FeaturePoint
{
    int index = -1;     ///< index of the keypoint in the input list
    int landmark = -1;  ///< matched landmark (row of the landmark descriptors), -1 = new
    cv::KeyPoint keypoint;
    double depth_m = 0;
    Eigen::Vector3d p_camera = Eigen::Vector3d::Zero();
    Eigen::Vector3d p_robot = Eigen::Vector3d::Zero();
    Eigen::Matrix3d cov_camera = Eigen::Matrix3d::Zero();
    Eigen::Matrix3d cov_robot = Eigen::Matrix3d::Zero();
};

/// Depth image (CV_32F, metres, 0 = no depth) of `obs` resampled into the intensity camera's
/// pixel grid (z-buffered projection of the depth pixels), smoothed and range-gated.
/// Throws std::invalid_argument when the observation has no range image.
cv::Mat depthInIntensityFrame(const mrpt::obs::CObservation3DRangeScan& obs, const DepthParams& p);

/// Applies the configured smoothing and the reliable range to a CV_32F depth image (0 = hole).
cv::Mat smoothAndGate(const cv::Mat& depth_m, const DepthParams& p);

/// Median depth in the window around `pt`, or nullopt at holes and discontinuities.
std::optional<double> robustDepth(const cv::Mat& depth_m, const cv::Point2f& pt,
                                  const DepthParams& p);

/// Back-projects pixel `pt` at depth d (along the optical axis) with its covariance from the
/// pixel noise and sigma_d = k d^2: Sigma_cam = J diag(sp^2, sp^2, sd^2) J^T, J = d p / d(u,v,d),
/// sp = max(pixel_sigma_px, pixel_sigma_per_size * size_px) for a keypoint of that size.
/// With lens distortion the ray comes from the undistorted normalised coordinates of `pt` (the
/// depth is the one measured at the distorted pixel `pt`); J keeps the pinhole scale 1 / f.
FeaturePoint backProject(const cv::Point2f& pt, double depth_m, const CameraModel& cam,
                         const DepthParams& p, double size_px = 0.0);

/// Indices of the features that pass response and size bounds and whose descriptor is
/// distinct within the frame; sets `landmark` in `out_landmark` (same length as the result).
std::vector<int> selectDistinct(const std::vector<cv::KeyPoint>& kps, const cv::Mat& desc, int norm,
                                const cv::Mat& landmark_desc, const SelectionParams& p,
                                std::vector<int>* out_landmark);

/// The whole chain for one RGB-D observation: depth, selection, back-projection.
std::vector<FeaturePoint> extractFeaturePoints(const mrpt::obs::CObservation3DRangeScan& obs,
                                               const std::vector<cv::KeyPoint>& kps,
                                               const cv::Mat& desc, int norm,
                                               const cv::Mat& landmark_desc, const DepthParams& dp,
                                               const SelectionParams& sp);

}  // namespace dekf::frontend
