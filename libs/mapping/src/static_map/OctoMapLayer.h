#pragma once
/// \file OctoMapLayer.h
/// The OctoMap of the static map: ray-cast insertion of a keyframe (free space carved),
/// pruning, the release of the cells of removed objects, and the `.bt` / `.ot` writers.
/// Internal to dekf_static_map; the only unit besides ChangeDetection.cpp and Exporters.cpp
/// that needs OctoMap headers.

#include <dekf/core/Stages.h>
#include <dekf/mapping/StaticMap.h>
#include <octomap/OcTree.h>

#include <Eigen/Core>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "Segmentation.h"
#include "VoxelMap.h"

namespace dekf::mapping::detail
{
/// Keys used: octomap_resolution_m, octomap_ray_stride, max_depth_m, voxel_size_m,
/// appear_free_max_probability.
struct OctoMapLayer
{
    /// An empty tree of octomap_resolution_m.
    explicit OctoMapLayer(const StaticMapParams& p = {});

    /// Ray-cast insertion: every endpoint within max_depth_m is occupied; free space along the
    /// rays to one endpoint per cell of octomap_ray_stride x the resolution (all cells for
    /// stride 1), clipped at max_depth_m. Lazy evaluation: inner nodes are updated when the
    /// tree is pruned.
    void insertRays(const octomap::Pointcloud& cloud, const octomap::point3d& origin);
    /// Updates the inner occupancies and prunes the tree.
    void prune();
    /// After voxels were removed from `voxels` (their centroids `removed`): their cells become
    /// free, but not confidently free, unless a remaining voxel in `ball` has its centroid in
    /// the cell. The removal is no observation of empty space, so it gives no appeared evidence
    /// and no vanished drop; rays through the cell make it confidently free when it is empty.
    void releaseCells(const std::vector<Eigen::Vector3f>& removed, const VoxelMap& voxels,
                      const SeedBall& ball);

    /// A `.bt` file (OctoMap's binary format); throws std::runtime_error naming `path`.
    void writeBt(const std::string& path) const;
    /// A `.ot` file: a ColorOcTree with the maximum-likelihood occupancy of the tree (occupied
    /// and free), its occupied cells coloured by `points`; throws std::runtime_error.
    void writeOt(const std::string& path, const core::MapPoints& points) const;

    StaticMapParams p;
    std::unique_ptr<octomap::OcTree> octree;
    /// insertRays' cells as tree paths and its sort buffers, kept so that their memory is reused
    /// from keyframe to keyframe.
    std::vector<uint64_t> occupied_codes, free_codes, sort_tmp;
    /// The free cells pushed lately, by hash (one per slot): rays from one origin cross the
    /// same cells, and a cell already in its slot is not pushed again. Only exact repeats are
    /// skipped, so the distinct cells are the same.
    std::vector<uint64_t> recent_free;
    std::vector<uint32_t> sort_count;
    struct RayEnd
    {
        uint64_t cell;         ///< coarse cell of the endpoint (packKey)
        uint32_t index;        ///< the point's index in the cloud
        octomap::point3d end;  ///< the endpoint, clipped at max_depth_m
    };
    std::vector<RayEnd> ray_ends;
};

/// OcTree::updateNode(k, update, true) for each of the distinct `keys`, in one descent of the
/// tree along their sorted paths: the same tree as the calls key by key, in any order
/// (StaticMapOctoMap.BatchedUpdateGivesTheTreeOfUpdateNode). insertRays updates its free and
/// occupied cells by the same descent.
void updateCells(octomap::OcTree& tree, const std::vector<octomap::OcTreeKey>& keys, float update);

/// The tree path of a cell: the key's child indices from the root down
/// (OcTreeBaseImpl::computeChildIdx: bit d of k[0], k[1], k[2] as bits 0, 1, 2), 3 bits per
/// level, the root's first. Sorted codes list the cells subtree by subtree, children in index
/// order (insertRays' sort and batched update).
uint64_t mortonCode(const octomap::OcTreeKey& key);
/// The cells of tree.computeRayKeys(origin, end) as mortonCodes, in its order, from insertRays'
/// own traversal; `inside` (optional) gets computeRayKeys' return value.
std::vector<uint64_t> rayCellCodes(const octomap::OcTree& tree, const octomap::point3d& origin,
                                   const octomap::point3d& end, bool* inside = nullptr);

/// The tree in OctoMap's binary encoding with the header of a `.bt` file (format of
/// AbstractOccupancyOcTree::writeBinaryConst), without liboctomap's message on stderr.
void writeOctomapBinary(const octomap::OcTree& tree, std::ostream& s);
}  // namespace dekf::mapping::detail
