#pragma once
/// \file RangeBearingFrontend.h
/// Range-bearing landmark rawlogs as MRPT writes them (simul-landmarks, dekf-simulate):
/// `CObservationBearingRange` with or without landmark IDs, odometry as
/// `CActionRobotMovement2D` (action/sensory-frame rawlogs) or `CObservationOdometry`
/// (observation-only rawlogs), with encoder ticks when present (OdometryConverter, Odometry.h).

#include <dekf/core/Stages.h>
#include <dekf/frontend/Odometry.h>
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
/// Keys of the "range_bearing" frontend; the odometry keys are StepOdometryParams' (Odometry.h).
struct RangeBearingParams : StepOdometryParams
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

    void load(const core::Config& cfg, const std::string& section);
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
    void setStrictInput(bool strict) override { strict_input_ = strict; }
    std::vector<core::InputDamage> inputDamage() const override;

   private:
    RangeBearingParams params_;
    bool strict_input_ = false;
    std::unique_ptr<RawlogReader> reader_;
    std::unique_ptr<RangeBearingConverter> conv_;
};

}  // namespace dekf::frontend
