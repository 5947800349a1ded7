#pragma once
/// \file RgbdFrontend.h
/// Frontend stage "rgbd": RGB-D rawlogs (`CObservation3DRangeScan` with odometry as
/// `CObservationOdometry` or `CActionRobotMovement2D`, or without odometry; observation-only or
/// action/sensory-frame format, gz or plain, inline or external images) into Point3D steps: one
/// step per RGB-D frame, with its motion since the previous frame (odometry interpolated to the
/// image's timestamp, visual odometry, or both fused: `[frontend] motion`),
/// with the features of the configured detector (default our SURF), their depth, 3-D point in
/// the camera's optical frame and covariance (libs/frontend/features/Depth.h), and the frame's
/// depth and colour in the intensity grid (core::RgbdFrame). Descriptor association is the
/// backend's job: no landmark matching happens here. INI keys: docs/frontend_rgbd.md.

#include <dekf/core/Stages.h>
#include <dekf/frontend/Odometry.h>
#include <dekf/frontend/RawlogReader.h>
#include <dekf/frontend/features/Depth.h>
#include <dekf/frontend/features/Detectors.h>
#include <dekf/frontend/rgbd/OpenCvThreads.h>
#include <dekf/frontend/rgbd/VisualOdometry.h>
#include <mrpt/obs/CObservation3DRangeScan.h>

#include <deque>
#include <exception>
#include <map>
#include <memory>
#include <set>
#include <string>
#include <vector>

namespace dekf::frontend
{
/// Parameters of the "rgbd" frontend, INI section `[frontend]` (the detector's own keys are in
/// the section named after it, depth in `[depth]`, selection in `[selection]`).
struct RgbdFrontendParams
{
    /// Sensor label of the RGB-D observations to use; empty = every CObservation3DRangeScan.
    std::string sensor_label;
    /// Feature detector (a name of detectorRegistry(): surf, orb, akaze, sift, brisk, kaze).
    std::string detector = "surf";
    /// Keep at most this many observations per frame (the strongest responses); 0 = all.
    int max_features = 300;
    /// OpenCV worker threads for detection (cv::setNumThreads at open, unless another frontend
    /// of the process is open: OpenCvThreads.h); 0 = OpenCV's default.
    int threads = 0;
    /// Read, decompress and deserialise the next records (and load external images) in a
    /// background thread while the current frame is processed. Same output either way.
    bool prefetch = true;
    /// Largest intensity or depth image, in pixels; a larger one is an error naming the
    /// record (4096 x 4096 by default: four times a 4K frame's pixels).
    int max_image_pixels = 4096 * 4096;
    /// Motion source: `auto` (= fused: odometry and visual odometry when the rawlog has
    /// odometry, visual odometry alone when it has none, odometry alone on frames where visual
    /// odometry fails), `odometry`, `visual`, `fused`.
    std::string motion = "auto";
    /// Odometry keys (`odometry`, noise per metre / radian / second, encoders): Odometry.h.
    OdometryParams odometry;
    /// Fused: odometry and visual odometry agree when the Mahalanobis distance of their
    /// difference is inside this chi-square probability (3 DoF); they are then fused by their
    /// covariances, otherwise visual odometry is used and the frame counted as a disagreement.
    double fusion_probability = 0.999;
    /// Fused: estimate the odometry's scale and heading errors online from the frames where
    /// visual odometry succeeds, and correct the odometry with them (reported in summary.json).
    bool odometry_calibration = true;

    void load(const core::Config& cfg, const std::string& section);
};

/// Depth of `obs` (metres along the intensity camera's optical axis, CV_32F, 0 = none) resampled
/// into the intensity camera's grid of size `width` x `height` by a z-buffered projection of the
/// depth pixels, with neither smoothing nor range gating: only the sensor's own zeros are holes.
/// Writes into `out` (resized to height x width; pass a header over existing memory to avoid a
/// copy). `obs` must be loaded and have a range image.
void rawDepthInIntensityFrame(const mrpt::obs::CObservation3DRangeScan& obs, int width, int height,
                              cv::Mat& out);

/// Throws RawlogError(where, what + ...) with the values unless fx, fy are positive and
/// finite and cx, cy and the distortion coefficients finite.
void checkIntrinsics(const mrpt::img::TCamera& k, const std::string& where,
                     const std::string& what);

/// Binary descriptor row (CV_8U) as floats, one 0/1 value per bit (LSB first), so that the
/// squared L2 distance of two converted descriptors equals their Hamming distance.
std::vector<float> bitsToFloats(const uint8_t* bytes, int n_bytes);

/// True when "rgbd" is in core::frontendRegistry(). An application that only creates the
/// frontend by name calls this once so that the linker keeps dekf_frontend_rgbd (and with it
/// the static registrar) even under --as-needed.
bool rgbdFrontendRegistered();

/// Frontend stage "rgbd".
class RgbdFrontend : public core::Frontend
{
   public:
    RgbdFrontend();
    ~RgbdFrontend() override;

