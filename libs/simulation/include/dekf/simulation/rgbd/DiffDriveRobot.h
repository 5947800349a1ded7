#pragma once
/// \file DiffDriveRobot.h
/// A differential-drive robot following waypoints, and its wheel encoders and odometry
/// (method.md section 4, eq. 8).

#include <dekf/simulation/rgbd/RgbdScenario.h>

#include <cstdint>
#include <random>
#include <vector>

namespace dekf::sim
{
/// The robot at one camera frame.
struct RobotFrame
{
    int64_t t_ns = 0;                            ///< since the first frame
    double x = 0, y = 0, theta = 0;              ///< true pose of the base (m, rad)
    double odo_x = 0, odo_y = 0, odo_theta = 0;  ///< odometry: eq. 8 integrated from the ticks
    int64_t ticks_left = 0, ticks_right = 0;     ///< cumulative encoder ticks (forward positive)
    double v_mps = 0, w_radps = 0;  ///< velocities measured by the encoders (last control step)
    int lap = 0;                    ///< lap in progress (0-based)
};

struct RobotPath
{
    std::vector<RobotFrame> frames;
    int64_t frame_period_ns = 0;
    std::vector<double> lap_end_s;  ///< time the robot completed each lap (s since first frame)
};

/// Simulates the whole path: control at robot.control_rate_hz (rounded to a whole number of
/// steps per frame), one RobotFrame per camera frame. The noise of the encoders is drawn from
/// `rng`. Throws core::ConfigError naming [robot] max_duration_s when the path does not end.
RobotPath simulateRobotPath(const RobotParams& robot, const OdometryParams& odo,
                            double frame_rate_hz, std::mt19937_64& rng);

/// Eq. 8 of method.md: one odometry step from the wheel travels (m) and the wheel base.
void integrateWheelTravel(double ds_left, double ds_right, double wheel_base, double& x, double& y,
                          double& theta);

}  // namespace dekf::sim
