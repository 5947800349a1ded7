#include <dekf/core/Config.h>
#include <dekf/simulation/rgbd/DiffDriveRobot.h>

#include <algorithm>
#include <cmath>

namespace dekf::sim
{
namespace
{
double wrapAngle(double a)
{
    return std::atan2(std::sin(a), std::cos(a));
}
double clampAbs(double v, double m)
{
    return std::max(-m, std::min(m, v));
}
}  // namespace

void integrateWheelTravel(double ds_left, double ds_right, double wheel_base, double& x, double& y,
                          double& theta)
{
    const double ds = 0.5 * (ds_right + ds_left);
    const double dtheta = (ds_right - ds_left) / wheel_base;
    x += ds * std::cos(theta + 0.5 * dtheta);
    y += ds * std::sin(theta + 0.5 * dtheta);
    theta = wrapAngle(theta + dtheta);
}

RobotPath simulateRobotPath(const RobotParams& robot, const OdometryParams& odo,
                            double frame_rate_hz, std::mt19937_64& rng)
{
    RobotPath path;
    // Frame period in whole 100 ns (mrpt::Clock) units.
    path.frame_period_ns = std::max<int64_t>(100, std::llround(1e9 / frame_rate_hz / 100.0) * 100);
    const int substeps =
        std::max(1, static_cast<int>(std::lround(robot.control_rate_hz / frame_rate_hz)));
    const double dt = static_cast<double>(path.frame_period_ns) * 1e-9 / substeps;

    const auto& wp = robot.waypoints;
    const size_t n_wp = wp.size() / 2;
    std::vector<std::pair<double, double>> route;
    for (int lap = 0; lap < robot.laps; ++lap)
        for (size_t i = 1; i <= n_wp; ++i)
            route.emplace_back(wp[2 * (i % n_wp)], wp[2 * (i % n_wp) + 1]);

    RobotFrame st;
    st.x = wp[0];
    st.y = wp[1];
    st.theta = std::atan2(wp[3] - wp[1], wp[2] - wp[0]);
    st.odo_x = st.x;
    st.odo_y = st.y;
    st.odo_theta = st.theta;
    path.frames.push_back(st);

    const double w_max = robot.max_turn_rate_dps * M_PI / 180;
    const double a_max = robot.max_accel_mps2, alpha_max = robot.max_turn_accel_dps2 * M_PI / 180;
    const double b_true = robot.wheel_base_m;
    std::normal_distribution<double> gauss(0.0, 1.0);
    double v = 0, w = 0;
    double travel_l = 0, travel_r = 0;  // measured cumulative wheel travel (m)
    size_t target = 0;
    int64_t frame = 0;
    const int64_t max_frames = static_cast<int64_t>(robot.max_duration_s * 1e9 /
                                                    static_cast<double>(path.frame_period_ns));
    bool done = false;
    while (!done)
    {
        if (++frame > max_frames)
            throw core::ConfigError("[robot] max_duration_s: the path is not finished after " +
                                    std::to_string(robot.max_duration_s) + " s (waypoint " +
                                    std::to_string(target) + " of " + std::to_string(route.size()) +
                                    " not reached)");
        for (int k = 0; k < substeps; ++k)
        {
            double v_cmd = 0, w_cmd = 0;
            if (!done)
            {
                const double dx = route[target].first - st.x, dy = route[target].second - st.y;
                if (std::hypot(dx, dy) < robot.waypoint_radius_m)
                {
                    if ((target + 1) % n_wp == 0)
                        path.lap_end_s.push_back(static_cast<double>(frame - 1) *
                                                     static_cast<double>(path.frame_period_ns) *
                                                     1e-9 +
                                                 k * dt);
                    if (++target == route.size()) done = true;
                }
            }
            if (!done)
            {
                const double dx = route[target].first - st.x, dy = route[target].second - st.y;
                const double err = wrapAngle(std::atan2(dy, dx) - st.theta);
                w_cmd = clampAbs(robot.turn_gain * err, w_max);
                v_cmd = std::abs(err) < M_PI / 3 ? robot.max_speed_mps * std::cos(err) : 0.0;
                // Slow down so that the next waypoint can be reached without circling.
                v_cmd = std::min(v_cmd, std::max(0.05, 1.5 * std::hypot(dx, dy)));
            }
            v += clampAbs(v_cmd - v, a_max * dt);
            w += clampAbs(w_cmd - w, alpha_max * dt);

            // True motion: exact arc with constant (v, w) over dt.
            if (std::abs(w) > 1e-12)
            {
                st.x += v / w * (std::sin(st.theta + w * dt) - std::sin(st.theta));
                st.y -= v / w * (std::cos(st.theta + w * dt) - std::cos(st.theta));
            }
            else
            {
                st.x += v * dt * std::cos(st.theta);
                st.y += v * dt * std::sin(st.theta);
            }
            st.theta = wrapAngle(st.theta + w * dt);

            // Encoders: true wheel travel with scale error and slip, quantised to ticks.
            const double dr = (v + 0.5 * w * b_true) * dt, dl = (v - 0.5 * w * b_true) * dt;
            const double nr = gauss(rng),
                         nl = gauss(rng);  // always drawn: same stream for any noise
            travel_r += dr * (1 + odo.right_scale_error) +
                        odo.slip_sigma_per_sqrt_m * std::sqrt(std::abs(dr)) * nr;
            travel_l += dl * (1 + odo.left_scale_error) +
                        odo.slip_sigma_per_sqrt_m * std::sqrt(std::abs(dl)) * nl;
            const int64_t tr = std::llround(travel_r * odo.ticks_per_m);
            const int64_t tl = std::llround(travel_l * odo.ticks_per_m);
            const double ds_r = static_cast<double>(tr - st.ticks_right) / odo.ticks_per_m;
            const double ds_l = static_cast<double>(tl - st.ticks_left) / odo.ticks_per_m;
            st.ticks_right = tr;
            st.ticks_left = tl;
            integrateWheelTravel(ds_l, ds_r, odo.wheel_base_m, st.odo_x, st.odo_y, st.odo_theta);
            st.v_mps = 0.5 * (ds_r + ds_l) / dt;
            st.w_radps = (ds_r - ds_l) / odo.wheel_base_m / dt;
        }
        st.t_ns = frame * path.frame_period_ns;
        st.lap =
            static_cast<int>(std::min<size_t>(target / n_wp, static_cast<size_t>(robot.laps - 1)));
        path.frames.push_back(st);
    }
    return path;
}
}  // namespace dekf::sim
