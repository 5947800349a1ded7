#include <dekf/simulation/rgbd/DiffDriveRobot.h>
#include <dekf/simulation/rgbd/RandomScene.h>
#include <dekf/simulation/rgbd/RgbdScene.h>
#include <mrpt/core/format.h>

#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

namespace dekf::sim
{
namespace
{
using core::Config;
constexpr double kDeg = M_PI / 180;

Interval readInterval(const Config& cfg, const std::string& key, const Interval& def)
{
    const auto v = cfg.getDoubleList("random", key, {def.lo, def.hi});
    if (v.size() != 1 && v.size() != 2) cfg.fail("random", key, "expected 'lo, hi' or one number");
    const Interval r{v.front(), v.back()};
    if (r.lo > r.hi) cfg.fail("random", key, "the lower bound is above the upper bound");
    return r;
}

void checkInterval(const Config& cfg, const std::string& key, const Interval& v, double lo,
                   double hi)
{
    if (v.lo < lo || v.hi > hi)
        cfg.fail("random", key, mrpt::format("must lie within [%g, %g]", lo, hi));
}

/// Seeded draws; one generator for the whole scene so that the scene depends on the seed only.
class Draw
{
   public:
    explicit Draw(uint64_t seed) : rng_(seed) {}
    double uniform(double lo, double hi)
    {
        return lo + (hi - lo) * std::uniform_real_distribution<double>(0, 1)(rng_);
    }
    double uniform(const Interval& i) { return uniform(i.lo, i.hi); }
    double logUniform(const Interval& i)
    {
        return std::exp(uniform(std::log(i.lo), std::log(i.hi)));
    }
    int integer(const Interval& i)
    {
        return std::uniform_int_distribution<int>(static_cast<int>(std::lround(i.lo)),
                                                  static_cast<int>(std::lround(i.hi)))(rng_);
    }
    int index(size_t n)
    {
        return std::uniform_int_distribution<int>(0, static_cast<int>(n) - 1)(rng_);
    }
    bool chance(double p) { return uniform(0, 1) < p; }
    std::mt19937_64& rng() { return rng_; }

   private:
    std::mt19937_64 rng_;
};

/// An object of the plan: what RgbdScenario needs, plus how it stands.
struct PlannedObject
{
    ObjectParams params;
    bool against_wall = false;  ///< stands at a wall (a move keeps its front towards the room)
};

/// A footprint on the floor plan: rectangle half-extents (hx, hy) in the frame (x, y, yaw).
struct Footprint
{
    double x = 0, y = 0, yaw = 0, hx = 0, hy = 0;
    /// Axis-aligned bounds of the rotated rectangle.
    void bounds(double& x0, double& x1, double& y0, double& y1) const
    {
        const double c = std::abs(std::cos(yaw)), s = std::abs(std::sin(yaw));
        const double ex = c * hx + s * hy, ey = s * hx + c * hy;
        x0 = x - ex;
        x1 = x + ex;
        y0 = y - ey;
        y1 = y + ey;
    }
    bool contains(double px, double py, double margin) const
    {
        const double c = std::cos(yaw), s = std::sin(yaw);
        const double lx = c * (px - x) + s * (py - y), ly = -s * (px - x) + c * (py - y);
        return std::abs(lx) <= hx + margin && std::abs(ly) <= hy + margin;
    }
};

Footprint footprintOf(const ObjectParams& o, const std::array<double, 3>& pose)
{
    return {pose[0], pose[1], pose[2] * kDeg, 0.5 * o.size_m[0], 0.5 * o.size_m[1]};
}

bool overlaps(const Footprint& a, const Footprint& b, double gap)
{
    double ax0, ax1, ay0, ay1, bx0, bx1, by0, by1;
    a.bounds(ax0, ax1, ay0, ay1);
    b.bounds(bx0, bx1, by0, by1);
    return ax0 < bx1 + gap && bx0 < ax1 + gap && ay0 < by1 + gap && by0 < ay1 + gap;
}

/// The scene being drawn: room, path and the floor plan's occupied places.
class Planner
{
   public:
    Planner(const RandomSceneParams& p, Draw& d) : p_(p), d_(d) {}

