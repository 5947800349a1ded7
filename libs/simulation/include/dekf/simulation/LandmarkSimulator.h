#pragma once
/// \file LandmarkSimulator.h
/// The 2D landmark world of the paper's section 3 (T. Bailey's EKF-SLAM simulator settings, see
/// method.md section 6): a vehicle steering through waypoints for several loops, a range-bearing
/// sensor with known landmark IDs, and K landmarks moved between loops while out of view.
/// The output is a list of MRPT rawlog objects plus ground truth.

#include <dekf/core/Config.h>
#include <dekf/core/GroundTruth.h>
#include <mrpt/serialization/CSerializable.h>

#include <Eigen/Core>
#include <cstdint>
#include <string>
#include <vector>

namespace dekf::sim
{
/// Landmarks and waypoints of a planar world (webmap.txt layout: `lm 2 N`, `wp 2 M`).
struct LandmarkWorld
{
    std::vector<Eigen::Vector2d> landmarks;
    std::vector<Eigen::Vector2d> waypoints;
};

/// Parses a webmap-style text file; throws naming file and line.
LandmarkWorld loadWebmap(const std::string& path);

struct LandmarkSimParams
{
    // [world]
    std::string map_file;           ///< webmap-style file; empty: use `landmarks` and `waypoints`
    std::vector<double> landmarks;  ///< x1 y1 x2 y2 ... (metres)
    std::vector<double> waypoints;  ///< x1 y1 x2 y2 ... (metres)
    // [vehicle]
    std::string model = "bicycle";  ///< bicycle (Bailey's) | diff_drive (method.md eq. 8)
    double speed_mps = 3.0;
    double max_steer_deg = 30.0;
    double steer_rate_deg_s = 20.0;
    double wheel_base_m = 4.0;   ///< bicycle axle distance (also sets the diff_drive turn rate)
    double track_width_m = 0.5;  ///< diff_drive: distance between the wheels (eq. 8's b)
    double dt_control_s = 0.025;
    double speed_std_mps = 0.3;          ///< bicycle: speed noise per control step
    double steer_std_deg = 3.0;          ///< bicycle: steering noise per control step
    double wheel_std_per_sqrt_m = 0.02;  ///< diff_drive: wheel travel noise
    double ticks_per_m = 10000.0;        ///< diff_drive: encoder resolution
    int loops = 2;
    double waypoint_reach_m = 1.0;
    // [sensor]
    double dt_observe_s = 0.2;
    double max_range_m = 30.0;
    double min_range_m = 0.0;
    double fov_deg = 180.0;
    double range_std_m = 0.1;
    double bearing_std_deg = 1.0;
    double detection_probability = 1.0;
    bool detect_ids = true;  ///< false: observations carry no landmark ID (INVALID_LANDMARK_ID)
    // [moves]
    int moved_count = 0;  ///< K
    double move_min_distance_m = 10.0;
    double move_near_path_m = 15.0;   ///< new place within this distance of the waypoint path
    double move_view_margin_m = 5.0;  ///< old and new place farther than max_range + margin
    // [output]
    std::string rawlog_format = "action_sf";  ///< action_sf | observations

    void load(const core::Config& cfg);
};

struct LandmarkSimResult
{
    std::vector<mrpt::serialization::CSerializable::Ptr> records;
    core::GroundTruth truth;
    size_t steps = 0;
    double duration_s = 0;
};

/// Runs the simulation; same params and seed give the same output bit for bit.
LandmarkSimResult simulateLandmarks(const LandmarkSimParams& p, uint64_t seed);

/// Writes the records as a gz-compressed rawlog and the ground truth beside it.
void writeRawlog(const LandmarkSimResult& r, const std::string& rawlog_path);

}  // namespace dekf::sim
