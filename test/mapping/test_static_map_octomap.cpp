// Static map unit "OctoMap layer" (src/static_map/OctoMapLayer.h): ray-cast insertion of one
// ray (endpoint occupied, cells before it free, clipping at max_depth_m), the release of the
// cells of removed voxels, the .bt and .ot writers read back by liboctomap; the batched cell
// update of the ray insertion against liboctomap's updateNode.
#include <gtest/gtest.h>
#include <octomap/ColorOcTree.h>
#include <octomap/OcTree.h>
#include <unistd.h>

#include <filesystem>
#include <memory>
#include <random>
#include <sstream>

#include "OctoMapLayer.h"

using namespace dekf;
using namespace dekf::mapping;
using namespace dekf::mapping::detail;

namespace
{
StaticMapParams rayParams()
{
    StaticMapParams p;
    p.octomap_resolution_m = 0.04;
    p.octomap_ray_stride = 1;
    p.max_depth_m = 4.0;
    return p;
}

/// -1 unknown, 0 free, 1 occupied.
int state(const octomap::OcTree& t, float x, float y, float z)
{
    const auto* n = t.search(octomap::point3d(x, y, z));
    if (n == nullptr) return -1;
    return t.isNodeOccupied(n) ? 1 : 0;
}

/// One ray along x from the centre of cell (0, 0, 0) to the centre of cell (25, 0, 0).
OctoMapLayer oneRay(const StaticMapParams& p, float end_x = 1.02f)
{
    OctoMapLayer layer(p);
    octomap::Pointcloud cloud;
    cloud.push_back(end_x, 0.02f, 0.02f);
    layer.insertRays(cloud, octomap::point3d(0.02f, 0.02f, 0.02f));
    return layer;
}

std::string tempPath(const std::string& name)
{
    return (std::filesystem::temp_directory_path() /
            ("dekf_octomap_layer_" + std::to_string(::getpid()) + "_" + name))
        .string();
}
}  // namespace

TEST(StaticMapOctoMap, InsertRaysOnOneRayMarksTheEndpointOccupiedAndTheCellsBeforeItFree)
{
    const auto layer = oneRay(rayParams());
    const auto& t = *layer.octree;
    EXPECT_DOUBLE_EQ(t.getResolution(), 0.04);
    EXPECT_EQ(state(t, 1.02f, 0.02f, 0.02f), 1);  // endpoint
    for (int i = 0; i < 25; ++i)                  // every cell from the origin on
        EXPECT_EQ(state(t, 0.02f + 0.04f * static_cast<float>(i), 0.02f, 0.02f), 0) << i;
    EXPECT_EQ(state(t, 1.06f, 0.02f, 0.02f), -1);  // beyond the endpoint
    EXPECT_EQ(state(t, 0.50f, 0.10f, 0.02f), -1);  // beside the ray
    EXPECT_EQ(t.getNumLeafNodes(), 26u);
}

TEST(StaticMapOctoMap, InsertRaysClipsAtMaxDepth)
{
    StaticMapParams p = rayParams();
    p.max_depth_m = 0.49;  // the ray ends at x = 0.51, in cell 12
    const auto layer = oneRay(p);
    const auto& t = *layer.octree;
    EXPECT_EQ(state(t, 1.02f, 0.02f, 0.02f), -1);  // the endpoint is not marked
    EXPECT_EQ(state(t, 0.46f, 0.02f, 0.02f), 0);   // cell 11: free
    EXPECT_EQ(state(t, 0.50f, 0.02f, 0.02f), -1);  // the clipped end's cell is no observation
    EXPECT_EQ(t.getNumLeafNodes(), 12u);           // cells 0..11
}

TEST(StaticMapOctoMap, EndpointsWinOverFreeSpaceAndShareRaysPerCoarseCell)
{
    StaticMapParams p = rayParams();
    OctoMapLayer layer(p);
    octomap::Pointcloud cloud;
    cloud.push_back(0.50f, 0.02f, 0.02f);  // on the ray of the next point
    cloud.push_back(1.02f, 0.02f, 0.02f);
    layer.insertRays(cloud, octomap::point3d(0.02f, 0.02f, 0.02f));
    EXPECT_EQ(state(*layer.octree, 0.50f, 0.02f, 0.02f), 1);
    EXPECT_EQ(state(*layer.octree, 0.70f, 0.02f, 0.02f), 0);

    // Stride 4: one ray per 16 cm cube; its first endpoint casts, the others only occupy.
    p.octomap_ray_stride = 4;
    OctoMapLayer coarse(p);
    cloud.clear();
    cloud.push_back(1.02f, 0.02f, 0.02f);
    cloud.push_back(1.02f, 0.10f, 0.02f);  // same 16 cm cube
    coarse.insertRays(cloud, octomap::point3d(0.02f, 0.02f, 0.02f));
    EXPECT_EQ(state(*coarse.octree, 1.02f, 0.10f, 0.02f), 1);
    EXPECT_EQ(state(*coarse.octree, 0.50f, 0.02f, 0.02f), 0);
    EXPECT_EQ(state(*coarse.octree, 0.98f, 0.10f, 0.02f), -1);  // its own ray was not cast
}

