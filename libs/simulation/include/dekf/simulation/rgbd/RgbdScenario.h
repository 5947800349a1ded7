#pragma once
/// \file RgbdScenario.h
/// The parameters of a synthetic RGB-D room scenario, loaded from the INI sections [room],
/// [robot], [camera], [odometry], [objects], [object_<name>], [events], [event_<name>] and
/// [output]. Every key is documented in docs/simulation_rgbd.md; the key equals the member name.

#include <dekf/core/Config.h>

#include <array>
#include <cstdint>
#include <string>
#include <vector>

namespace dekf::sim
{
/// [room]: an axis-aligned room [0, size_x] x [0, size_y] x [0, size_z] (floor at z = 0).
struct RoomParams
{
    double size_x_m = 6.0;      ///< room extent along world x
    double size_y_m = 5.0;      ///< room extent along world y
    double size_z_m = 2.6;      ///< ceiling height
    double texels_per_m = 200;  ///< resolution of the procedural textures
    uint64_t texture_seed = 1;  ///< seed of the scene's textures (the noise seed is separate)
};

/// [robot]: a differential-drive base following closed loops of waypoints.
struct RobotParams
{
    std::vector<double> waypoints;  ///< x1,y1, x2,y2, ... (m); the loop closes at the first
    int laps = 2;                   ///< loops over the waypoints
    double max_speed_mps = 0.4;
    double max_turn_rate_dps = 45;
    double max_accel_mps2 = 0.5;
    double max_turn_accel_dps2 = 120;
    double turn_gain = 2.0;           ///< turn rate (rad/s) per rad of heading error
    double waypoint_radius_m = 0.15;  ///< a waypoint is reached inside this distance
    double control_rate_hz = 100;     ///< motion and encoder integration rate
    double wheel_base_m = 0.35;       ///< true distance between the wheels
    double robot_radius_m = 0.25;     ///< must keep this clearance from every object
    double max_duration_s = 3600;     ///< safety limit on the path duration
};

/// [camera]: an RGB-D camera (registered depth and colour) on the robot.
struct CameraParams
{
    int width_px = 640;
    int height_px = 480;
    double fx_px = 525;
    double fy_px = 525;
    double cx_px = 319.5;  ///< default (width_px - 1) / 2
    double cy_px = 239.5;  ///< default (height_px - 1) / 2
    double frame_rate_hz = 30;
    double x_m = 0.10;          ///< mount: forward of the robot origin
    double y_m = 0.0;           ///< mount: left of the robot origin
    double height_m = 0.80;     ///< mount: above the floor
    double yaw_deg = 0;         ///< mount: left of the robot heading
    double tilt_down_deg = 10;  ///< mount: pitch, positive looks down
    double min_depth_m = 0.4;   ///< nearer surfaces have no depth (0 in the range image)
    double max_depth_m = 5.0;   ///< farther surfaces have no depth
    double depth_noise_coeff_per_m = 0.0014;  ///< sigma_depth = coeff * depth^2
    double stereo_baseline_m = 0.075;         ///< for disparity quantisation
    double disparity_step_px = 0.125;         ///< disparity quantisation step; 0 = off
    double max_incidence_deg = 80;            ///< larger ray/normal angles give no depth
    /// No depth where a 4-neighbour's depth differs by more than this share of the depth
    /// (depth discontinuities at object edges); 0 = off.
    double depth_edge_ratio = 0.05;
    double depth_dropout_prob = 0.0;  ///< share of valid depth pixels randomly dropped
    double color_noise_sigma = 2.0;   ///< Gaussian colour noise, 8-bit units
    /// robot: the camera rides the robot base (wheel odometry recorded); handheld: a person
    /// carries it along the same path, rolling and pitching by up to handheld_tilt_deg and
    /// moving up and down by up to handheld_height_m around the mount height, each on its own
    /// period (about handheld_period_s), and there is no wheel odometry (issue 13).
    std::string path = "robot";
    double handheld_tilt_deg = 15;
    double handheld_height_m = 0.3;
    double handheld_period_s = 8;
};

/// [odometry]: wheel encoders and their errors.
struct OdometryParams
{
    double ticks_per_m = 10000;          ///< encoder ticks per metre of wheel travel
    double wheel_base_m = 0.35;          ///< wheel base the odometry assumes (eq. 8 b)
    double left_scale_error = 0.0;       ///< relative error of the left wheel travel (bias)
    double right_scale_error = 0.0;      ///< relative error of the right wheel travel (bias)
    double slip_sigma_per_sqrt_m = 0.0;  ///< random wheel travel error, m per sqrt(m)
};

/// [object_<name>]: one rigid object (several boxes sharing one id).
struct ObjectParams
{
    std::string name;
    std::string shape = "box";                    ///< box | panel | table | shelf
    std::array<double, 3> size_m{0.5, 0.5, 0.5};  ///< x, y, z extents (object frame)
    std::array<double, 3> pose{1, 1, 0};          ///< x_m, y_m, yaw_deg of the footprint centre
    double base_z_m = 0;                          ///< height of the object's bottom above the floor
    bool present = true;                          ///< false: only appears through an "add" event
};

/// [event_<name>]: a semi-static change, applied at the first frame at or after time_s.
struct EventParams
{
    std::string name;
    double time_s = 0;  ///< seconds after the first frame
    std::string object;
    std::string action = "move";        ///< move | remove | add
    std::array<double, 3> to{0, 0, 0};  ///< x_m, y_m, yaw_deg (move and add)
    double to_base_z_m = -1;            ///< new base height; < 0 keeps the current one
};

/// [output]
struct OutputParams
{
    std::string image_storage = "inline";  ///< inline | external (<stem>_Images/*.png)
    int gz_level = 1;                      ///< 0..9 for the rawlog's gzip stream
    std::string gz_strategy = "huffman";   ///< huffman (fast) | default (as MRPT writes)
    bool write_labels = true;              ///< per-frame 16-bit PNG object-id images
    double start_time_s = 1000;            ///< timestamp of the first frame
    int threads = 2;                       ///< rendering threads (0 = hardware concurrency)
};

struct RgbdScenario
{
    RoomParams room;
    RobotParams robot;
    CameraParams camera;
    OdometryParams odometry;
    std::vector<ObjectParams> objects;
    std::vector<EventParams> events;
    double event_clearance_s = 0.5;  ///< [events] the object stays out of view +- this long
    OutputParams output;

    /// Reads and validates every key; throws core::ConfigError naming the key.
    static RgbdScenario load(const core::Config& cfg);
    /// Reads and validates [camera] alone (the mount height must stay below `room_height_m`).
    static CameraParams loadCamera(const core::Config& cfg, double room_height_m);
    /// Index of the object called `name`, or -1.
    int objectIndex(const std::string& name) const;
    /// Sections of the scene itself: [room], [robot], [odometry], [objects], [events],
    /// [object_*], [event_*] (what a random scene draws; [camera] and [output] are the
    /// sensor's and the files').
    static bool isSceneSection(const std::string& section);
    /// Every section the scenario reads: the scene's, [camera] and [output].
    static bool isScenarioSection(const std::string& section);
};

}  // namespace dekf::sim
