#include <dekf/simulation/rgbd/RgbdScenario.h>
#include <mrpt/core/format.h>

#include <algorithm>
#include <cmath>
#include <set>

namespace dekf::sim
{
namespace
{
using core::checkNonNegative;
using core::checkPositive;
using core::checkRange;
using core::Config;

std::array<double, 3> read3(const Config& cfg, const std::string& sec, const std::string& key,
                            const std::array<double, 3>& def)
{
    const auto v = cfg.getDoubleList(sec, key, {def[0], def[1], def[2]});
    if (v.size() != 3) cfg.fail(sec, key, "expected 3 numbers");
    return {v[0], v[1], v[2]};
}

/// Footprint corners of a size_x x size_y rectangle centred at (x, y), rotated by yaw.
bool footprintInside(const RoomParams& room, double sx, double sy, double x, double y,
                     double yaw_deg)
{
    const double c = std::cos(yaw_deg * M_PI / 180), s = std::sin(yaw_deg * M_PI / 180);
    for (int k = 0; k < 4; ++k)
    {
        const double lx = (k & 1 ? 0.5 : -0.5) * sx, ly = (k & 2 ? 0.5 : -0.5) * sy;
        const double wx = x + c * lx - s * ly, wy = y + s * lx + c * ly;
        if (wx < 0 || wx > room.size_x_m || wy < 0 || wy > room.size_y_m) return false;
    }
    return true;
}
}  // namespace

int RgbdScenario::objectIndex(const std::string& name) const
{
    for (size_t i = 0; i < objects.size(); ++i)
        if (objects[i].name == name) return static_cast<int>(i);
    return -1;
}

bool RgbdScenario::isSceneSection(const std::string& s)
{
    return s == "room" || s == "robot" || s == "odometry" || s == "objects" || s == "events" ||
           s.rfind("object_", 0) == 0 || s.rfind("event_", 0) == 0;
}

bool RgbdScenario::isScenarioSection(const std::string& s)
{
    return isSceneSection(s) || s == "camera" || s == "output";
}

CameraParams RgbdScenario::loadCamera(const Config& cfg, double room_height_m)
{
    const std::string S = "camera";
    CameraParams p;
    DEKF_LOAD(cfg, S, p, width_px);
    DEKF_LOAD(cfg, S, p, height_px);
    if (p.width_px <= 0) cfg.fail(S, "width_px", "violates width_px > 0");
    if (p.height_px <= 0) cfg.fail(S, "height_px", "violates height_px > 0");
    if (p.width_px > 8192) cfg.fail(S, "width_px", "violates width_px <= 8192");
    if (p.height_px > 8192) cfg.fail(S, "height_px", "violates height_px <= 8192");
    // Defaults follow the image size: 525 px focal at 640 wide, centre in the middle.
    p.fx_px = p.fy_px = 525.0 * p.width_px / 640.0;
    p.cx_px = (p.width_px - 1) / 2.0;
    p.cy_px = (p.height_px - 1) / 2.0;
    DEKF_LOAD(cfg, S, p, fx_px);
    DEKF_LOAD(cfg, S, p, fy_px);
    DEKF_LOAD(cfg, S, p, cx_px);
    DEKF_LOAD(cfg, S, p, cy_px);
    DEKF_LOAD(cfg, S, p, frame_rate_hz);
    DEKF_LOAD(cfg, S, p, x_m);
    DEKF_LOAD(cfg, S, p, y_m);
    DEKF_LOAD(cfg, S, p, height_m);
    DEKF_LOAD(cfg, S, p, yaw_deg);
    DEKF_LOAD(cfg, S, p, tilt_down_deg);
    DEKF_LOAD(cfg, S, p, min_depth_m);
    DEKF_LOAD(cfg, S, p, max_depth_m);
    DEKF_LOAD(cfg, S, p, depth_noise_coeff_per_m);
    DEKF_LOAD(cfg, S, p, stereo_baseline_m);
    DEKF_LOAD(cfg, S, p, disparity_step_px);
    DEKF_LOAD(cfg, S, p, max_incidence_deg);
    DEKF_LOAD(cfg, S, p, depth_edge_ratio);
    DEKF_LOAD(cfg, S, p, depth_dropout_prob);
    DEKF_LOAD(cfg, S, p, color_noise_sigma);
    p.path = cfg.getChoice(S, "path", p.path, {"robot", "handheld"});
    DEKF_LOAD(cfg, S, p, handheld_tilt_deg);
    DEKF_LOAD(cfg, S, p, handheld_height_m);
    DEKF_LOAD(cfg, S, p, handheld_period_s);
    checkPositive(cfg, S, "fx_px", p.fx_px);
    checkPositive(cfg, S, "fy_px", p.fy_px);
    checkRange(cfg, S, "cx_px", p.cx_px, 0, p.width_px - 1);
    checkRange(cfg, S, "cy_px", p.cy_px, 0, p.height_px - 1);
    checkRange(cfg, S, "frame_rate_hz", p.frame_rate_hz, 0.1, 1000);
    checkRange(cfg, S, "height_m", p.height_m, 0.01, room_height_m - 0.01);
    checkRange(cfg, S, "yaw_deg", p.yaw_deg, -180, 180);
    checkRange(cfg, S, "tilt_down_deg", p.tilt_down_deg, -80, 80);
    checkNonNegative(cfg, S, "min_depth_m", p.min_depth_m);
    if (!(p.max_depth_m > p.min_depth_m))
        cfg.fail(S, "max_depth_m", "violates max_depth_m > min_depth_m");
    if (p.max_depth_m * 1000 > 65535)
        cfg.fail(S, "max_depth_m", "violates max_depth_m <= 65.535 (mm in 16 bits)");
    checkNonNegative(cfg, S, "depth_noise_coeff_per_m", p.depth_noise_coeff_per_m);
    checkPositive(cfg, S, "stereo_baseline_m", p.stereo_baseline_m);
    checkNonNegative(cfg, S, "disparity_step_px", p.disparity_step_px);
    checkRange(cfg, S, "max_incidence_deg", p.max_incidence_deg, 1, 90);
    checkNonNegative(cfg, S, "depth_edge_ratio", p.depth_edge_ratio);
    checkRange(cfg, S, "depth_dropout_prob", p.depth_dropout_prob, 0, 1);
    checkNonNegative(cfg, S, "color_noise_sigma", p.color_noise_sigma);
    checkRange(cfg, S, "handheld_tilt_deg", p.handheld_tilt_deg, 0, 45);
    checkNonNegative(cfg, S, "handheld_height_m", p.handheld_height_m);
    checkPositive(cfg, S, "handheld_period_s", p.handheld_period_s);
    if (p.path == "handheld" && !(p.height_m - p.handheld_height_m > 0.05 &&
                                  p.height_m + p.handheld_height_m < room_height_m - 0.05))
        cfg.fail(S, "handheld_height_m",
                 "violates 0.05 < height_m -+ handheld_height_m < room height - 0.05");
    return p;
}

RgbdScenario RgbdScenario::load(const Config& cfg)
{
    RgbdScenario sc;

    // [room]
    {
        const std::string S = "room";
        auto& p = sc.room;
        DEKF_LOAD(cfg, S, p, size_x_m);
        DEKF_LOAD(cfg, S, p, size_y_m);
        DEKF_LOAD(cfg, S, p, size_z_m);
        DEKF_LOAD(cfg, S, p, texels_per_m);
        DEKF_LOAD(cfg, S, p, texture_seed);
        checkRange(cfg, S, "size_x_m", p.size_x_m, 1.0, 100.0);
        checkRange(cfg, S, "size_y_m", p.size_y_m, 1.0, 100.0);
        checkRange(cfg, S, "size_z_m", p.size_z_m, 1.0, 20.0);
        checkRange(cfg, S, "texels_per_m", p.texels_per_m, 20.0, 1000.0);
    }

    // [camera] (before [robot]: the mount height is checked against the room)
    sc.camera = loadCamera(cfg, sc.room.size_z_m);

    // [robot]
    {
        const std::string S = "robot";
        auto& p = sc.robot;
        p.waypoints = cfg.getDoubleList(S, "waypoints", {});
        DEKF_LOAD(cfg, S, p, laps);
        DEKF_LOAD(cfg, S, p, max_speed_mps);
        DEKF_LOAD(cfg, S, p, max_turn_rate_dps);
        DEKF_LOAD(cfg, S, p, max_accel_mps2);
        DEKF_LOAD(cfg, S, p, max_turn_accel_dps2);
        DEKF_LOAD(cfg, S, p, turn_gain);
        DEKF_LOAD(cfg, S, p, waypoint_radius_m);
        DEKF_LOAD(cfg, S, p, control_rate_hz);
        DEKF_LOAD(cfg, S, p, wheel_base_m);
        DEKF_LOAD(cfg, S, p, robot_radius_m);
        DEKF_LOAD(cfg, S, p, max_duration_s);
        if (p.waypoints.size() < 4 || p.waypoints.size() % 2 != 0)
            cfg.fail(S, "waypoints", "expected x1,y1, x2,y2, ... with at least two waypoints");
        checkNonNegative(cfg, S, "robot_radius_m", p.robot_radius_m);
        for (size_t i = 0; i < p.waypoints.size(); i += 2)
        {
            const double x = p.waypoints[i], y = p.waypoints[i + 1], m = p.robot_radius_m;
            if (x < m || y < m || x > sc.room.size_x_m - m || y > sc.room.size_y_m - m)
                cfg.fail(
                    S, "waypoints",
                    mrpt::format("waypoint %zu (%g, %g) is not inside the room by robot_radius_m",
                                 i / 2 + 1, x, y));
        }
        if (p.laps < 1) cfg.fail(S, "laps", "violates laps >= 1");
        checkPositive(cfg, S, "max_speed_mps", p.max_speed_mps);
        checkPositive(cfg, S, "max_turn_rate_dps", p.max_turn_rate_dps);
        checkPositive(cfg, S, "max_accel_mps2", p.max_accel_mps2);
        checkPositive(cfg, S, "max_turn_accel_dps2", p.max_turn_accel_dps2);
        checkPositive(cfg, S, "turn_gain", p.turn_gain);
        checkPositive(cfg, S, "waypoint_radius_m", p.waypoint_radius_m);
        checkRange(cfg, S, "control_rate_hz", p.control_rate_hz, sc.camera.frame_rate_hz, 10000);
        checkPositive(cfg, S, "wheel_base_m", p.wheel_base_m);
        checkPositive(cfg, S, "max_duration_s", p.max_duration_s);
    }

    // [odometry]
    {
        const std::string S = "odometry";
        auto& p = sc.odometry;
        p.wheel_base_m = sc.robot.wheel_base_m;
        DEKF_LOAD(cfg, S, p, ticks_per_m);
        DEKF_LOAD(cfg, S, p, wheel_base_m);
        DEKF_LOAD(cfg, S, p, left_scale_error);
        DEKF_LOAD(cfg, S, p, right_scale_error);
        DEKF_LOAD(cfg, S, p, slip_sigma_per_sqrt_m);
        checkRange(cfg, S, "ticks_per_m", p.ticks_per_m, 1, 1e7);
        checkPositive(cfg, S, "wheel_base_m", p.wheel_base_m);
        checkRange(cfg, S, "left_scale_error", p.left_scale_error, -0.5, 0.5);
        checkRange(cfg, S, "right_scale_error", p.right_scale_error, -0.5, 0.5);
        checkNonNegative(cfg, S, "slip_sigma_per_sqrt_m", p.slip_sigma_per_sqrt_m);
    }

    // [objects] and [object_<name>]
    {
        const auto names = cfg.getList("objects", "names", {});
        std::set<std::string> seen;
        for (const auto& n : names)
        {
            if (!seen.insert(n).second)
                cfg.fail("objects", "names", "duplicate object '" + n + "'");
            const std::string S = "object_" + n;
            if (!cfg.hasSection(S))
                cfg.fail("objects", "names", "object '" + n + "' has no section [" + S + "]");
            ObjectParams o;
            o.name = n;
            o.shape = cfg.getChoice(S, "shape", o.shape, {"box", "panel", "table", "shelf"});
            o.size_m = read3(cfg, S, "size_m", o.size_m);
            o.pose = read3(cfg, S, "pose", o.pose);
            DEKF_LOAD(cfg, S, o, base_z_m);
            DEKF_LOAD(cfg, S, o, present);
            for (double v : o.size_m)
                if (!(v >= 0.01)) cfg.fail(S, "size_m", "every extent must be >= 0.01 m");
            if (!footprintInside(sc.room, o.size_m[0], o.size_m[1], o.pose[0], o.pose[1],
                                 o.pose[2]))
                cfg.fail(S, "pose", "the object's footprint leaves the room");
            checkNonNegative(cfg, S, "base_z_m", o.base_z_m);
            if (o.base_z_m + o.size_m[2] > sc.room.size_z_m)
                cfg.fail(S, "size_m", "the object reaches above the ceiling (base_z_m + size_z)");
            sc.objects.push_back(o);
        }
    }

    // [events] and [event_<name>]
    {
        const auto names = cfg.getList("events", "names", {});
        sc.event_clearance_s = cfg.getDouble("events", "clearance_s", sc.event_clearance_s);
        checkNonNegative(cfg, "events", "clearance_s", sc.event_clearance_s);
        std::set<std::string> seen;
        for (const auto& n : names)
        {
            if (!seen.insert(n).second) cfg.fail("events", "names", "duplicate event '" + n + "'");
            const std::string S = "event_" + n;
            if (!cfg.hasSection(S))
                cfg.fail("events", "names", "event '" + n + "' has no section [" + S + "]");
            EventParams e;
            e.name = n;
            DEKF_LOAD(cfg, S, e, time_s);
            e.object = cfg.requireString(S, "object");
            e.action = cfg.getChoice(S, "action", e.action, {"move", "remove", "add"});
            checkNonNegative(cfg, S, "time_s", e.time_s);
            const int oi = sc.objectIndex(e.object);
            if (oi < 0) cfg.fail(S, "object", "no such object in [objects] names");
            if (e.action != "remove")
            {
                e.to = read3(cfg, S, "to", e.to);
                DEKF_LOAD(cfg, S, e, to_base_z_m);
                const auto& o = sc.objects[static_cast<size_t>(oi)];
                if (!footprintInside(sc.room, o.size_m[0], o.size_m[1], e.to[0], e.to[1], e.to[2]))
                    cfg.fail(S, "to", "the object's footprint leaves the room");
                const double bz = e.to_base_z_m < 0 ? o.base_z_m : e.to_base_z_m;
                if (bz + o.size_m[2] > sc.room.size_z_m)
                    cfg.fail(S, "to_base_z_m", "the object reaches above the ceiling");
            }
            sc.events.push_back(e);
        }
        std::stable_sort(sc.events.begin(), sc.events.end(),
                         [](const EventParams& a, const EventParams& b)
                         { return a.time_s < b.time_s; });
        // Presence must be consistent: move/remove need the object present, add needs it absent.
        std::vector<bool> present;
        for (const auto& o : sc.objects) present.push_back(o.present);
        for (const auto& e : sc.events)
        {
            const auto i = static_cast<size_t>(sc.objectIndex(e.object));
            const std::string S = "event_" + e.name;
            if (e.action == "add" && present[i])
                cfg.fail(S, "action", "object '" + e.object + "' is already present at that time");
            if (e.action != "add" && !present[i])
                cfg.fail(S, "action", "object '" + e.object + "' is not present at that time");
            present[i] = e.action != "remove";
        }
    }

    // [output]
    {
        const std::string S = "output";
        auto& p = sc.output;
        p.image_storage =
            cfg.getChoice(S, "image_storage", p.image_storage, {"inline", "external"});
        DEKF_LOAD(cfg, S, p, gz_level);
        p.gz_strategy = cfg.getChoice(S, "gz_strategy", p.gz_strategy, {"huffman", "default"});
        DEKF_LOAD(cfg, S, p, write_labels);
        DEKF_LOAD(cfg, S, p, start_time_s);
        DEKF_LOAD(cfg, S, p, threads);
        checkRange(cfg, S, "gz_level", p.gz_level, 0, 9);
        checkRange(cfg, S, "start_time_s", p.start_time_s, 1, 4e9);
        checkRange(cfg, S, "threads", p.threads, 0, 64);
    }
    return sc;
}
}  // namespace dekf::sim