TEST(StaticMapOctoMap, ReleaseCellsFreesOnlyCellsWithoutARemainingVoxel)
{
    const StaticMapParams p;  // voxels 2 cm, cells 4 cm
    OctoMapLayer layer(p);
    auto& t = *layer.octree;
    const Eigen::Vector3f a(1.01f, 0.01f, 0.01f), b(1.41f, 0.01f, 0.01f), b2(1.43f, 0.03f, 0.01f);
    for (int i = 0; i < 5; ++i)
    {
        t.updateNode(octomap::point3d(a.x(), a.y(), a.z()), true);
        t.updateNode(octomap::point3d(b.x(), b.y(), b.z()), true);
    }
    VoxelMap voxels(p.voxel_size_m);
    Voxel& v = voxels.insert(voxels.keyOf(b2));  // a voxel left in b's cell
    v.sum_x = b2.x();
    v.sum_y = b2.y();
    v.sum_z = b2.z();
    v.count = 1;
    layer.releaseCells({a, b}, voxels, SeedBall({a, b}, 1.0));
    const auto* na = t.search(octomap::point3d(a.x(), a.y(), a.z()));
    ASSERT_NE(na, nullptr);
    EXPECT_NEAR(na->getOccupancy(), 0.20, 1e-6);  // free, not confidently: 0.13 + 0.07
    EXPECT_EQ(state(t, b.x(), b.y(), b.z()), 1);

    // The remaining voxel outside the ball does not hold the cell.
    OctoMapLayer again(p);
    for (int i = 0; i < 5; ++i)
        again.octree->updateNode(octomap::point3d(b.x(), b.y(), b.z()), true);
    again.releaseCells({b}, voxels, SeedBall({Eigen::Vector3f(5, 5, 5)}, 0.1));
    EXPECT_EQ(state(*again.octree, b.x(), b.y(), b.z()), 0);
}

TEST(StaticMapOctoMap, BtAndOtFilesReadBackByLiboctomap)
{
    auto layer = oneRay(rayParams());
    layer.prune();
    const std::string bt = tempPath("map.bt"), ot = tempPath("map.ot");
    layer.writeBt(bt);
    octomap::OcTree back(0.1);
    ASSERT_TRUE(back.readBinary(bt));
    EXPECT_DOUBLE_EQ(back.getResolution(), 0.04);
    EXPECT_EQ(back.getNumLeafNodes(), layer.octree->getNumLeafNodes());
    EXPECT_EQ(state(back, 1.02f, 0.02f, 0.02f), 1);
    EXPECT_EQ(state(back, 0.50f, 0.02f, 0.02f), 0);

    core::MapPoints pts;
    pts.xyz = {{1.02f, 0.02f, 0.02f}, {0.50f, 0.02f, 0.02f}};  // occupied, free
    pts.bgr = {{10, 20, 30}, {200, 200, 200}};
    layer.writeOt(ot, pts);
    std::unique_ptr<octomap::AbstractOcTree> any(octomap::AbstractOcTree::read(ot));
    auto* ct = dynamic_cast<octomap::ColorOcTree*>(any.get());
    ASSERT_NE(ct, nullptr);
    EXPECT_EQ(ct->getNumLeafNodes(), layer.octree->getNumLeafNodes());
    const auto* occ = ct->search(octomap::point3d(1.02f, 0.02f, 0.02f));
    ASSERT_NE(occ, nullptr);
    EXPECT_TRUE(ct->isNodeOccupied(occ));
    EXPECT_EQ(occ->getColor(), octomap::ColorOcTreeNode::Color(30, 20, 10));  // r, g, b
    const auto* fr = ct->search(octomap::point3d(0.50f, 0.02f, 0.02f));
    ASSERT_NE(fr, nullptr);
    EXPECT_FALSE(ct->isNodeOccupied(fr));
    EXPECT_FALSE(fr->isColorSet());  // free cells are not coloured
    std::filesystem::remove(bt);
    std::filesystem::remove(ot);

    // An unwritable path is an error naming it.
    EXPECT_THROW(layer.writeBt("/nonexistent_dir_dekf/map.bt"), std::runtime_error);
}

