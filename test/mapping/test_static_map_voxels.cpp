// Static map unit "voxel map" (src/static_map/VoxelMap.h): packed keys and their blocks, voxel
// insertion and erase keeping the block lists consistent, the exported points.
#include <gtest/gtest.h>

#include <algorithm>
#include <map>
#include <random>
#include <set>

#include "VoxelMap.h"

using namespace dekf::mapping::detail;

namespace
{
/// Every voxel is listed exactly once, in the list of its block, at the position of its key;
/// the lists hold nothing else, and find() reaches each voxel by its key.
void expectBlocksConsistent(const VoxelMap& m)
{
    size_t listed = 0;
    for (const auto& [block, b] : m.blocks())
    {
        listed += b.size();
        ASSERT_EQ(b.local.size(), b.voxels.size()) << block;
        if (b.size() >= VoxelBlock::kDenseFrom)
        {
            EXPECT_NE(b.slot, nullptr) << block;
        }
        if (b.slot)  // no stale entries: one per voxel
        {
            EXPECT_EQ(static_cast<size_t>(std::count_if(b.slot.get(), b.slot.get() + kBlockVoxels,
                                                        [](uint16_t s) { return s != 0; })),
                      b.size())
                << block;
        }
        for (size_t i = 0; i < b.size(); ++i)
            EXPECT_EQ(b.indexOf(b.local[i]), static_cast<int>(i)) << block << " " << i;
    }
    EXPECT_EQ(listed, m.size());
    size_t visited = 0;
    m.forEach(
        [&](uint64_t key, const Voxel& voxel)
        {
            ++visited;
            const auto b = m.blocks().find(blockOf(key));
            ASSERT_NE(b, m.blocks().end()) << key;
            EXPECT_EQ(std::count(b->second.voxels.begin(), b->second.voxels.end(), &voxel), 1)
                << key;
            EXPECT_EQ(m.find(key), &voxel) << key;
        });
    EXPECT_EQ(visited, m.size());
}
}  // namespace

TEST(StaticMapVoxels, PackUnpackRoundTripIncludingNegativeIndices)
{
    const int64_t lo = -kKeyOffset, hi = kKeyOffset - 1;
    const std::vector<VoxelIndex> cases = {{0, 0, 0},     {1, -1, 2},   {-1, -1, -1},
                                           {-17, 33, -5}, {lo, lo, lo}, {hi, hi, hi},
                                           {lo, 0, hi},   {hi, lo, -1}, {123456, -654321, 7}};
    for (const auto& c : cases)
    {
        const VoxelIndex r = unpackKey(packKey(c.x, c.y, c.z));
        EXPECT_EQ(r.x, c.x);
        EXPECT_EQ(r.y, c.y);
        EXPECT_EQ(r.z, c.z);
    }
    // The layout: 21 bits per axis, offset by 2^20, x in the high bits.
    EXPECT_EQ(packKey(0, 0, 0), (uint64_t(1) << 62) | (uint64_t(1) << 41) | (uint64_t(1) << 20));
    EXPECT_EQ(packKey(lo, lo, lo), 0u);
    // Keys sort by x first (points() is sorted by key).
    EXPECT_LT(packKey(-1, 100, 100), packKey(0, -100, -100));
    EXPECT_LT(packKey(0, -1, 100), packKey(0, 0, -100));
    EXPECT_NE(packKey(1, 2, 3), packKey(3, 2, 1));
}

TEST(StaticMapVoxels, BlocksFloorNegativeIndices)
{
    EXPECT_EQ(blockOf(packKey(0, 15, 0)), packKey(0, 0, 0));
    EXPECT_EQ(blockOf(packKey(16, 31, 32)), packKey(1, 1, 2));
    EXPECT_EQ(blockOf(packKey(-1, -16, -17)), packKey(-1, -1, -2));
    EXPECT_NE(blockOf(packKey(-1, 0, 0)), blockOf(packKey(0, 0, 0)));
}

TEST(StaticMapVoxels, IndexOfFloorsTheCoordinates)
{
    const VoxelMap m(0.02);
    const VoxelIndex i = m.indexOf(Eigen::Vector3f(0.03f, -0.01f, -0.05f));
    EXPECT_EQ(i.x, 1);
    EXPECT_EQ(i.y, -1);
    EXPECT_EQ(i.z, -3);
    EXPECT_EQ(m.keyOf(Eigen::Vector3f(0.03f, -0.01f, -0.05f)), packKey(1, -1, -3));
    const VoxelMap coarse(0.5);
    EXPECT_EQ(coarse.keyOf(Eigen::Vector3f(0.99f, -0.2f, 1.2f)), packKey(1, -1, 2));
}

