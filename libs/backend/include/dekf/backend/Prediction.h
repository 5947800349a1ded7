#pragma once
/// \file Prediction.h
/// Prediction phase (method.md section 2, eq. 8): the main filter's robot pose moved by the
/// step's odometry, in order. The landmarks are static in the main filter; dynamic landmarks,
/// its consider rows, follow the robot through their cross covariances.

#include <dekf/backend/EkfSlam.h>
#include <dekf/core/Types.h>

#include <vector>

namespace dekf::backend
{
/// Applies one motion: a pose increment, or wheel travel (throws on a wheel base <= 0).
void predictMotion(EkfSlam& filter, const core::Motion& m);
/// Applies the step's motions in order and checks the filter's health.
void predictMotions(EkfSlam& filter, const std::vector<core::Motion>& motions);

/// How a 6-DoF step was predicted.
enum class Se3MotionUsed
{
    None,      ///< the first step: nothing to move from
    Motion6,   ///< the frontend's 6-DoF motion (visual odometry)
    Planar,    ///< planar odometry, lifted to 6-DoF (z, roll, pitch from the prior)
    Velocity,  ///< the constant-velocity prior: no motion came with the step
};

/// The prediction phase under pose = se3. A step with a 6-DoF motion moves the pose by it;
/// one with planar odometry only moves it in the plane, with the prior's uncertainty on z, roll
/// and pitch; one with neither moves it by the last 6-DoF velocity times the time since the
/// previous step. Every gap adds the prior's noise: se3_prior_std_m_per_s and
/// se3_prior_std_deg_per_s times the gap, per axis.
class Se3Prediction
{
   public:
    void configure(double std_m_per_s, double std_deg_per_s);
    void reset();
    Se3MotionUsed predict(EkfSlam& filter, const core::Step& step);

   private:
    double std_m_per_s_ = 0.5, std_rad_per_s_ = 0.5;
    bool have_stamp_ = false, have_velocity_ = false;
    mrpt::Clock::time_point last_stamp_{};
    Vec6 velocity_ = Vec6::Zero();  ///< last 6-DoF motion per second
};

}  // namespace dekf::backend