// The batched update of insertRays against liboctomap's updateNode key by key, on a tree with
// clamped cells, pruned blocks (clamped: the update aborts; not clamped: the block is expanded),
// existing leaves and empty space: the two trees are the same, byte for byte in OctoMap's binary
// encoding (which holds every node's log-odds and the tree's shape).
TEST(StaticMapOctoMap, BatchedUpdateGivesTheTreeOfUpdateNode)
{
    std::mt19937 rng(11);
    for (int round = 0; round < 4; ++round)
    {
        octomap::OcTree a(0.04), b(0.04);
        // The same history for both: a free block clamped at the minimum, an occupied block
        // updated once (not clamped), scattered cells, then prune (the blocks collapse).
        auto both = [&](const octomap::OcTreeKey& k, bool occ)
        {
            a.updateNode(k, occ, true);
            b.updateNode(k, occ, true);
        };
        const int base = 32768 + 64 * round;
        for (int r = 0; r < 20; ++r)
            for (int x = 0; x < 8; ++x)
                for (int y = 0; y < 8; ++y)
                    for (int z = 0; z < 8; ++z)
                        both(octomap::OcTreeKey(base + x, base + y, base + z), false);
        for (int x = 8; x < 16; ++x)
            for (int y = 0; y < 8; ++y)
                for (int z = 0; z < 8; ++z)
                    both(octomap::OcTreeKey(base + x, base + y, base + z), true);
        std::uniform_int_distribution<int> d(-40, 40);
        for (int i = 0; i < 3000; ++i)
            both(octomap::OcTreeKey(base + d(rng), base + d(rng), base + d(rng)), i % 3 == 0);
        for (auto* t : {&a, &b})
        {
            t->updateInnerOccupancy();
            t->prune();
        }
        // A batch of distinct keys: inside both blocks, on existing and on new cells.
        octomap::KeySet seen;
        std::vector<octomap::OcTreeKey> batch;
        auto add = [&](const octomap::OcTreeKey& k)
        {
            if (seen.insert(k).second) batch.push_back(k);
        };
        for (int i = 0; i < 4000; ++i)
            add(octomap::OcTreeKey(base + d(rng) / 2, base + d(rng) / 2, base + d(rng) / 2));
        for (int x = 0; x < 16; x += 3) add(octomap::OcTreeKey(base + x, base + 1, base + 2));
        const bool occupied = round % 2 == 1;
        const float update = occupied ? a.getProbHitLog() : a.getProbMissLog();
        for (const auto& k : batch) a.updateNode(k, update, true);
        updateCells(b, batch, update);
        std::ostringstream sa, sb;
        writeOctomapBinary(a, sa);
        writeOctomapBinary(b, sb);
        EXPECT_EQ(a.size(), b.size()) << "round " << round;
        EXPECT_TRUE(sa.str() == sb.str()) << "round " << round;
        EXPECT_GT(a.size(), 1000u);
    }
    // With no root yet (the first keyframe) the batch creates the tree as updateNode does.
    octomap::OcTree a(0.04), b(0.04);
    const std::vector<octomap::OcTreeKey> keys{{10, 20, 30}, {10, 20, 31}, {65535, 0, 7}};
    for (const auto& k : keys) a.updateNode(k, a.getProbMissLog(), true);
    updateCells(b, keys, b.getProbMissLog());
    std::ostringstream sa, sb;
    writeOctomapBinary(a, sa);
    writeOctomapBinary(b, sb);
    EXPECT_TRUE(sa.str() == sb.str());
}

// insertRays walks the rays itself (rayCellCodes) instead of calling computeRayKeys: on random
// rays (long and short, along axes and diagonals, from cell centres and from cell borders, out
// of the tree) it gives computeRayKeys' cells in its order, and its return value.
TEST(StaticMapOctoMap, RayCodesAreTheCellsOfComputeRayKeys)
{
    octomap::OcTree t(0.04);
    std::mt19937 rng(16);
    std::uniform_real_distribution<float> u(-6.0f, 6.0f), small(-0.1f, 0.1f);
    std::uniform_int_distribution<int> cell(-150, 150), kind(0, 4);
    size_t rays = 0, cells = 0, outside = 0;
    for (int i = 0; i < 200000; ++i)
    {
        octomap::point3d o(u(rng), u(rng), u(rng) * 0.3f), e;
        // (every 2000th ray leaves the tree: liboctomap prints a warning for each)
        switch (i % 2000 == 0 ? 5 : kind(rng))
        {
            case 0:  // anywhere
                e = octomap::point3d(u(rng), u(rng), u(rng));
                break;
            case 1:  // short
                e = o + octomap::point3d(small(rng), small(rng), small(rng));
                break;
            case 2:  // along an axis, between cell centres
                o = octomap::point3d(0.04f * cell(rng) + 0.02f, 0.02f, 0.02f);
                e = octomap::point3d(0.04f * cell(rng) + 0.02f, 0.02f, 0.02f);
                break;
            case 3:  // from a cell border, diagonal
            {
                const float b = 0.04f * cell(rng);
                o = octomap::point3d(b, b, b);
                e = o + octomap::point3d(1.0f, 1.0f, 1.0f) * u(rng);
                break;
            }
            case 4:  // in a plane
                e = octomap::point3d(u(rng), o.y(), u(rng));
                break;
            default:  // outside the tree (about 1300 m at 4 cm)
                e = octomap::point3d(2000.0f, u(rng), u(rng));
                break;
        }
        octomap::KeyRay ray;
        const bool lib = t.computeRayKeys(o, e, ray);
        bool inside = !lib;
        const auto codes = rayCellCodes(t, o, e, &inside);
        ASSERT_EQ(inside, lib) << i;
        outside += lib ? 0 : 1;
        ASSERT_EQ(codes.size(), ray.size()) << i;
        size_t k = 0;
        for (const auto& key : ray) ASSERT_EQ(codes[k++], mortonCode(key)) << i;
        ++rays;
        cells += codes.size();
    }
    EXPECT_GT(cells, 20 * rays);
    EXPECT_EQ(outside, 100u);
}
