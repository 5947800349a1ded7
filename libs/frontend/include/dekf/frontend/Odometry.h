#pragma once
/// \file Odometry.h
/// Wheel odometry as rawlogs carry it, turned into the motions of core::Step.
///
/// Two converters share this unit:
/// - OdometryConverter: the per-record model of the 2-D range-bearing frontend (the paper's
///   study): one motion per odometry record, noise per record.
/// - OdometryTrack: the RGB-D frontend's model. Odometry records are samples of a cumulative
///   pose (or of cumulative encoder counts) over time; the motion between two image timestamps
///   is read off the interpolated track, and its noise grows with the distance and the angle
///   travelled and with the time elapsed, never with the number of records. A 50 Hz log is
///   therefore no noisier than a 5 Hz one.

#include <dekf/core/Config.h>
#include <dekf/core/Types.h>
#include <mrpt/core/Clock.h>
#include <mrpt/obs/CActionCollection.h>
#include <mrpt/obs/CActionRobotMovement2D.h>
#include <mrpt/obs/CObservationOdometry.h>
#include <mrpt/poses/CPose2D.h>

#include <Eigen/Core>
#include <cstdint>
#include <deque>
#include <optional>
#include <string>
#include <utility>
#include <vector>

namespace dekf::frontend
{
/// Odometry keys of the 2-D range-bearing frontend (per-record noise model).
struct StepOdometryParams
{
    /// `auto` (encoder ticks when present, else pose increments), `pose`, or `encoders`.
    std::string odometry = "auto";
    /// `auto` (the source's covariance when it has one, else these params), `source`, `params`.
    /// Standard deviation per record = fixed + relative * distance.
    std::string odometry_noise = "auto";
    double odo_std_xy_m = 0.01;
    double odo_std_phi_deg = 0.5;
    double odo_std_xy_rel = 0.0;
    double odo_std_phi_deg_per_m = 0.0;
    /// Encoders: ticks per metre of wheel travel, wheel base, and wheel noise
    /// (variance = wheel_std_per_sqrt_m^2 * |travel|).
    double ticks_per_m = 10000.0;
    double wheel_base_m = 0.5;
    double wheel_std_per_sqrt_m = 0.01;

    /// Reads and checks these keys of `section`; throws ConfigError.
    void load(const core::Config& cfg, const std::string& section);
};

/// Odometry records into motions, one per record (range-bearing frontend).
/// A `CActionRobotMovement2D` is one increment; a `CObservationOdometry` carries the cumulative
/// pose and encoder ticks, so its motion is the difference to the previous one (this class keeps
/// that pose and those ticks; 32-bit counters wrap). Bad input throws RawlogError naming `where`.
class OdometryConverter
{
   public:
    explicit OdometryConverter(StepOdometryParams p = {});

    /// The motion of one action: wheel travel from its encoder ticks (`odometry = encoders`, or
    /// `auto` when it has ticks), else its pose increment with its Gaussian covariance.
    core::Motion fromMovement(const mrpt::obs::CActionRobotMovement2D& a,
                              const std::string& where) const;
    /// The motions of the CActionRobotMovement2D's of an action collection, in order.
    std::vector<core::Motion> fromActions(const mrpt::obs::CActionCollection& acts,
                                          const std::string& where) const;
    /// The motion since the previous `CObservationOdometry`; none for the first one.
    std::optional<core::Motion> fromOdometry(const mrpt::obs::CObservationOdometry& o,
                                             const std::string& where);

   private:
    core::Motion increment(const mrpt::poses::CPose2D& inc,
                           const std::optional<Eigen::Matrix3d>& cov,
                           const std::string& where) const;
    core::Motion wheels(double ticks_left, double ticks_right, const std::string& where) const;