    void configure(const core::Config& cfg, const std::string& section) override;
    void open(const std::string& path) override;
    bool next(core::Step& step) override;
    double fractionRead() override;
    /// {"ingest", "features", "depth", "visual_odometry"} seconds.
    core::StageSeconds stageSeconds() const override;
    void setStrictInput(bool strict) override { strict_input_ = strict; }
    std::vector<core::InputDamage> inputDamage() const override;
    /// {"non_finite_points_dropped": keypoints whose back-projection was not finite}.
    std::map<std::string, size_t> counters() const override;

    const RgbdFrontendParams& params() const { return params_; }

    /// What happened to the keypoints of the last frame.
    struct FrameCounts
    {
        size_t detected = 0;    ///< keypoints of the detector
        size_t with_depth = 0;  ///< with a robust depth in the reliable range
        size_t distinct = 0;    ///< passing [selection] (response, size, no near twin)
        size_t kept = 0;        ///< observations after [frontend] max_features
    };
    const FrameCounts& lastFrameCounts() const { return counts_; }
    /// The folder external images are read from (`<dir>/<stem>_Images`), set at open().
    const std::string& imagesDir() const { return images_dir_; }

   private:
    class Prefetcher;
    /// The next rawlog object (nullptr at the end) and its "file record N".
    mrpt::serialization::CSerializable::Ptr readNext(std::string& where);

    struct Pending
    {
        mrpt::obs::CObservation3DRangeScan::Ptr obs;
        std::string where;
    };
    void pushObject(const mrpt::serialization::CSerializable::Ptr& obj, const std::string& where);
    void pushObservation(const mrpt::obs::CObservation::Ptr& obs, const std::string& where);
    /// True when the odometry read so far reaches the front frame's time, or cannot any more.
    bool frontFrameReady() const;
    void makeStep(Pending& p, core::Step& step);
    /// The step's motion from the odometry track and visual odometry (`[frontend] motion`).
    void makeMotion(const Pending& p, const VoFrame& cur, const Eigen::Isometry3d& T_robot_camera,
                    core::Step& step);

    /// OpenCV's worker count, held from open() to destruction (declared first: released last).
    OpenCvThreadsLease threads_lease_;
    RgbdFrontendParams params_;
    DepthParams depth_;
    SelectionParams selection_;
    std::unique_ptr<FeatureDetector> detector_;
    std::unique_ptr<RawlogReader> reader_;
    std::unique_ptr<Prefetcher> prefetcher_;
    /// The reader, owned by reader_ or by the prefetcher's thread (damage() is thread-safe).
    const RawlogReader* reader_view_ = nullptr;
    bool strict_input_ = false;
    std::string path_;
    size_t records_read_ = 0;
    double fraction_read_ = 0;
    std::unique_ptr<OdometryTrack> odo_;
    /// Action/sensory-frame rawlogs: increments read since the last RGB-D frame; they end at the
    /// next frame's time.
    std::vector<std::pair<mrpt::obs::CActionRobotMovement2D, std::string>> pending_moves_;
    bool have_last_scan_ = false;
    mrpt::Clock::time_point last_scan_stamp_{};
    VisualOdometryParams vo_params_;
    std::unique_ptr<VisualOdometry> vo_;
    VoFrame prev_vo_;
    bool have_prev_ = false;
    mrpt::Clock::time_point prev_stamp_{};
    Eigen::Isometry3d chain_ = Eigen::Isometry3d::Identity();  ///< VO robot chain (planar check)
    /// Online odometry calibration: least-squares sums of visual against odometry increments.
    struct Calibration
    {
        double xy_num = 0, xy_den = 0, path_m = 0;
        Eigen::Matrix2d phi_A = Eigen::Matrix2d::Zero();  ///< over (dphi_odo, ds_odo)
        Eigen::Vector2d phi_b = Eigen::Vector2d::Zero();
        double turn_rad = 0;
        double scale_xy = 1, scale_phi = 1, phi_per_m = 0;

        /// An odometry increment (dx, dy, dphi) and its covariance, corrected.
        std::pair<Eigen::Vector3d, Eigen::Matrix3d> apply(const Eigen::Vector3d& d,
                                                          const Eigen::Matrix3d& C) const;
        /// One frame's uncorrected odometry increment against visual odometry's; the estimates
        /// are updated once the travel determines them.
        void add(const Eigen::Vector3d& odometry, const Eigen::Vector3d& visual);
    } cal_;
    std::deque<Pending> queue_;
    std::string images_dir_;
    std::set<std::string> labels_seen_;
    FrameCounts counts_;
    bool at_end_ = false;
    mrpt::Clock::time_point last_stamp_{};
    std::exception_ptr error_;
    size_t steps_ = 0;
    size_t scans_seen_ = 0;
    size_t non_finite_dropped_ = 0;
    double ingest_s_ = 0, features_s_ = 0, depth_s_ = 0, vo_s_ = 0;
};

}  // namespace dekf::frontend
