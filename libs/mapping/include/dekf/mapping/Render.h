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
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

namespace dekf::mapping
{
/// What a render shows, in the world frame (z up).
struct RenderScene
{
    std::vector<Eigen::Vector3f> points;             ///< static map points
    std::vector<std::array<uint8_t, 3>> points_bgr;  ///< same length as points, or empty
    struct Landmark
    {
        Eigen::Vector3d p = Eigen::Vector3d::Zero();  ///< current (new) place
        bool dynamic = false;
        bool located = true;         ///< false: new place unknown (only the old place is drawn)
        bool has_old_place = false;  ///< dynamic: the place it had while static
        Eigen::Vector3d p_old = Eigen::Vector3d::Zero();
    };
    std::vector<Landmark> landmarks;
    std::vector<Eigen::Vector3d> trajectory_est;  ///< robot (or camera) positions
    std::vector<Eigen::Vector3d> trajectory_gt;   ///< empty without ground truth
    /// Title line drawn at the top of the image; empty: "top-down view" / "perspective view".
    std::string title;
};

struct RenderParams
{
    /// false: callers (the pipeline) write no renders; the render functions ignore it.
    bool enabled = true;
    /// Image size of both views, pixels, in [64, 8192].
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
    double view_distance_factor = 2.2;
    /// Perspective view: map points above this height are not drawn (ceiling), metres; <= 0: all.
    double view_max_z_m = 2.0;

    /// Reads every key of `section` (key = member name), then checks the values like validate()
    /// but with the INI origin in the message.
    void load(const core::Config& cfg, const std::string& section = "render");
    /// Throws core::ConfigError "section.key = value violates ..." on an invalid value
    /// (width_px, height_px in [64, 8192], sizes > 0, view_fov_deg in (1, 170), ...).
    void validate(const std::string& section = "render") const;
};

/// What one render drew (optional output of the render functions).
struct RenderStats
{
    std::size_t points_drawn = 0;
    std::size_t points_nan = 0;      ///< points with a NaN or infinite coordinate, skipped
    std::size_t points_ceiling = 0;  ///< points above the max height, skipped
    std::size_t landmarks_drawn = 0;
    bool empty = false;      ///< no content: a 2 m square about the origin (+ margin) was drawn
    double seconds = 0;      ///< wall time of the whole call (GL, annotation, PNG)
    double gl_seconds = 0;   ///< of which: context, drawing and read-back
    double png_seconds = 0;  ///< of which: PNG encoding and writing
};

/// World rectangle shown by the top-down view and its mapping to pixels (u right, v down,
/// x to the right, y up; metres per pixel equal on both axes).
struct TopdownView
{
    double x_min = 0, y_min = 0;  ///< world coordinates of the image's bottom-left corner
    double x_max = 0, y_max = 0;  ///< world coordinates of the image's top-right corner
    int width_px = 0, height_px = 0;
    bool empty = false;
    double pixelsPerMetre() const { return width_px / (x_max - x_min); }
    /// Image coordinates (u, v) of world (x, y); pixel (i, j) covers [i, i+1) x [j, j+1).
    Eigen::Vector2d toPixel(double x, double y) const
    {
        return {(x - x_min) / (x_max - x_min) * width_px,
                (y_max - y) / (y_max - y_min) * height_px};
    }
};

/// The top-down view renderTopdown() uses: bounds of the drawn points (finite, at most
/// topdown_max_z_m high), located landmarks, old places and trajectories, plus the margin,
/// widened on one axis so the aspect ratio matches the image.
TopdownView topdownView(const RenderScene& scene, const RenderParams& p);

/// Renders the top-down view to a PNG; throws std::runtime_error naming the file on failure
/// (cannot create the OSMesa context, cannot write).
/// `png_path` must end in ".png"; the image is written to "<stem>.tmp.png" then renamed.
/// Several renders may run at once in different threads (one OSMesa context per call).
/// An empty scene gives a valid image (grid, legend, title "... (empty scene)").
void renderTopdown(const RenderScene& scene, const RenderParams& p, const std::string& png_path,
                   RenderStats* stats = nullptr);
/// Renders the perspective view to a PNG; throws like renderTopdown.
void renderPerspective(const RenderScene& scene, const RenderParams& p, const std::string& png_path,
                       RenderStats* stats = nullptr);

}  // namespace dekf::mapping