    StepOdometryParams p_;
    std::optional<mrpt::poses::CPose2D> last_pose_;
    std::optional<std::pair<int32_t, int32_t>> last_ticks_;  // left, right
};

/// Difference of two readings of a 32-bit encoder counter that may have wrapped around once
/// between them (modular arithmetic: exact for any true difference below 2^31 ticks).
int64_t tickDifference(int32_t before, int32_t after);

/// Odometry keys of the RGB-D frontend (`[frontend]`, docs/frontend_rgbd.md).
struct OdometryParams
{
    /// `auto` and `pose`: the pose the rawlog's odometry records carry (the robot's own
    /// calibration); `encoders`: the encoder ticks, with ticks_per_m and wheel_base_m given.
    std::string odometry = "auto";
    /// Noise of the travelled increment as a random walk: variance per metre, per radian and
    /// per second travelled. sigma_xy^2 = a^2 d + c^2 dt, sigma_phi^2 = b^2 d + r^2 |dphi| +
    /// e^2 dt (d: path length, dphi: heading change, dt: time).
    double odo_std_xy_per_sqrt_m = 0.03;
    double odo_std_phi_deg_per_sqrt_m = 1.5;
    double odo_std_phi_deg_per_sqrt_rad = 3.0;
    double odo_std_xy_per_sqrt_s = 0.002;
    double odo_std_phi_deg_per_sqrt_s = 0.1;
    /// Encoders only (required then, no default): ticks per metre of wheel travel and the wheel
    /// base; wheel noise variance = wheel_std_per_sqrt_m^2 |travel| (+ the per-second term).
    double ticks_per_m = 0;
    double wheel_base_m = 0;
    double wheel_std_per_sqrt_m = 0.01;
    /// Odometry samples farther apart than this around a frame give that frame no odometry
    /// motion (a gap in the log, reported), seconds.
    double max_gap_s = 1.0;

    void load(const core::Config& cfg, const std::string& section);
};

/// Cumulative odometry over time, interpolated at the image timestamps.
class OdometryTrack
{
   public:
    explicit OdometryTrack(OdometryParams p = {});

    /// A `CObservationOdometry`: one sample of the cumulative pose (and ticks). Throws RawlogError
    /// naming `where` on non-finite input or when encoders are required and absent.
    void addOdometry(const mrpt::obs::CObservationOdometry& o, const std::string& where);
    /// A `CActionRobotMovement2D` increment ending at `stamp` (action/sensory-frame rawlogs: the
    /// time of the frame that follows it); `start` is where the increment begins when the track
    /// is empty (the previous frame's time).
    void addMovement(const mrpt::obs::CActionRobotMovement2D& a, mrpt::Clock::time_point start,
                     mrpt::Clock::time_point stamp, const std::string& where);

    bool empty() const { return samples_.empty(); }
    size_t samplesSeen() const { return samples_seen_; }
    /// Time of the newest sample (only valid when not empty).
    mrpt::Clock::time_point newest() const;
    /// Whether samples are in encoder ticks (`odometry = encoders`).
    bool usesEncoders() const { return p_.odometry == "encoders"; }

    /// The motion from `t0` to `t1`, interpolated between the samples around each. None when the
    /// track does not reach both times or has a gap longer than max_gap_s there; `why` says.
    std::optional<core::Motion> between(mrpt::Clock::time_point t0, mrpt::Clock::time_point t1,
                                        std::string* why = nullptr) const;
    /// Forgets the samples no longer needed for motions starting at or after `t`.
    void dropBefore(mrpt::Clock::time_point t);

    /// Non-finite or out-of-order samples skipped so far.
    size_t samplesSkipped() const { return skipped_; }

   private:
    struct Sample
    {
        double t = 0;                     ///< seconds
        double x = 0, y = 0, phi = 0;     ///< cumulative pose, phi unwrapped
        double path_m = 0;                ///< cumulative path length
        double turn_rad = 0;              ///< cumulative |heading change|
        double ticks_l = 0, ticks_r = 0;  ///< cumulative unwrapped encoder counts
    };
    void push(Sample s);
    /// Interpolated sample at t (requires the track to bracket t).
    Sample at(double t) const;

    OdometryParams p_;
    std::deque<Sample> samples_;
    std::optional<std::pair<int32_t, int32_t>> last_raw_ticks_;
    size_t samples_seen_ = 0;
    size_t skipped_ = 0;
};

}  // namespace dekf::frontend
