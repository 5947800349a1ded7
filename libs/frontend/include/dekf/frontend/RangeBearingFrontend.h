#pragma once
/// \file RangeBearingFrontend.h
/// Range-bearing landmark rawlogs as MRPT writes them (simul-landmarks, dekf-simulate):
/// `CObservationBearingRange` with or without landmark IDs, odometry as
/// `CActionRobotMovement2D` (action/sensory-frame rawlogs) or `CObservationOdometry`
/// (observation-only rawlogs), with encoder ticks when present.

#include <dekf/core/Stages.h>
#include <dekf/frontend/RawlogReader.h>
#include <mrpt/obs/CActionCollection.h>
#include <mrpt/obs/CActionRobotMovement2D.h>
#include <mrpt/obs/CObservationBearingRange.h>
#include <mrpt/obs/CObservationOdometry.h>
#include <mrpt/poses/CPose2D.h>

#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

namespace dekf::frontend
{
struct RangeBearingParams
{
    /// Observation noise: `source` (the observation's covariances or sensor_std_*) or `params`.
    std::string noise = "source";
    double range_std_m = 0.1;
    double bearing_std_deg = 1.0;
    /// Sensor limits for the expected set: `source` (the observation's declared limits) or
    /// `params`.
    std::string fov = "source";
    double min_range_m = 0.0;
    double max_range_m = 30.0;
    double fov_deg = 180.0;
    /// Odometry input: `auto` (encoder ticks when present, else pose increments), `pose`, or
    /// `encoders`.
    std::string odometry = "auto";
    /// Odometry noise: `auto` (the source's covariance when it has one, else these params),
    /// `source`, or `params`. Standard deviation per step = fixed + relative * distance.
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

    void load(const core::Config& cfg, const std::string& section);
};

/// Odometry records into motions, with the odometry keys of RangeBearingParams (`odometry`,
/// `odometry_noise`, `odo_std_*`, `ticks_per_m`, `wheel_base_m`, `wheel_std_per_sqrt_m`).
/// A `CActionRobotMovement2D` is one increment; a `CObservationOdometry` carries the cumulative
/// pose and encoder ticks, so its motion is the difference to the previous one (this class keeps
/// that pose and those ticks). Shared by the range-bearing and RGB-D frontends. Bad input throws
/// RawlogError naming `where`.
class OdometryConverter
{
   public:
    explicit OdometryConverter(RangeBearingParams p = {});

    /// The motion of one action: wheel travel from its encoder ticks (`odometry = encoders`, or
    /// `auto` when it has ticks), else its pose increment with its Gaussian covariance.
    core::Motion fromMovement(const mrpt::obs::CActionRobotMovement2D& a,
                              const std::string& where) const;
    /// The motions of the CActionRobotMovement2D's of an action collection, in order (other
    /// actions, such as 3-D movements, carry nothing for a planar robot and are skipped).
    std::vector<core::Motion> fromActions(const mrpt::obs::CActionCollection& acts,
                                          const std::string& where) const;
    /// The motion since the previous `CObservationOdometry` (wheel travel from the tick
    /// difference, or the pose increment with the `odo_std_*` noise); none for the first one.
    /// Remembers this observation's pose and ticks for the next call.
    std::optional<core::Motion> fromOdometry(const mrpt::obs::CObservationOdometry& o,
                                             const std::string& where);

   private:
    core::Motion increment(const mrpt::poses::CPose2D& inc,
                           const std::optional<Eigen::Matrix3d>& cov,
                           const std::string& where) const;
    core::Motion wheels(double ticks_left, double ticks_right, const std::string& where) const;

    RangeBearingParams p_;
    std::optional<mrpt::poses::CPose2D> last_pose_;
    std::optional<std::pair<int32_t, int32_t>> last_ticks_;  // left, right
};

/// Turns MRPT objects into Steps; shared by the file frontend and in-memory simulations.
class RangeBearingConverter
{
   public:
    explicit RangeBearingConverter(RangeBearingParams p = {});
    /// Consumes one top-level rawlog object. Returns true and fills `step` when the object
    /// completes a step (a sensory frame or a bearing-range observation). Throws naming `where`.
    bool push(const mrpt::serialization::CSerializable::Ptr& obj, const std::string& where,
              core::Step& step);
    size_t steps() const { return steps_; }
    size_t ignoredObservations() const { return ignored_; }

   private:
    void makeStep(const mrpt::obs::CObservationBearingRange& o, const std::string& where,
                  core::Step& step);

    RangeBearingParams p_;
    OdometryConverter odometry_;
    std::vector<core::Motion> pending_;  ///< odometry since the last step
    size_t steps_ = 0;
    size_t ignored_ = 0;
};

/// Frontend stage "range_bearing".
class RangeBearingFrontend : public core::Frontend
{
   public:
    void configure(const core::Config& cfg, const std::string& section) override;
    void open(const std::string& path) override;
    bool next(core::Step& step) override;
    double fractionRead() override;

   private:
    RangeBearingParams params_;
    std::unique_ptr<RawlogReader> reader_;
    std::unique_ptr<RangeBearingConverter> conv_;
};

}  // namespace dekf::frontend