    RoomParams room;
    RobotParams robot;
    double margin = 0;  ///< the loop's distance from the walls before jitter
    RobotPath path;
    std::vector<PlannedObject> objects;
    std::vector<Footprint> occupied;  ///< every place any object takes at any time

    /// A free pose for `o` (x_m, y_m, yaw_deg): at a wall (front towards the room) or, for
    /// free-standing kinds, inside the loop. False when none of the tries fits.
    bool freePose(const PlannedObject& o, std::array<double, 3>& pose, int tries = 40)
    {
        for (int t = 0; t < tries; ++t)
        {
            const bool inside = !o.against_wall && o.params.shape != "panel" && d_.chance(0.3);
            if (!(inside ? interiorPose(o, pose) : wallPose(o, pose))) continue;
            const Footprint f = footprintOf(o.params, pose);
            double x0, x1, y0, y1;
            f.bounds(x0, x1, y0, y1);
            if (x0 < 0 || y0 < 0 || x1 > room.size_x_m || y1 > room.size_y_m) continue;
            bool free = true;
            for (const auto& q : occupied)
                if (overlaps(f, q, kObjectGap)) free = false;
            if (free && clearOfPath(f)) return true;
        }
        return false;
    }

   private:
    /// Gap between two objects' footprints (bounding boxes) on the floor plan.
    static constexpr double kObjectGap = 0.15;

    bool wallPose(const PlannedObject& o, std::array<double, 3>& pose)
    {
        const int wall = d_.index(4);
        const double len = (wall % 2 == 0) ? room.size_x_m : room.size_y_m;
        const bool shelf = o.params.shape == "shelf";
        // Width along the wall and depth into the room (a shelf's size is depth x width).
        const double width = shelf ? o.params.size_m[1] : o.params.size_m[0];
        const double depth = shelf ? o.params.size_m[0] : o.params.size_m[1];
        if (width + 0.4 > len) return false;
        const double s = d_.uniform(0.2 + width / 2, len - 0.2 - width / 2);
        // Panels hang on the wall; the others stand at it or a little in front of it.
        const double off =
            (o.params.shape == "panel") ? 0.002 : (o.against_wall ? 0.01 : d_.uniform(0.05, 0.3));
        const double n = off + depth / 2;
        double x = 0, y = 0, yaw = 0;
        switch (wall)
        {
            case 0:
                x = s, y = n, yaw = 0;
                break;
            case 1:
                x = room.size_x_m - n, y = s, yaw = 90;
                break;
            case 2:
                x = s, y = room.size_y_m - n, yaw = 180;
                break;
            default:
                x = n, y = s, yaw = -90;
                break;
        }
        // Local +y of the wall frame points into the room; a shelf is open along its +x.
        if (shelf) yaw += 90;
        if (!o.against_wall && o.params.shape != "panel") yaw += d_.uniform(-20, 20);
        pose = {x, y, yaw};
        return true;
    }

    bool interiorPose(const PlannedObject& o, std::array<double, 3>& pose)
    {
        const double keep =
            margin + p_.waypoint_jitter_m + p_.robot_radius_m + p_.robot_clearance_m;
        const double r = 0.5 * std::hypot(o.params.size_m[0], o.params.size_m[1]);
        const double x0 = keep + r, x1 = room.size_x_m - keep - r;
        const double y0 = keep + r, y1 = room.size_y_m - keep - r;
        if (x0 > x1 || y0 > y1) return false;
        pose = {d_.uniform(x0, x1), d_.uniform(y0, y1), d_.uniform(-180, 180)};
        return true;
    }

    bool clearOfPath(const Footprint& f) const
    {
        const double m = p_.robot_radius_m + p_.robot_clearance_m;
        for (const auto& fr : path.frames)
            if (f.contains(fr.x, fr.y, m)) return false;
        return true;
    }

