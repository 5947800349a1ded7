// Static map unit "change detection" (src/static_map/ChangeDetection.h): appeared evidence per
// keyframe, the confidently-free cell test with its occupied margin, cluster acceptance and
// growth of appeared objects, the see-through test and the drop of vanished voxels.
#include <gtest/gtest.h>
#include <octomap/OcTree.h>

#include "ChangeDetection.h"

using namespace dekf;
using namespace dekf::mapping;
using namespace dekf::mapping::detail;

namespace
{
/// A voxel of `m` with centroid `c` and `n` points.
Voxel& addPoint(VoxelMap& m, const Eigen::Vector3f& c, uint32_t n = 2)
{
    Voxel& v = m.insert(m.keyOf(c));
    v.sum_x = c.x() * static_cast<float>(n);
    v.sum_y = c.y() * static_cast<float>(n);
    v.sum_z = c.z() * static_cast<float>(n);
    v.count = n;
    return v;
}

/// Voxel centre of index (i, j, 50) at 2 cm (1 m above the floor).
Eigen::Vector3f at(int i, int j = 0)
{
    return {0.02f * static_cast<float>(i) + 0.01f, 0.02f * static_cast<float>(j) + 0.01f, 1.01f};
}

/// A 20 x 20 frame (fx = fy = 20), the same depth everywhere, as its grid (stride 1).
FrameGrid flatGrid(float depth, core::RgbdFrame& f)
{
    f.width = f.height = 20;
    f.fx = f.fy = 20;
    f.cx = f.cy = 10;
    f.depth_m.assign(400, depth);
    FrameGrid g;
    buildGrid(f, mrpt::poses::CPose3D(), 1, g);
    return g;
}

void observeFree(octomap::OcTree& t, const octomap::point3d& q, int times)
{
    for (int i = 0; i < times; ++i) t.updateNode(q, false);
}
}  // namespace

TEST(StaticMapChange, AppearedEvidenceCountsOncePerKeyframeAndSaturates)
{
    Voxel v;
    AppearedSeeds seeds;
    const uint64_t key = packKey(1, 2, 3);
    addAppearedEvidence(v, key, 10, 2, seeds);
    EXPECT_EQ(v.evidence_kf, 1);
    EXPECT_EQ(v.last_evidence_kf, 10);
    addAppearedEvidence(v, key, 10, 2, seeds);  // same keyframe: no second count
    EXPECT_EQ(v.evidence_kf, 1);
    EXPECT_TRUE(seeds.pending.empty());
    addAppearedEvidence(v, key, 11, 2, seeds);  // change_min_keyframes reached: pending
    EXPECT_EQ(v.evidence_kf, 2);
    EXPECT_EQ(seeds.pending, std::set<uint64_t>{key});
    seeds.pending.clear();
    addAppearedEvidence(v, key, 12, 2, seeds);  // only when reaching it
    EXPECT_EQ(v.evidence_kf, 3);
    EXPECT_TRUE(seeds.pending.empty());
    v.evidence_kf = 255;
    addAppearedEvidence(v, key, 13, 2, seeds);
    EXPECT_EQ(v.evidence_kf, 255);
    EXPECT_EQ(v.last_evidence_kf, 13);
}

TEST(StaticMapChange, AppearedCellMustBeConfidentlyFreeWithNoOccupiedNeighbour)
{
    const StaticMapParams p;  // appear_free_max_probability 0.13, margin 2 cells
    octomap::OcTree t(0.04);
    const octomap::point3d q(1.02f, 0.02f, 0.02f);
    const Eigen::Vector3f qe(q.x(), q.y(), q.z());
    AppearedCellCache cache;
    EXPECT_FALSE(inAppearedCell(p, t, qe, cache));  // unknown
    observeFree(t, q, 1);                           // free, not confidently (0.4)
    cache.clear();
    EXPECT_FALSE(inAppearedCell(p, t, qe, cache));
    observeFree(t, q, 10);  // clamped at 0.12
    cache.clear();
    EXPECT_TRUE(inAppearedCell(p, t, qe, cache));
    // An occupied cell 3 cells away is outside the margin, 2 cells away inside.
    t.updateNode(octomap::point3d(1.14f, 0.02f, 0.02f), true);
    cache.clear();
    EXPECT_TRUE(inAppearedCell(p, t, qe, cache));
    t.updateNode(octomap::point3d(1.10f, 0.10f, 0.02f), true);
    // The cache keeps the verdict of the keyframe's tree.
    EXPECT_TRUE(inAppearedCell(p, t, qe, cache));
    cache.clear();
    EXPECT_FALSE(inAppearedCell(p, t, qe, cache));
    // Outside the tree's key range: no evidence.
    EXPECT_FALSE(inAppearedCell(p, t, Eigen::Vector3f(1e7f, 0, 0), cache));
}

