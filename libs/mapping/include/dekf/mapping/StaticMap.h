#pragma once
/// \file StaticMap.h
/// Mapping stage "static_map": a static dense map from the depth images at the estimated camera
/// poses, on keyframes, kept as a voxel map (centroid, colour, count per voxel) plus an OctoMap
/// with ray-cast insertion (free space carved). The points of objects that carry dynamic
/// landmarks are segmented (depth-continuous region growing in the image, region growing in the
/// voxel map for what is already mapped, room structure kept out) and kept out of both. The
/// keyframes are processed in order by a worker thread of the stage (`async`), from a snapshot
/// taken in update(). docs/mapping.md describes the method and the INI keys.
///
/// INI section [mapping] (StaticMapParams::load). No PCL or OctoMap types in this header.

#include <dekf/core/Stages.h>

#include <memory>
#include <string>
#include <vector>

namespace dekf::mapping
{
struct StaticMapParams
{
    /// A frame is a keyframe when the camera moved at least this far since the last keyframe.
    double keyframe_min_translation_m = 0.10;
    /// ... or turned at least this much (angle of the relative rotation).
    double keyframe_min_rotation_deg = 10.0;
    /// ... or this many frames passed since the last keyframe (0 = no frame-count rule).
    int keyframe_every_n_frames = 0;
    /// Depth decimation: one pixel in `depth_stride_px` along rows and columns is used.
    int depth_stride_px = 2;
    /// Depths beyond this are not integrated as surface (they still carve free space up to it).
    double max_depth_m = 4.0;
    /// Edge of the voxels of the point cloud (one point per voxel: the centroid).
    double voxel_size_m = 0.02;
    /// A voxel is exported once at least this many depth points fell into it.
    int min_points_per_voxel = 2;
    /// Bound on the voxel map (memory): new voxels are dropped beyond it (with a warning).
    int max_map_voxels = 3000000;
    /// OctoMap leaf size.
    double octomap_resolution_m = 0.04;
    /// Free space is carved along rays to one endpoint per cube of this many leaves (1: every
    /// endpoint leaf, as octomap's insertPointCloud; 2: about 4x fewer rays at range).
    int octomap_ray_stride = 2;
    /// Export the colour of the frames (false: grey points).
    bool use_colour = true;

    /// Keep the objects of dynamic landmarks out of the map (false: a plain map, for comparison).
    bool exclude_dynamic = true;
    /// A seed (a landmark's place) counts only where a surface point is within this distance.
    double seed_surface_tol_m = 0.03;
    /// Extent bound of a segment: points farther than this from every seed are never taken.
    double segment_max_radius_m = 1.0;
    /// Region growing in the image: neighbours link when their 3-D distance is below
    /// segment_link_m + segment_link_footprints * (pixel spacing at that depth).
    double segment_link_m = 0.03;
    double segment_link_footprints = 2.5;
    /// Region growing in the voxel map: voxel centroids closer than this are neighbours.
    double map_link_m = 0.05;
    /// Points below this height (world z, floor at 0) are room structure.
    double floor_band_m = 0.03;
    /// Points within this distance of a dominant plane (wall, ceiling) are room structure.
    /// Structure points join a segment next to it but never grow it.
    double plane_band_m = 0.02;
    /// Dominant planes (RANSAC per keyframe on points above the floor band): vertical or
    /// horizontal within plane_max_tilt_deg, inlier extent (longest run of 10 cm bins along a
    /// horizontal in-plane axis) at least plane_min_extent_m ...
    double plane_max_tilt_deg = 2.0;
    /// Only points up to this depth take part in plane detection (depth noise grows as z^2).
    double plane_max_depth_m = 3.0;
    double plane_min_extent_m = 1.5;
    /// ... and at least this share of the keyframe's points.
    double plane_min_share = 0.05;
    /// RANSAC inlier distance and iterations, planes sought per keyframe.
    double plane_ransac_dist_m = 0.02;
    int plane_ransac_iterations = 150;
    int max_planes_per_keyframe = 3;

