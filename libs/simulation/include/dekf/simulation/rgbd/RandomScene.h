#pragma once
/// \file RandomScene.h
/// Random semi-static RGB-D scenes (issue 12): a whole scenario drawn from a seed, so that the
/// change detection can be measured on rooms, objects, paths, robots and events it was never
/// tuned on. `dekf-simulate --config config/sim/random.ini --seed N` uses it when the config has
/// a [random] section; every key is documented in docs/simulation_rgbd.md.

#include <dekf/core/Config.h>
#include <dekf/simulation/rgbd/RgbdScenario.h>

#include <array>
#include <cstdint>
#include <string>

namespace dekf::sim
{
/// A closed interval [lo, hi] of one [random] key, written `key = lo, hi` (or one number).
struct Interval
{
    double lo = 0, hi = 0;
};

/// [random]: the ranges the scene is drawn from. Sections the generator writes ([room], [robot],
/// [odometry], [objects], [events] and their object_/event_ sections) must not be in the file;
/// [camera] and [output] are taken as given, except the camera mount keys x_m, height_m and
/// tilt_down_deg, drawn here unless [camera] gives them.
struct RandomSceneParams
{
    Interval room_x_m{5.5, 9.0}, room_y_m{4.5, 7.0}, room_z_m{2.5, 3.0};
    double texels_per_m = 200;
    /// Distance of the loop's sides from the walls: the band where objects stand.
    Interval path_margin_m{1.3, 1.7};
    double waypoint_jitter_m = 0.25;          ///< each corner of the loop moves up to this much
    double extra_waypoint_probability = 0.5;  ///< a fifth waypoint on a long side
    int laps = 2;
    Interval max_speed_mps{0.35, 0.55};
    Interval max_turn_rate_dps{35, 60};
    double robot_radius_m = 0.25;
    /// Free space kept between the robot's footprint and any object, on the whole path.
    double robot_clearance_m = 0.15;
    Interval camera_x_m{0.0, 0.2}, camera_height_m{0.5, 1.2}, camera_tilt_down_deg{0, 15};
    /// Odometry calibration of the robot: ticks per metre (drawn log-uniform), true wheel base,
    /// relative error of the wheel base the odometry assumes, per-wheel scale errors, slip.
    Interval ticks_per_m{2000, 20000};
    Interval wheel_base_m{0.3, 0.5};
    Interval wheel_base_error{-0.02, 0.02};
    Interval wheel_scale_error{-0.02, 0.02};
    Interval slip_sigma_per_sqrt_m{0.001, 0.006};
    /// Number of objects (integers, inclusive); added objects are extra.
    Interval objects{5, 9};
    /// Number of events (integers, inclusive); there is always at least one move whose object is
    /// seen again at its new place and one removal.
    Interval events{2, 5};
    double add_probability = 0.5;  ///< chance that one of the events is an object appearing
    /// Events happen in this window, in laps since the start (lap 1 ends at 1.0).
    Interval event_window_laps{0.6, 1.4};
    double event_spacing_s = 1.0;  ///< at least this much time between two events
    /// A frame shows an object when it covers at least this share of the check image.
    double seen_min_share = 0.01;
    /// An object is mapped before its change, and a move is "seen again", with at least this
    /// many frames showing it (before the change at the old place, after it at the new place).
    int seen_min_frames = 10;
    /// The visibility checks of the generator render at this fraction of the image size with a
    /// field of view widened by `check_fov_widening` (a conservative out-of-view test; the
    /// simulator's own check at full resolution follows).
    double check_scale = 0.25;
    double check_fov_widening = 1.15;
    int attempts = 40;  ///< draws of the event plan before giving up

    void load(const core::Config& cfg);
};

/// Draws the scenario of `seed` and writes it into `cfg` as the sections RgbdScenario::load
/// reads (so that the scene in effect, written beside the rawlog, is a plain scenario). Throws
/// core::ConfigError naming [random] and the seed when no valid scene is found.
void generateRandomScene(core::Config& cfg, const RandomSceneParams& p, uint64_t seed);

}  // namespace dekf::sim