TEST(StaticMapChange, ExcludeAppearedAcceptsLargeClustersAndGrowsThem)
{
    StaticMapParams p;
    p.change_min_cluster_voxels = 5;
    VoxelMap m(p.voxel_size_m);
    AppearedSeeds seeds;
    for (int i = 0; i < 6; ++i)  // a cluster of 6 seeds
    {
        addPoint(m, at(i));
        seeds.pending.insert(m.keyOf(at(i)));
    }
    addPoint(m, at(6));            // no seed, linked to the cluster: grown
    for (int i = 40; i < 43; ++i)  // 3 seeds, 80 cm away: too few
    {
        addPoint(m, at(i));
        seeds.pending.insert(m.keyOf(at(i)));
    }
    StaticMap::Stats stats;
    const StructureModel s(p);
    EXPECT_EQ(excludeAppeared(p, s, false, seeds, m, stats), 7u);
    EXPECT_EQ(seeds.accepted.size(), 6u);
    EXPECT_EQ(seeds.pending.size(), 3u);
    EXPECT_EQ(stats.change_seeds, 6u);
    EXPECT_EQ(stats.voxels_changed, 7u);
    for (int i = 0; i <= 6; ++i) EXPECT_EQ(m.find(m.keyOf(at(i)))->changed, 1) << i;
    for (int i = 40; i < 43; ++i) EXPECT_EQ(m.find(m.keyOf(at(i)))->changed, 0) << i;
    EXPECT_EQ(m.points(1).xyz.size(), 3u);  // changed voxels are not exported

    // A later point next to the object, then all seeds again: only the new voxel is marked.
    addPoint(m, at(7));
    EXPECT_EQ(excludeAppeared(p, s, true, seeds, m, stats), 1u);
    EXPECT_EQ(stats.voxels_changed, 8u);
    EXPECT_EQ(excludeAppeared(p, s, true, seeds, m, stats), 0u);
}

TEST(StaticMapChange, SeeThroughCountsVoxelsInFrontOfFartherDepth)
{
    StaticMapParams p;      // vanish_margin_m 0.03, min_points_per_voxel 2, depth <= 3 m
    p.depth_stride_px = 1;  // flatGrid's
    VoxelMap m(p.voxel_size_m);
    // On the optical axis (camera = world: z forward), 1 m away.
    Voxel& seen = addPoint(m, {0.01f, 0.01f, 1.01f});
    Voxel& single = addPoint(m, {0.11f, 0.01f, 1.01f}, 1);  // too few points
    Voxel& changed = addPoint(m, {-0.09f, 0.01f, 1.01f});
    changed.changed = 1;
    Voxel& far = addPoint(m, {0.01f, 0.01f, 3.51f});  // beyond change_max_depth_m
    core::RgbdFrame f;
    const FrameGrid behind = flatGrid(2.0f, f);
    seeThrough(p, m, f, mrpt::poses::CPose3D(), behind);
    EXPECT_EQ(seen.through_kf, 1);
    EXPECT_EQ(single.through_kf, 0);
    EXPECT_EQ(changed.through_kf, 0);
    EXPECT_EQ(far.through_kf, 0);
    seeThrough(p, m, f, mrpt::poses::CPose3D(), behind);
    EXPECT_EQ(seen.through_kf, 2);

    // Depth just behind the voxel (within the margin): no evidence; nor through members.
    const FrameGrid near = flatGrid(1.03f, f);
    seeThrough(p, m, f, mrpt::poses::CPose3D(), near);
    EXPECT_EQ(seen.through_kf, 2);
    FrameGrid member = flatGrid(2.0f, f);
    member.member[member.index(11, 11)] = 1;  // a neighbour of the voxel's cell (10.3, 10.3)
    seeThrough(p, m, f, mrpt::poses::CPose3D(), member);
    EXPECT_EQ(seen.through_kf, 2);
    // Turned away (camera looking along -z): out of view.
    seeThrough(p, m, f, mrpt::poses::CPose3D(0, 0, 0, 0, M_PI, 0), behind);
    EXPECT_EQ(seen.through_kf, 2);
}

TEST(StaticMapChange, DropVanishedErasesVoxelsSeenThroughEnough)
{
    StaticMapParams p;
    p.vanish_min_keyframes = 2;
    VoxelMap m(p.voxel_size_m);
    addPoint(m, at(0)).through_kf = 2;
    addPoint(m, at(1)).through_kf = 1;
    Voxel& c = addPoint(m, at(2));
    c.through_kf = 5;
    c.changed = 1;
    addPoint(m, at(3)).through_kf = 7;
    EXPECT_EQ(dropVanished(p, m), 2u);
    EXPECT_EQ(m.size(), 2u);
    EXPECT_EQ(m.find(m.keyOf(at(0))), nullptr);
    EXPECT_EQ(m.find(m.keyOf(at(3))), nullptr);
    EXPECT_NE(m.find(m.keyOf(at(1))), nullptr);
    EXPECT_NE(m.find(m.keyOf(at(2))), nullptr);
    size_t listed = 0;
    for (const auto& kv : m.blocks()) listed += kv.second.size();
    EXPECT_EQ(listed, 2u);
}
