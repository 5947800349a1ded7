#pragma once
/// \file ChangeDetection.h
/// Geometric change detection of the static map (docs/mapping.md "Change detection").
/// Appeared: a new voxel in a confidently free OctoMap cell gets evidence; voxels with evidence
/// in change_min_keyframes keyframes seed, in clusters of change_min_cluster_voxels, objects
/// grown in the voxel map and kept out of the export. Vanished: a voxel the depth image sees
/// through counts the keyframe; voxels seen through in vanish_min_keyframes keyframes are
/// dropped. Internal to dekf_static_map.

#include <dekf/core/Stages.h>
#include <dekf/mapping/StaticMap.h>
#include <octomap/OcTreeKey.h>

#include <Eigen/Core>
#include <cstdint>
#include <set>
#include <unordered_map>

#include "Segmentation.h"
#include "StructureModel.h"
#include "VoxelMap.h"

namespace octomap
{
class OcTree;
}

namespace dekf::mapping::detail
{
/// The verdict of inAppearedCell per OctoMap cell, within one keyframe (the tree is unchanged
/// while the keyframe's points are tested).
using AppearedCellCache =
    std::unordered_map<octomap::OcTreeKey, uint8_t, octomap::OcTreeKey::KeyHash>;

/// Appeared evidence of a point: its cell in `tree` is confidently free (at most
/// appear_free_max_probability) and no cell within appear_margin_cells is occupied.
bool inAppearedCell(const StaticMapParams& p, const octomap::OcTree& tree, const Eigen::Vector3f& q,
                    AppearedCellCache& cache);

/// The seeds of appeared objects. Ordered sets: the clustering is deterministic.
struct AppearedSeeds
{
    /// Voxels that reached change_min_keyframes, not yet in a large enough cluster.
    std::set<uint64_t> pending;
    /// The seeds of accepted clusters (grown again at the end: excludeAppeared(all = true)).
    std::set<uint64_t> accepted;
};

/// Counts appeared evidence of voxel `v` (key `key`) in the keyframe of stamp `stamp` (once
/// per keyframe, saturating at 255); at `min_keyframes` keyframes the voxel becomes pending.
void addAppearedEvidence(Voxel& v, uint64_t key, uint16_t stamp, uint8_t min_keyframes,
                         AppearedSeeds& seeds);

/// Clusters the pending seeds (seeds within 2 voxel steps linked); clusters of at least
/// change_min_cluster_voxels are accepted and grown in the voxel map (all = every accepted seed
/// again); the members are marked changed. Returns the voxels newly marked; updates
/// stats.change_seeds and stats.voxels_changed when there was a seed to grow from.
size_t excludeAppeared(const StaticMapParams& p, const StructureModel& structure, bool all,
                       AppearedSeeds& seeds, VoxelMap& voxels, StaticMap::Stats& stats);

/// Vanished evidence: counts the keyframe (camera T_wc, grid g of frame f) in through_kf of
/// every voxel (not changed, with min_points_per_voxel points, up to change_max_depth_m) whose
/// projection and 8 neighbouring grid cells lie farther than vanish_margin_m behind it and are
/// not segment members. Blocks out of the view are skipped.
void seeThrough(const StaticMapParams& p, VoxelMap& voxels, const core::RgbdFrame& f,
                const mrpt::poses::CPose3D& T_wc, const FrameGrid& g);

/// Erases the voxels (not changed) seen through in at least vanish_min_keyframes keyframes;
/// returns how many.
size_t dropVanished(const StaticMapParams& p, VoxelMap& voxels);
}  // namespace dekf::mapping::detail