TEST(StaticMapVoxels, InsertAndEraseKeepBlocksConsistent)
{
    VoxelMap m(0.02);
    std::map<uint64_t, uint32_t> tag;  // a distinct count per voxel, to check the data survives
    uint32_t next = 1;
    for (int64_t x = -20; x < 20; x += 3)
        for (int64_t y = -18; y < 18; y += 5)
            for (int64_t z = -3; z < 3; ++z)
            {
                const uint64_t k = packKey(x, y, z);
                Voxel& v = m.insert(k);
                EXPECT_EQ(v.count, 0u);
                v.count = next;
                tag[k] = next++;
            }
    ASSERT_EQ(m.size(), tag.size());
    EXPECT_GT(m.blocks().size(), 8u);  // the indices span blocks on both sides of 0
    expectBlocksConsistent(m);

    size_t n = 0;
    for (auto it = tag.begin(); it != tag.end();)
        if (n++ % 2 == 0)
        {
            m.erase(it->first);
            EXPECT_EQ(m.find(it->first), nullptr);
            it = tag.erase(it);
        }
        else
            ++it;
    m.erase(packKey(1000, 1000, 1000));  // absent: nothing happens
    ASSERT_EQ(m.size(), tag.size());
    expectBlocksConsistent(m);
    for (const auto& [key, count] : tag)
    {
        const Voxel* v = m.find(key);
        ASSERT_NE(v, nullptr);
        EXPECT_EQ(v->count, count);
    }
    // The block pointers reach the same voxels (their tags).
    std::multiset<uint32_t> via_blocks, expected;
    for (const auto& [block, b] : m.blocks())
        for (const Voxel* v : b.voxels) via_blocks.insert(v->count);
    for (const auto& [key, count] : tag) expected.insert(count);
    EXPECT_EQ(via_blocks, expected);

    m.reset(0.05);
    EXPECT_EQ(m.size(), 0u);
    EXPECT_TRUE(m.blocks().empty());
    EXPECT_DOUBLE_EQ(m.voxelSize(), 0.05);
}

TEST(StaticMapVoxels, LocalPositionsAndKeysRoundTrip)
{
    for (const VoxelIndex& c : std::vector<VoxelIndex>{
             {0, 0, 0}, {15, 15, 15}, {16, 0, -1}, {-1, -16, -17}, {-12345, 678, 31}})
    {
        const uint64_t k = packKey(c.x, c.y, c.z);
        EXPECT_LT(localOf(k), kBlockVoxels);
        EXPECT_EQ(voxelKey(blockOf(k), localOf(k)), k);
    }
    EXPECT_EQ(localOf(packKey(1, 2, 3)), (1 << 8) | (2 << 4) | 3);
    EXPECT_EQ(localOf(packKey(-1, -1, -1)), kBlockVoxels - 1);
}

TEST(StaticMapVoxels, RandomInsertsAndErasesMatchAReferenceMapInSparseAndDenseBlocks)
{
    // Keys in a few blocks (so that some pass kDenseFrom and fall back below it as voxels are
    // erased) and scattered ones (sparse blocks); the map must agree with std::map throughout.
    std::mt19937 rng(7);
    std::uniform_int_distribution<int64_t> near(-20, 20), far(-5000, 5000);
    std::uniform_int_distribution<int> coin(0, 99);
    VoxelMap m(0.02);
    std::map<uint64_t, uint32_t> ref;
    uint32_t next = 1;
    for (int step = 0; step < 40000; ++step)
    {
        const bool scattered = coin(rng) < 20;
        const uint64_t k = scattered ? packKey(far(rng), far(rng), far(rng))
                                     : packKey(near(rng), near(rng), near(rng) / 4);
        const auto it = ref.find(k);
        Voxel* v = m.find(k);
        ASSERT_EQ(v != nullptr, it != ref.end()) << step;
        if (v)
        {
            EXPECT_EQ(v->count, it->second) << step;
        }
        if (coin(rng) < (step < 20000 ? 30 : 70))
        {
            m.erase(k);
            ref.erase(k);
        }
        else if (!v)
        {
            m.insert(k).count = next;
            ref[k] = next++;
        }
        ASSERT_EQ(m.size(), ref.size()) << step;
    }
    size_t dense = 0;
    for (const auto& [block, b] : m.blocks()) dense += b.slot != nullptr;
    EXPECT_GT(dense, 0u);
    expectBlocksConsistent(m);
    for (const auto& [key, count] : ref)
    {
        const Voxel* v = static_cast<const VoxelMap&>(m).find(key);
        ASSERT_NE(v, nullptr);
        EXPECT_EQ(v->count, count);
    }
}

TEST(StaticMapVoxels, PointsAreSortedFilteredAndRounded)
{
    VoxelMap m(0.02);
    auto add = [&](uint64_t key, const Eigen::Vector3f& sum, float b, float g, float r, uint32_t n)
    {
        Voxel& v = m.insert(key);
        v.sum_x = sum.x();
        v.sum_y = sum.y();
        v.sum_z = sum.z();
        v.sum_b = b;
        v.sum_g = g;
        v.sum_r = r;
        v.count = n;
        return &v;
    };
    add(packKey(5, 0, 0), {0.22f, 0.02f, 0.02f}, 5, 600, 0, 2);             // kept: colour 2.5, 300
    add(packKey(-5, 0, 0), {-0.09f, 0.01f, 0.01f}, 10, 20, 30, 1);          // below min_points
    add(packKey(-4, 0, 0), {-0.14f, 0.02f, 0.02f}, 20, 40, 60, 2);          // kept, sorts first
    add(packKey(0, 0, 0), {0.02f, 0.02f, 0.02f}, 0, 0, 0, 2)->changed = 1;  // appeared object

    const auto pts = m.points(2);
    ASSERT_EQ(pts.xyz.size(), 2u);
    ASSERT_EQ(pts.bgr.size(), 2u);
    EXPECT_FLOAT_EQ(pts.xyz[0].x(), -0.07f);
    EXPECT_FLOAT_EQ(pts.xyz[0].z(), 0.01f);
    EXPECT_EQ(pts.bgr[0], (std::array<uint8_t, 3>{10, 20, 30}));
    EXPECT_FLOAT_EQ(pts.xyz[1].x(), 0.11f);
    // 2.5 rounds away from zero (lround), 300 is clamped.
    EXPECT_EQ(pts.bgr[1], (std::array<uint8_t, 3>{3, 255, 0}));
    EXPECT_EQ(m.points(1).xyz.size(), 3u);
}