    const RandomSceneParams& p_;
    Draw& d_;
};

/// One object of a kind with sizes drawn from that kind's range.
PlannedObject drawObject(const std::string& kind, int n, Draw& d)
{
    PlannedObject o;
    auto& q = o.params;
    q.name = kind + "_" + std::to_string(n);
    if (kind == "panel")
    {
        q.shape = "panel";
        q.size_m = {d.uniform(0.8, 1.6), 0.03, d.uniform(0.6, 1.0)};
        q.base_z_m = d.uniform(0.6, 1.1);
        o.against_wall = true;
    }
    else if (kind == "shelf")
    {
        q.shape = "shelf";
        q.size_m = {d.uniform(0.35, 0.45), d.uniform(0.8, 1.4), d.uniform(1.4, 1.9)};
        o.against_wall = true;
    }
    else if (kind == "cabinet")
    {
        q.shape = "box";
        q.size_m = {d.uniform(0.6, 1.2), d.uniform(0.4, 0.6), d.uniform(0.8, 1.4)};
        o.against_wall = true;
    }
    else if (kind == "table")
    {
        q.shape = "table";
        q.size_m = {d.uniform(0.7, 1.3), d.uniform(0.45, 0.7), d.uniform(0.65, 0.8)};
    }
    else  // crate
    {
        q.shape = "box";
        q.size_m = {d.uniform(0.3, 0.7), d.uniform(0.3, 0.6), d.uniform(0.3, 0.7)};
    }
    return o;
}

std::string numbers(std::initializer_list<double> v)
{
    std::string s;
    for (double x : v) s += (s.empty() ? "" : ", ") + mrpt::format("%.4f", x);
    return s;
}

/// Label-only renders of the path at reduced resolution with a widened field of view.
class ViewCheck
{
   public:
    ViewCheck(const RandomSceneParams& p, const CameraParams& cam, RgbdScene& scene,
              const RobotPath& path)
        : cam_(cam), scene_(scene), path_(path)
    {
        const PinholeModel full = pinholeFrom(cam);
        pin_.width = std::max(16, static_cast<int>(std::lround(full.width * p.check_scale)));
        pin_.height = std::max(12, static_cast<int>(std::lround(full.height * p.check_scale)));
        const double sx = static_cast<double>(pin_.width) / full.width;
        const double sy = static_cast<double>(pin_.height) / full.height;
        pin_.fx = full.fx * sx / p.check_fov_widening;
        pin_.fy = full.fy * sy / p.check_fov_widening;
        pin_.cx = (full.cx + 0.5) * sx - 0.5;
        pin_.cy = (full.cy + 0.5) * sy - 0.5;
    }
    /// Pixels of label `id` in frame k with the scene as it is now.
    size_t pixels(size_t k, uint16_t id)
    {
        const auto& f = path_.frames.at(k);
        scene_.render(pin_, cameraPoseInWorld(cam_, f.x, f.y, f.theta, f.t_ns * 1e-9), buf_, 2,
                      true);
        return static_cast<size_t>(std::count(buf_.labels.begin(), buf_.labels.end(), id));
    }
    size_t imagePixels() const { return static_cast<size_t>(pin_.width) * pin_.height; }

