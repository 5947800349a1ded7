#include "ChangeDetection.h"

#include <octomap/OcTree.h>

#include <cmath>
#include <map>
#include <vector>

namespace dekf::mapping::detail
{
bool inAppearedCell(const StaticMapParams& p, const octomap::OcTree& tree, const Eigen::Vector3f& q,
                    AppearedCellCache& cache)
{
    octomap::OcTreeKey k;
    if (!tree.coordToKeyChecked(octomap::point3d(q.x(), q.y(), q.z()), k)) return false;
    const auto it = cache.find(k);
    if (it != cache.end()) return it->second != 0;
    const float free_max = octomap::logodds(p.appear_free_max_probability);
    bool appeared = false;
    const octomap::OcTreeNode* n = tree.search(k);
    if (n && n->getLogOdds() <= free_max)
    {
        // Margin: no occupied cell around it (a surface next to carved space: grazing rays,
        // depth noise in front of a wall).
        appeared = true;
        const int r = p.appear_margin_cells;
        for (int dz = -r; dz <= r && appeared; ++dz)
            for (int dy = -r; dy <= r && appeared; ++dy)
                for (int dx = -r; dx <= r && appeared; ++dx)
                {
                    if (dx == 0 && dy == 0 && dz == 0) continue;
                    octomap::OcTreeKey nk(static_cast<octomap::key_type>(k[0] + dx),
                                          static_cast<octomap::key_type>(k[1] + dy),
                                          static_cast<octomap::key_type>(k[2] + dz));
                    const octomap::OcTreeNode* nn = tree.search(nk);
                    if (nn && tree.isNodeOccupied(nn)) appeared = false;
                }
    }
    cache.emplace(k, appeared ? 1 : 0);
    return appeared;
}

void addAppearedEvidence(Voxel& v, uint64_t key, uint16_t stamp, uint8_t min_keyframes,
                         AppearedSeeds& seeds)
{
    if (v.evidence_kf == 0 || v.last_evidence_kf != stamp)
    {
        v.last_evidence_kf = stamp;
        if (v.evidence_kf < 255) ++v.evidence_kf;
        if (v.evidence_kf == min_keyframes) seeds.pending.insert(key);
    }
}

size_t excludeAppeared(const StaticMapParams& p, const StructureModel& structure, bool all,
                       AppearedSeeds& seeds, VoxelMap& voxels, StaticMap::Stats& stats)
{
    // Clusters of pending seeds: seeds within 2 voxel steps are linked.
    std::vector<uint64_t> accepted;
    std::set<uint64_t> left = seeds.pending;
    while (!left.empty())
    {
        std::vector<uint64_t> cluster{*left.begin()};
        left.erase(left.begin());
        for (size_t h = 0; h < cluster.size(); ++h)
        {
            const VoxelIndex c = unpackKey(cluster[h]);
            for (int64_t dz = -2; dz <= 2; ++dz)
                for (int64_t dy = -2; dy <= 2; ++dy)
                    for (int64_t dx = -2; dx <= 2; ++dx)
                    {
                        const auto it = left.find(packKey(c.x + dx, c.y + dy, c.z + dz));
                        if (it == left.end()) continue;
                        cluster.push_back(*it);
                        left.erase(it);
                    }
        }
        if (cluster.size() < static_cast<size_t>(p.change_min_cluster_voxels)) continue;
        for (uint64_t k : cluster)
        {
            seeds.pending.erase(k);
            seeds.accepted.insert(k);
            accepted.push_back(k);
        }
    }
    if (all) accepted.assign(seeds.accepted.begin(), seeds.accepted.end());
    // Seeds that still exist; their centroids, one per 10 cm cell, bound the extent.
    std::vector<uint64_t> seed_keys;
    std::map<uint64_t, Eigen::Vector3f> coarse;
    constexpr double kCoarse = 0.10;
    for (uint64_t k : accepted)
    {
        const Voxel* v = voxels.find(k);
        if (v == nullptr) continue;
        seed_keys.push_back(k);
        const Eigen::Vector3f c = v->centroid();
        coarse.emplace(packKey(static_cast<int64_t>(std::floor(c.x() / kCoarse)),
                               static_cast<int64_t>(std::floor(c.y() / kCoarse)),
                               static_cast<int64_t>(std::floor(c.z() / kCoarse))),
                       c);
    }
    if (seed_keys.empty()) return 0;
    std::vector<Eigen::Vector3f> seed_points;
    for (const auto& kv : coarse) seed_points.push_back(kv.second);
    std::vector<MapCand> cands;
    growInMap(p, voxels, structure, seed_keys, SeedBall(seed_points, p.segment_max_radius_m),
              cands);
    // The members stay in the voxel map (so that the object's later points land in excluded
    // voxels) but are never exported; the OctoMap keeps what ray casting gives.
    size_t n = 0;
    for (const auto& c : cands)
    {
        if (!c.member) continue;
        Voxel& v = *voxels.find(c.key);  // a member is in the map
        if (v.changed) continue;
        v.changed = 1;
        ++n;
    }
    stats.change_seeds = seeds.accepted.size();
    stats.voxels_changed += n;
    return n;
}

void seeThrough(const StaticMapParams& p, VoxelMap& voxels, const core::RgbdFrame& f,
                const mrpt::poses::CPose3D& T_wc, const FrameGrid& g)
{
    const int s = p.depth_stride_px;
    const Eigen::Matrix3f R_cw = T_wc.getRotationMatrix().asEigen().cast<float>().transpose();
    const Eigen::Vector3f t_wc(static_cast<float>(T_wc.x()), static_cast<float>(T_wc.y()),
                               static_cast<float>(T_wc.z()));
    const float fx = static_cast<float>(f.fx / s), fy = static_cast<float>(f.fy / s);
    const float cx = static_cast<float>(f.cx / s), cy = static_cast<float>(f.cy / s);
    const float margin = static_cast<float>(p.vanish_margin_m);
    const float max_depth = static_cast<float>(p.change_max_depth_m);
    const float block_m = static_cast<float>(p.voxel_size_m * (1 << kBlockShift));
    const float block_r = 0.8660254f * block_m;  // half diagonal
    const float w = static_cast<float>(g.gw), h = static_cast<float>(g.gh);
    for (const auto& bk : voxels.blocks())
    {
        if (bk.second.voxels.empty()) continue;
        // Block test: centre of the block in the camera, with its half diagonal.
        const uint64_t b = bk.first;
        const Eigen::Vector3f bc(
            (static_cast<float>(static_cast<int64_t>((b >> (2 * kKeyBits)) & kKeyMask) -
                                kKeyOffset) +
             0.5f) *
                block_m,
            (static_cast<float>(static_cast<int64_t>((b >> kKeyBits) & kKeyMask) - kKeyOffset) +
             0.5f) *
                block_m,
            (static_cast<float>(static_cast<int64_t>(b & kKeyMask) - kKeyOffset) + 0.5f) * block_m);
        const Eigen::Vector3f bp = R_cw * (bc - t_wc);
        if (bp.z() + block_r < 0.1f || bp.z() - block_r > max_depth) continue;
        if (bp.z() > block_r)
        {
            const float zn = bp.z() - block_r;  // nearest depth: widest projection
            const float ub = fx * bp.x() / bp.z() + cx, vb = fy * bp.y() / bp.z() + cy;
            const float ru = fx * block_r / zn + 1.0f, rv = fy * block_r / zn + 1.0f;
            if (ub + ru < 0 || ub - ru > w || vb + rv < 0 || vb - rv > h) continue;
        }
        const std::vector<Voxel*>& list = bk.second.voxels;
        for (size_t k = 0; k < list.size(); ++k)
        {
            // The voxels are scattered in memory (in order of insertion): fetch a few ahead.
            constexpr size_t kAhead = 8;
            if (k + kAhead < list.size()) __builtin_prefetch(list[k + kAhead]);
            Voxel& v = *list[k];
            if (v.changed || v.through_kf == 255 ||
                v.count < static_cast<uint32_t>(p.min_points_per_voxel))
                continue;
            const Eigen::Vector3f pc = R_cw * (v.centroid() - t_wc);
            if (!(pc.z() > 0.1f) || pc.z() > max_depth) continue;
            const int gx = static_cast<int>(std::lround(fx * pc.x() / pc.z() + cx));
            const int gy = static_cast<int>(std::lround(fy * pc.y() / pc.z() + cy));
            if (gx < 1 || gy < 1 || gx >= g.gw - 1 || gy >= g.gh - 1) continue;
            // Seen through only when the whole 3x3 neighbourhood is farther (grazing views of a
            // surface and depth edges have a nearer neighbour); a segmented (dynamic) pixel is no
            // evidence.
            const float behind = pc.z() + margin;
            bool through = true;
            for (int dy = -1; dy <= 1 && through; ++dy)
                for (int dx = -1; dx <= 1 && through; ++dx)
                {
                    const size_t i = g.index(gx + dx, gy + dy);
                    if (!(g.depth[i] > behind) || g.member[i]) through = false;
                }
            if (through) ++v.through_kf;
        }
    }
}

size_t dropVanished(const StaticMapParams& p, VoxelMap& voxels)
{
    std::vector<uint64_t> gone;
    voxels.forEach(
        [&](uint64_t key, const Voxel& v)
        {
            if (!v.changed && v.through_kf >= p.vanish_min_keyframes) gone.push_back(key);
        });
    for (uint64_t k : gone) voxels.erase(k);
    return gone.size();
}
}  // namespace dekf::mapping::detail