    /// Geometric change detection (docs/mapping.md "Change detection"; only with
    /// exclude_dynamic). Appeared: a new voxel whose OctoMap cell was confidently free before this
    /// keyframe (and no occupied cell in its 26-neighbourhood) gets appeared evidence.
    bool detect_appeared = true;
    /// Vanished: a mapped voxel is seen through in a keyframe when the depth image, at its
    /// projection and the 8 neighbouring grid cells, lies farther than vanish_margin_m behind it;
    /// at write(), voxels seen through in vanish_min_keyframes keyframes since their last point
    /// are dropped.
    bool detect_vanished = true;
    /// Appeared: a cell is confidently free at or below this occupancy probability (OctoMap's
    /// clamping minimum is 0.12: about 5 more misses than hits).
    double appear_free_max_probability = 0.13;
    /// Appeared: no occupied OctoMap cell within this many cells of the point's cell (a surface
    /// next to carved space: grazing rays, depth noise, pose error of a few cm, shelf gaps).
    int appear_margin_cells = 2;
    /// Vanished: the depth behind the voxel must exceed its depth by this much.
    double vanish_margin_m = 0.03;
    /// Vanished: keyframes seeing through a voxel (since its last point) before it is dropped.
    int vanish_min_keyframes = 2;
    /// Vanished: the see-through test runs on every N-th keyframe (time: ~4 ms per VGA keyframe).
    int vanish_every_n_keyframes = 2;
    /// Appeared evidence and see-through tests only up to this depth (noise grows as z^2).
    double change_max_depth_m = 3.0;
    /// A voxel seeds a changed object after appeared evidence in this many keyframes (the first
    /// in free space, then re-observed).
    int change_min_keyframes = 2;
    /// ... and only in a cluster (voxels within 2 voxel steps) of at least this many seeds.
    int change_min_cluster_voxels = 40;

    /// Process the keyframes in a worker thread (docs/mapping.md "Worker thread"): update()
    /// takes a snapshot of the keyframe's input and queues it; the result is the same as with
    /// false (the keyframes are processed in order, by one thread).
    bool async = true;
    /// Bound of the queue (memory: a frame each); a full queue makes update() wait.
    int async_max_queued_keyframes = 4;

    void load(const core::Config& cfg, const std::string& section = "mapping");
    /// Throws core::ConfigError "section.key = value violates ..." (cfg names the file).
    void validate(const core::Config& cfg, const std::string& section = "mapping") const;
};

class StaticMap : public core::Mapping
{
   public:
    StaticMap();
    ~StaticMap() override;

    void configure(const core::Config& cfg, const std::string& section) override;
    /// Sets the parameters directly (tests); throws std::invalid_argument on bad values.
    void setParams(const StaticMapParams& p);
    const StaticMapParams& params() const;

    /// Keyframe test and input checks here; the keyframe itself is processed in the worker
    /// (async) or here. Throws the worker's failure of an earlier keyframe.
    void update(const core::Step& step, const core::Backend& backend) override;
    /// Waits for the queued keyframes, then writes map_static.{pcd,ply,bt,ot} atomically
    /// (temporary name, then rename). Throws the worker's failure.
    std::vector<std::string> write(const std::string& out_dir) override;
    /// The queries below wait for the queued keyframes first.
    core::MapPoints staticPoints() const override;
    /// integration, segmentation, export; sub-stages map_insert, map_octomap, map_planes,
    /// map_segment, map_remove, map_change (wall seconds in the keyframe processing);
    /// map_worker_cpu (CPU seconds of the keyframe processing, in the worker when async);
    /// map_queue_wait (seconds the caller waited for the worker: full queue, drain in write()).
    core::StageSeconds stageSeconds() const override;
    /// Tests: the processing of keyframe number `keyframe` (1-based) throws
    /// std::runtime_error(message) (0 = never).
    void failAtKeyframeForTest(size_t keyframe, const std::string& message);

    /// Counters for tests and logs.
    struct Stats
    {
        size_t frames = 0, keyframes = 0;
        size_t voxels = 0;             ///< current voxel-map size
        size_t points_integrated = 0;  ///< depth points added to the voxel map
        size_t points_excluded = 0;    ///< depth points kept out by frame segmentation
        size_t voxels_removed = 0;     ///< voxels removed from the map afterwards
        size_t structure_planes = 0;   ///< dominant planes known
        size_t voxels_dropped = 0;     ///< not added because of max_map_voxels
        double octomap_seconds = 0;    ///< part of "integration" spent in the OctoMap
        size_t change_seeds = 0;       ///< voxels seeding a changed object (appeared)
        size_t voxels_changed = 0;     ///< voxels kept out as part of an appeared object
        size_t voxels_vanished = 0;    ///< voxels dropped at write() as vanished
        double change_seconds = 0;     ///< see-through tests and appeared-object growing
    };
    Stats stats() const;
    /// stats() as named counts: keyframes, voxels, points_integrated, points_excluded,
    /// voxels_removed, voxels_dropped, voxels_changed, voxels_vanished, structure_planes.
    std::map<std::string, size_t> counters() const override;
    /// The current map (voxels with at least min_points_per_voxel points), sorted by voxel.
    core::MapPoints currentPoints() const;

   private:
    struct Impl;
    std::unique_ptr<Impl> impl_;
};

}  // namespace dekf::mapping
