#pragma once
/// \file Render.h
/// Offscreen export through OSMesa (no display, no X server): a top-down view of the static map
/// with landmarks and trajectories, and a perspective view of the map with the trajectory.
/// OpenGL draws the geometry; legend, labels and scale bar are drawn on the read-back image.
///
/// INI section [render] (RenderParams::load).

#include <dekf/core/Config.h>

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <string>
#include <vector>

namespace dekf::mapping
{
/// What a render shows, in the world frame (z up).
struct RenderScene
{
    std::vector<Eigen::Vector3f> points;            ///< static map points
    std::vector<std::array<uint8_t, 3>> points_bgr;  ///< same length as points, or empty
    struct Landmark
    {
        Eigen::Vector3d p = Eigen::Vector3d::Zero();  ///< current (new) place
        bool dynamic = false;
        bool located = true;        ///< false: new place unknown (only the old place is drawn)
        bool has_old_place = false;  ///< dynamic: the place it had while static
        Eigen::Vector3d p_old = Eigen::Vector3d::Zero();
    };
    std::vector<Landmark> landmarks;
    std::vector<Eigen::Vector3d> trajectory_est;  ///< robot (or camera) positions
    std::vector<Eigen::Vector3d> trajectory_gt;   ///< empty without ground truth
};

struct RenderParams
{
    bool enabled = true;
    int width_px = 1280;
    int height_px = 960;
    /// Point size of map points and landmarks in pixels.
    double point_size_px = 2.0;
    double landmark_size_px = 7.0;
    /// Top-down view: margin around the content, metres.
    double topdown_margin_m = 0.5;
    /// Top-down view: map points above this height are not drawn (ceiling), metres; <= 0: all.
    double topdown_max_z_m = 2.0;
    /// Perspective view: camera azimuth and elevation about the content's centre, degrees,
    /// vertical field of view, and distance as a multiple of the content's radius.
    double view_azimuth_deg = -60.0;
    double view_elevation_deg = 35.0;
    double view_fov_deg = 45.0;
    double view_distance_factor = 1.6;

    void load(const core::Config& cfg, const std::string& section = "render");
};

/// Renders the top-down view to a PNG; throws std::runtime_error naming the file on failure
/// (cannot create the OSMesa context, cannot write).
void renderTopdown(const RenderScene& scene, const RenderParams& p, const std::string& png_path);
/// Renders the perspective view to a PNG; throws like renderTopdown.
void renderPerspective(const RenderScene& scene, const RenderParams& p, const std::string& png_path);

}  // namespace dekf::mapping
