#pragma once
/// \file Segmentation.h
/// Segmentation of the objects of dynamic landmarks: region growing on the decimated grid of a
/// keyframe (depth-continuous 4-neighbour links from seed pixels and landmark places), and
/// region growing in the voxel map for what is already mapped. Structure points (floor band,
/// dominant planes: StructureModel) join a region but never grow it. Internal to
/// dekf_static_map.

#include <dekf/core/Stages.h>
#include <dekf/mapping/StaticMap.h>

#include <Eigen/Core>
#include <optional>
#include <utility>
#include <vector>

#include "StructureModel.h"
#include "VoxelMap.h"

namespace dekf::mapping::detail
{
/// The decimated points of one keyframe.
struct FrameGrid
{
    int gw = 0, gh = 0;
    std::vector<Eigen::Vector3f> p_world;
    std::vector<float> depth;  ///< 0 = invalid
    std::vector<uint8_t> structure;
    std::vector<uint8_t> member;
    size_t index(int gx, int gy) const { return static_cast<size_t>(gy) * gw + gx; }
};

/// A voxel near a segment's seeds (region growing in the voxel map).
struct MapCand
{
    uint64_t key;
    Eigen::Vector3f c;
    bool structure;
    bool member;
};

/// The extent bound of a region grown in the voxel map: within radius of a seed point (and in
/// the seeds' box grown by the radius, a cheap test first).
struct SeedBall
{
    SeedBall(const std::vector<Eigen::Vector3f>& seed_points, double radius_m);
    bool contains(const Eigen::Vector3f& c) const;
    std::vector<Eigen::Vector3f> points;
    float r2;
    Eigen::Vector3f lo, hi;
};

/// One grid cell per depth_stride_px pixels along rows and columns: the depth (0 where the
/// depth is invalid) and the world point of the pixel at T_wc; structure and member cleared.
void buildGrid(const core::RgbdFrame& f, const mrpt::poses::CPose3D& T_wc, int depth_stride_px,
               FrameGrid& g);

/// Marks in g.member the segments of the dynamic landmarks `lms` in the frame. Seeds: the
/// nearest valid cell (within one) of the pixels `dynamic_px`, and the projections of the
/// landmarks' places with a point within seed_surface_tol_m. Growth over 4-neighbours linked
/// closer than segment_link_m + segment_link_footprints x pixel spacing, within
/// segment_max_radius_m of a seed; g.structure cells join but do not grow.
void segmentFrame(const StaticMapParams& p, const core::RgbdFrame& f,
                  const mrpt::poses::CPose3D& T_wc, const std::vector<core::LandmarkEstimate>& lms,
                  const std::vector<std::pair<double, double>>& dynamic_px, FrameGrid& g);

/// Region growing in the voxel map from seed voxels (`ball` bounds the extent) over centroids
/// closer than map_link_m, structure voxels terminal; returns the member keys, sorted.
void growInMap(const StaticMapParams& p, const VoxelMap& voxels, const StructureModel& structure,
               const std::vector<uint64_t>& seed_keys, const SeedBall& ball,
               std::vector<MapCand>& members);

/// What removeMappedObjects took out of the voxel map.
struct RemovedRegion
{
    /// The centroids of the removed voxels, in key order.
    std::vector<Eigen::Vector3f> centroids;
    /// The extent bound the region was grown in.
    SeedBall ball;
};

/// Removes from the voxel map the objects of the dynamic landmarks of `lms` already mapped:
/// seeds at their places (p_world if located, p_old if has_old_place) where a voxel centroid
/// is within seed_surface_tol_m, grown by growInMap. nullopt when no place has a surface.
std::optional<RemovedRegion> removeMappedObjects(const StaticMapParams& p, VoxelMap& voxels,
                                                 const StructureModel& structure,
                                                 const std::vector<core::LandmarkEstimate>& lms);
}  // namespace dekf::mapping::detail
