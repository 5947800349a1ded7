#pragma once
/// \file RgbdGroundTruth.h
/// Reader of the ground truth written beside an RGB-D rawlog (docs/simulation_rgbd.md), for the
/// evaluation: robot and camera paths, object boxes over time, moves, frames and label names.

#include <dekf/core/Trajectory.h>

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <map>
#include <string>
#include <vector>

namespace dekf::sim
{
/// One row of `<stem>.gt_objects.csv`: an object's box from `time_s` on.
struct GtObjectBox
{
    double time_s = 0;
    size_t frame = 0;
    uint16_t object_id = 0;
    std::string name, shape;
    bool present = true;
    double x_m = 0, y_m = 0, base_z_m = 0, yaw_deg = 0;
    double size_x_m = 0, size_y_m = 0, size_z_m = 0;

    /// The 8 world corners of the box.
    std::vector<Eigen::Vector3d> corners() const;
    /// True if `p_world` lies inside the box grown by `margin_m` (ignores `present`).
    bool contains(const Eigen::Vector3d& p_world, double margin_m = 0) const;
};

/// One row of `<stem>.gt_moves.csv`. `from`/`to` are x_m, y_m, base_z_m, yaw_deg; NaN where the
/// action has none (from of an add, to of a remove).
struct GtMove
{
    double time_s = 0;
    size_t frame = 0;
    std::string event;
    uint16_t object_id = 0;
    std::string name, action;
    std::array<double, 4> from{}, to{};
};

/// One row of `<stem>.gt_frames.csv`.
struct GtFrame
{
    size_t frame = 0;
    double time_s = 0;
    std::string labels_png;  ///< relative to the rawlog's folder; empty without labels
};

struct RgbdGroundTruth
{
    core::Trajectory robot;   ///< <stem>.gt.tum
    core::Trajectory camera;  ///< <stem>.gt_camera.tum (optical frame)
    std::vector<GtObjectBox> objects;
    std::vector<GtMove> moves;
    std::vector<GtFrame> frames;
    std::map<uint16_t, std::string> label_names;  ///< <stem>.gt_label_ids.csv

    /// Reads every ground-truth file of `rawlog_path`; throws std::runtime_error naming the file
    /// and line on a missing file or a malformed row.
    static RgbdGroundTruth load(const std::string& rawlog_path);
    /// The box of each object in effect at time `t_s` (rows with time_s <= t_s, last wins).
    std::vector<GtObjectBox> objectsAt(double t_s) const;
};

}  // namespace dekf::sim