   private:
    CameraParams cam_;
    RgbdScene& scene_;
    const RobotPath& path_;
    PinholeModel pin_;
    RenderBuffers buf_;
};

ObjectPose toPose(const ObjectParams& o, const std::array<double, 3>& p, bool present)
{
    ObjectPose q;
    q.x = p[0];
    q.y = p[1];
    q.yaw = p[2] * kDeg;
    q.base_z = o.base_z_m;
    q.present = present;
    return q;
}
}  // namespace

void RandomSceneParams::load(const Config& cfg)
{
    const std::string S = "random";
    room_x_m = readInterval(cfg, "room_x_m", room_x_m);
    room_y_m = readInterval(cfg, "room_y_m", room_y_m);
    room_z_m = readInterval(cfg, "room_z_m", room_z_m);
    checkInterval(cfg, "room_x_m", room_x_m, 3.0, 30.0);
    checkInterval(cfg, "room_y_m", room_y_m, 3.0, 30.0);
    checkInterval(cfg, "room_z_m", room_z_m, 2.0, 6.0);
    DEKF_LOAD(cfg, S, (*this), texels_per_m);
    core::checkPositive(cfg, S, "texels_per_m", texels_per_m);
    path_margin_m = readInterval(cfg, "path_margin_m", path_margin_m);
    checkInterval(cfg, "path_margin_m", path_margin_m, 0.8, 3.0);
    DEKF_LOAD(cfg, S, (*this), waypoint_jitter_m);
    core::checkRange(cfg, S, "waypoint_jitter_m", waypoint_jitter_m, 0.0, 0.5);
    DEKF_LOAD(cfg, S, (*this), extra_waypoint_probability);
    core::checkRange(cfg, S, "extra_waypoint_probability", extra_waypoint_probability, 0.0, 1.0);
    DEKF_LOAD(cfg, S, (*this), laps);
    core::checkRange(cfg, S, "laps", laps, 2, 10);
    max_speed_mps = readInterval(cfg, "max_speed_mps", max_speed_mps);
    checkInterval(cfg, "max_speed_mps", max_speed_mps, 0.05, 2.0);
    max_turn_rate_dps = readInterval(cfg, "max_turn_rate_dps", max_turn_rate_dps);
    checkInterval(cfg, "max_turn_rate_dps", max_turn_rate_dps, 5, 180);
    DEKF_LOAD(cfg, S, (*this), robot_radius_m);
    core::checkRange(cfg, S, "robot_radius_m", robot_radius_m, 0.05, 0.6);
    DEKF_LOAD(cfg, S, (*this), robot_clearance_m);
    core::checkRange(cfg, S, "robot_clearance_m", robot_clearance_m, 0.0, 1.0);
    camera_x_m = readInterval(cfg, "camera_x_m", camera_x_m);
    checkInterval(cfg, "camera_x_m", camera_x_m, -0.5, 0.5);
    camera_height_m = readInterval(cfg, "camera_height_m", camera_height_m);
    checkInterval(cfg, "camera_height_m", camera_height_m, 0.1, 2.0);
    camera_tilt_down_deg = readInterval(cfg, "camera_tilt_down_deg", camera_tilt_down_deg);
    checkInterval(cfg, "camera_tilt_down_deg", camera_tilt_down_deg, -30, 45);
    ticks_per_m = readInterval(cfg, "ticks_per_m", ticks_per_m);
    checkInterval(cfg, "ticks_per_m", ticks_per_m, 100, 1e6);
    wheel_base_m = readInterval(cfg, "wheel_base_m", wheel_base_m);
    checkInterval(cfg, "wheel_base_m", wheel_base_m, 0.1, 1.0);
    wheel_base_error = readInterval(cfg, "wheel_base_error", wheel_base_error);
    checkInterval(cfg, "wheel_base_error", wheel_base_error, -0.2, 0.2);
    wheel_scale_error = readInterval(cfg, "wheel_scale_error", wheel_scale_error);
    checkInterval(cfg, "wheel_scale_error", wheel_scale_error, -0.2, 0.2);
    slip_sigma_per_sqrt_m = readInterval(cfg, "slip_sigma_per_sqrt_m", slip_sigma_per_sqrt_m);
    checkInterval(cfg, "slip_sigma_per_sqrt_m", slip_sigma_per_sqrt_m, 0.0, 0.1);
    objects = readInterval(cfg, "objects", objects);
    checkInterval(cfg, "objects", objects, 3, 20);
    events = readInterval(cfg, "events", events);
    checkInterval(cfg, "events", events, 2, 10);
    DEKF_LOAD(cfg, S, (*this), add_probability);
    core::checkRange(cfg, S, "add_probability", add_probability, 0.0, 1.0);
    event_window_laps = readInterval(cfg, "event_window_laps", event_window_laps);
    checkInterval(cfg, "event_window_laps", event_window_laps, 0.1, laps - 0.1);
    DEKF_LOAD(cfg, S, (*this), event_spacing_s);
    core::checkNonNegative(cfg, S, "event_spacing_s", event_spacing_s);
    DEKF_LOAD(cfg, S, (*this), seen_min_share);
    core::checkRange(cfg, S, "seen_min_share", seen_min_share, 0.0, 0.5);
    DEKF_LOAD(cfg, S, (*this), seen_min_frames);
    core::checkRange(cfg, S, "seen_min_frames", seen_min_frames, 1, 10000);
    DEKF_LOAD(cfg, S, (*this), check_scale);
    core::checkRange(cfg, S, "check_scale", check_scale, 0.05, 1.0);
    DEKF_LOAD(cfg, S, (*this), check_fov_widening);
    core::checkRange(cfg, S, "check_fov_widening", check_fov_widening, 1.0, 2.0);
    DEKF_LOAD(cfg, S, (*this), attempts);
    core::checkRange(cfg, S, "attempts", attempts, 1, 1000);
}

void generateRandomScene(Config& cfg, const RandomSceneParams& p, uint64_t seed)
{
    for (const auto& s : cfg.sections())
        if (RgbdScenario::isSceneSection(s))
            throw core::ConfigError(cfg.origin() + ": section [" + s +
                                    "] is drawn by [random]; remove it from the file");
    // Scene draws are independent of the sensor noise, which the simulator draws from `seed`.
    Draw d(seed * 0x9E3779B97F4A7C15ULL + 0x5CE7E5EEDULL);

    // Camera mount (only what [camera] does not give) and the frame period.
    CameraParams cam = RgbdScenario::loadCamera(Config(cfg), p.room_z_m.hi);
    auto mount = [&](const char* key, double value, double& member)
    {
        if (cfg.hasKey("camera", key)) return;
        member = value;
        cfg.set("camera", key, mrpt::format("%.4f", value));
    };
    mount("x_m", d.uniform(p.camera_x_m), cam.x_m);
    mount("height_m", d.uniform(p.camera_height_m), cam.height_m);
    mount("tilt_down_deg", d.uniform(p.camera_tilt_down_deg), cam.tilt_down_deg);
    const double fp = 1.0 / cam.frame_rate_hz;

    Planner pl(p, d);
    pl.room.size_x_m = d.uniform(p.room_x_m);
    pl.room.size_y_m = d.uniform(p.room_y_m);
    pl.room.size_z_m = d.uniform(p.room_z_m);
    pl.room.texels_per_m = p.texels_per_m;
    pl.room.texture_seed = d.rng()() % 1000000007ULL;

    // Robot and odometry (the robot's own calibration errors).
    OdometryParams odo;
    pl.robot.wheel_base_m = d.uniform(p.wheel_base_m);
    pl.robot.max_speed_mps = d.uniform(p.max_speed_mps);
    pl.robot.max_turn_rate_dps = d.uniform(p.max_turn_rate_dps);
    pl.robot.robot_radius_m = p.robot_radius_m;
    pl.robot.laps = p.laps;
    odo.ticks_per_m = std::round(d.logUniform(p.ticks_per_m));
    odo.wheel_base_m = pl.robot.wheel_base_m * (1 + d.uniform(p.wheel_base_error));
    odo.left_scale_error = d.uniform(p.wheel_scale_error);
    odo.right_scale_error = d.uniform(p.wheel_scale_error);
    odo.slip_sigma_per_sqrt_m = d.uniform(p.slip_sigma_per_sqrt_m);

    // The loop: a rectangle at path_margin_m from the walls, corners jittered, maybe a fifth
    // waypoint on a long side; a random start corner and direction.
    pl.margin = d.uniform(p.path_margin_m);
    const double m = pl.margin, X = pl.room.size_x_m, Y = pl.room.size_y_m;
    if (X - 2 * m < 1.0 || Y - 2 * m < 1.0)
        throw core::ConfigError(cfg.origin() + ": [random] path_margin_m leaves no loop in a " +
                                mrpt::format("%.2f m x %.2f m room (seed %llu)", X, Y,
                                             static_cast<unsigned long long>(seed)));
    std::vector<std::array<double, 2>> corners = {{m, m}, {X - m, m}, {X - m, Y - m}, {m, Y - m}};
    for (auto& c : corners)
    {
        c[0] += d.uniform(-p.waypoint_jitter_m, p.waypoint_jitter_m);
        c[1] += d.uniform(-p.waypoint_jitter_m, p.waypoint_jitter_m);
    }
    if (d.chance(p.extra_waypoint_probability))
    {
        // Midpoint of the longer side (0-1 along x when X >= Y), pulled towards the room centre.
        const size_t side = X >= Y ? (d.chance(0.5) ? 0 : 2) : (d.chance(0.5) ? 1 : 3);
        const auto& a = corners[side];
        const auto& b = corners[(side + 1) % 4];
        std::array<double, 2> mid = {0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1])};
        const double pull = d.uniform(0.0, 0.4);
        mid[0] +=
            pull * (X / 2 - mid[0]) / std::max(1e-9, std::hypot(X / 2 - mid[0], Y / 2 - mid[1]));
        mid[1] +=
            pull * (Y / 2 - mid[1]) / std::max(1e-9, std::hypot(X / 2 - mid[0], Y / 2 - mid[1]));
        corners.insert(corners.begin() + static_cast<long>(side) + 1, mid);
    }
    if (d.chance(0.5)) std::reverse(corners.begin(), corners.end());
    std::rotate(corners.begin(), corners.begin() + d.index(corners.size()), corners.end());
    for (const auto& c : corners)
    {
        pl.robot.waypoints.push_back(c[0]);
        pl.robot.waypoints.push_back(c[1]);
    }
    {
        std::mt19937_64 path_rng(seed);  // the true path does not depend on the encoder noise
        pl.path = simulateRobotPath(pl.robot, odo, cam.frame_rate_hz, path_rng);
    }
    const size_t n_frames = pl.path.frames.size();

    // Objects: kinds drawn with these weights, each at a free place.
    const std::vector<std::pair<std::string, double>> kinds = {
        {"crate", 0.3}, {"panel", 0.25}, {"table", 0.2}, {"cabinet", 0.15}, {"shelf", 0.1}};
    auto drawKind = [&]
    {
        double u = d.uniform(0, 1);
        for (const auto& [k, w] : kinds)
            if ((u -= w) < 0) return k;
        return kinds.back().first;
    };
    const int n_objects = d.integer(p.objects);
    for (int i = 0, tries = 0; static_cast<int>(pl.objects.size()) < n_objects && tries < 200;
         ++tries)
    {
        PlannedObject o = drawObject(drawKind(), i + 1, d);
        std::array<double, 3> pose{};
        if (!pl.freePose(o, pose)) continue;
        o.params.pose = pose;
        pl.occupied.push_back(footprintOf(o.params, pose));
        pl.objects.push_back(o);
        ++i;
    }
    if (pl.objects.size() < 3)
        throw core::ConfigError(cfg.origin() + mrpt::format(": [random] found room for only %zu "
                                                            "objects (seed %llu)",
                                                            pl.objects.size(),
                                                            static_cast<unsigned long long>(seed)));
    // A candidate object that may appear through an event (not present at the start).
    {
        PlannedObject o = drawObject(d.chance(0.5) ? "crate" : "table", 0, d);
        o.params.name = "added_" + o.params.name.substr(0, o.params.name.find('_'));
        o.params.present = false;
        o.params.pose = {0.5 * X, 0.5 * Y, 0};  // placed by its add event
        pl.objects.push_back(o);
    }
    const size_t added_index = pl.objects.size() - 1;

    // The renderer of the visibility checks (all objects, the added one absent).
    std::vector<ObjectParams> params;
    for (const auto& o : pl.objects) params.push_back(o.params);
    RgbdScene scene(pl.room, params);
    ViewCheck view(p, cam, scene, pl.path);
    const size_t min_px =
        std::max<size_t>(1, static_cast<size_t>(p.seen_min_share * view.imagePixels()));

    // How long each object is seen before any change (mapped before its event).
    std::vector<std::vector<uint32_t>> seen_before(pl.objects.size());
    const double T1 = pl.path.lap_end_s.empty() ? 0.5 * n_frames * fp : pl.path.lap_end_s[0];
    const size_t k_lo = std::max<size_t>(1, static_cast<size_t>(p.event_window_laps.lo * T1 / fp));
    const size_t k_hi =
        std::min(n_frames - 2, static_cast<size_t>(p.event_window_laps.hi * T1 / fp));
    {
        std::vector<uint32_t> count(pl.objects.size(), 0);
        for (size_t k = 0; k < k_hi; ++k)
        {
            for (size_t i = 0; i < pl.objects.size(); ++i)
            {
                if (i == added_index) continue;
                if (view.pixels(k, RgbdScene::objectLabel(i)) >= min_px) ++count[i];
            }
            for (size_t i = 0; i < pl.objects.size(); ++i) seen_before[i].push_back(count[i]);
        }
    }
    const auto reach = static_cast<size_t>(std::floor(0.5 / fp + 1e-9));  // [events] clearance_s
    const size_t guard = std::max<size_t>(reach, 1) + 1;

    struct PlannedEvent
    {
        std::string kind;  ///< move | move_seen | remove | add
        size_t object = 0;
        size_t frame = 0;
        std::array<double, 3> to{};
    };
    std::vector<PlannedEvent> plan;
    const auto base_occupied = pl.occupied;
    for (int attempt = 0; attempt < p.attempts && plan.empty(); ++attempt)
    {
        // The kinds of this plan: a move seen again, a removal, maybe an addition, the rest
        // moves or removals; in random order.
        const int n_events = d.integer(p.events);
        std::vector<std::string> kinds_of = {"move_seen", "remove"};
        if (d.chance(p.add_probability)) kinds_of.push_back("add");
        while (static_cast<int>(kinds_of.size()) < n_events)
            kinds_of.push_back(d.chance(0.65) ? "move" : "remove");
        std::shuffle(kinds_of.begin(), kinds_of.end(), d.rng());

        pl.occupied = base_occupied;
        for (size_t i = 0; i < pl.objects.size(); ++i)
            scene.setObjectPose(i, toPose(pl.objects[i].params, pl.objects[i].params.pose,
                                          pl.objects[i].params.present));
        std::vector<bool> changed(pl.objects.size(), false);
        std::vector<PlannedEvent> events;
        size_t k_cursor = k_lo;
        bool ok = true;
        for (const auto& kind : kinds_of)
        {
            bool placed = false;
            for (int cand = 0; cand < 12 && !placed; ++cand)
            {
                if (k_cursor + guard >= k_hi) break;
                PlannedEvent ev;
                ev.kind = kind;
                if (kind == "add")
                    ev.object = added_index;
                else
                {
                    std::vector<size_t> eligible;
                    for (size_t i = 0; i < pl.objects.size(); ++i)
                        if (i != added_index && !changed[i] &&
                            seen_before[i][k_cursor] >= static_cast<uint32_t>(p.seen_min_frames))
                            eligible.push_back(i);
                    if (eligible.empty()) break;
                    ev.object = eligible[static_cast<size_t>(d.index(eligible.size()))];
                }
                const auto& obj = pl.objects[ev.object];
                const uint16_t id = RgbdScene::objectLabel(ev.object);
                if (kind != "remove" && !pl.freePose(obj, ev.to)) continue;
                // The event frame: the first from a random start whose neighbourhood shows
                // neither place (the new one as a ghost).
                const ObjectPose now = scene.objectPose(ev.object);
                if (kind != "remove")
                    scene.setGhosts({RgbdScene::Ghost{ev.object, toPose(obj.params, ev.to, true)}});
                const size_t start =
                    k_cursor + static_cast<size_t>(d.uniform(0, 0.3) * (k_hi - k_cursor));
                size_t clear_from = start > guard ? start - guard : 0, found = 0;
                for (size_t k = clear_from; k <= k_hi && found == 0; ++k)
                {
                    if (view.pixels(k, id) > 0)
                        clear_from = k + 1;
                    else if (k >= clear_from + 2 * guard && k - guard >= start)
                        found = k - guard;
                }
                scene.setGhosts({});
                if (found == 0) continue;
                if (kind == "move_seen")
                {
                    // Seen again: the object at its new place in enough later frames.
                    scene.setObjectPose(ev.object, toPose(obj.params, ev.to, true));
                    int frames = 0;
                    for (size_t k = found + guard; k < n_frames && frames < p.seen_min_frames; ++k)
                        if (view.pixels(k, id) >= min_px) ++frames;
                    scene.setObjectPose(ev.object, now);
                    if (frames < p.seen_min_frames) continue;
                }
                ev.frame = found;
                if (kind == "remove")
                {
                    ObjectPose gone = now;
                    gone.present = false;
                    scene.setObjectPose(ev.object, gone);
                }
                else
                {
                    scene.setObjectPose(ev.object, toPose(obj.params, ev.to, true));
                    pl.occupied.push_back(footprintOf(obj.params, ev.to));
                }
                changed[ev.object] = true;
                k_cursor =
                    found + std::max<size_t>(guard, static_cast<size_t>(p.event_spacing_s / fp));
                events.push_back(ev);
                placed = true;
            }
            if (!placed)
            {
                ok = false;
                break;
            }
        }
        if (ok) plan = events;
    }
    if (plan.empty())
        throw core::ConfigError(
            cfg.origin() +
            mrpt::format(": [random] no event plan found in %d attempts (seed %llu): widen "
                         "event_window_laps or lower seen_min_frames",
                         p.attempts, static_cast<unsigned long long>(seed)));

    // Write the scenario.
    cfg.set("room", "size_x_m", mrpt::format("%.4f", pl.room.size_x_m));
    cfg.set("room", "size_y_m", mrpt::format("%.4f", pl.room.size_y_m));
    cfg.set("room", "size_z_m", mrpt::format("%.4f", pl.room.size_z_m));
    cfg.set("room", "texels_per_m", mrpt::format("%g", pl.room.texels_per_m));
    cfg.set("room", "texture_seed", std::to_string(pl.room.texture_seed));
    std::string wp;
    for (double v : pl.robot.waypoints) wp += (wp.empty() ? "" : ", ") + mrpt::format("%.4f", v);
    cfg.set("robot", "waypoints", wp);
    cfg.set("robot", "laps", std::to_string(pl.robot.laps));
    cfg.set("robot", "max_speed_mps", mrpt::format("%.4f", pl.robot.max_speed_mps));
    cfg.set("robot", "max_turn_rate_dps", mrpt::format("%.4f", pl.robot.max_turn_rate_dps));
    cfg.set("robot", "wheel_base_m", mrpt::format("%.4f", pl.robot.wheel_base_m));
    cfg.set("robot", "robot_radius_m", mrpt::format("%.4f", pl.robot.robot_radius_m));
    cfg.set("odometry", "ticks_per_m", mrpt::format("%.0f", odo.ticks_per_m));
    cfg.set("odometry", "wheel_base_m", mrpt::format("%.5f", odo.wheel_base_m));
    cfg.set("odometry", "left_scale_error", mrpt::format("%.5f", odo.left_scale_error));
    cfg.set("odometry", "right_scale_error", mrpt::format("%.5f", odo.right_scale_error));
    cfg.set("odometry", "slip_sigma_per_sqrt_m", mrpt::format("%.5f", odo.slip_sigma_per_sqrt_m));
    std::string names;
    const bool with_add = std::any_of(plan.begin(), plan.end(),
                                      [](const PlannedEvent& e) { return e.kind == "add"; });
    for (size_t i = 0; i < pl.objects.size(); ++i)
    {
        if (i == added_index && !with_add) continue;
        const auto& o = pl.objects[i].params;
        names += (names.empty() ? "" : ", ") + o.name;
        const std::string S = "object_" + o.name;
        cfg.set(S, "shape", o.shape);
        cfg.set(S, "size_m", numbers({o.size_m[0], o.size_m[1], o.size_m[2]}));
        cfg.set(S, "pose", numbers({o.pose[0], o.pose[1], o.pose[2]}));
        cfg.set(S, "base_z_m", mrpt::format("%.4f", o.base_z_m));
        if (!o.present) cfg.set(S, "present", "false");
    }
    cfg.set("objects", "names", names);
    std::string ev_names;
    for (size_t e = 0; e < plan.size(); ++e)
    {
        const auto& ev = plan[e];
        const std::string action = ev.kind == "move_seen" ? "move" : ev.kind;
        const std::string name =
            mrpt::format("%zu_", e + 1) + action + "_" + pl.objects[ev.object].params.name;
        ev_names += (ev_names.empty() ? "" : ", ") + name;
        const std::string S = "event_" + name;
        // A quarter frame before the frame, so that it takes effect exactly there.
        cfg.set(S, "time_s", mrpt::format("%.6f", (static_cast<double>(ev.frame) - 0.25) * fp));
        cfg.set(S, "object", pl.objects[ev.object].params.name);
        cfg.set(S, "action", action);
        if (action != "remove") cfg.set(S, "to", numbers({ev.to[0], ev.to[1], ev.to[2]}));
    }
    cfg.set("events", "names", ev_names);
    cfg.set("events", "clearance_s", "0.5");
}

}  // namespace dekf::sim
