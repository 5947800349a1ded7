// Static map unit "segmentation" (src/static_map/Segmentation.h): the decimated grid, region
// growing in the frame from observation pixels and landmark places, the extent bound, region
// growing in the voxel map, the removal of mapped objects.
#include <gtest/gtest.h>

#include <cmath>

#include "Segmentation.h"

using namespace dekf;
using namespace dekf::mapping;
using namespace dekf::mapping::detail;

namespace
{
/// A 40 x 30 frame (fx = fy = 30): a wall at 3 m, a box face at 1.5 m over u, v in [10, 20).
core::RgbdFrame boxFrame()
{
    core::RgbdFrame f;
    f.width = 40;
    f.height = 30;
    f.fx = f.fy = 30;
    f.cx = 20;
    f.cy = 15;
    f.depth_m.assign(static_cast<size_t>(f.width) * f.height, 3.0f);
    for (int v = 10; v < 20; ++v)
        for (int u = 10; u < 20; ++u) f.depth_m[static_cast<size_t>(v) * f.width + u] = 1.5f;
    return f;
}

/// The keys with the grid of boxFrame() at stride 1.
StaticMapParams strideOne()
{
    StaticMapParams p;
    p.depth_stride_px = 1;
    return p;
}

bool inBox(const FrameGrid& g, size_t i)
{
    const int u = static_cast<int>(i % g.gw), v = static_cast<int>(i / g.gw);
    return u >= 10 && u < 20 && v >= 10 && v < 20;
}

size_t members(const FrameGrid& g)
{
    return static_cast<size_t>(std::count(g.member.begin(), g.member.end(), 1));
}

core::LandmarkEstimate dynamicAt(const Eigen::Vector3d& p, bool located = true)
{
    core::LandmarkEstimate l;
    l.id = 7;
    l.cls = core::LandmarkClass::Dynamic;
    l.p_world = p;
    l.located = located;
    return l;
}

/// A voxel of `m` with its centroid at `c` (one point).
void addPoint(VoxelMap& m, const Eigen::Vector3f& c)
{
    Voxel& v = m.insert(m.keyOf(c));
    v.sum_x = c.x();
    v.sum_y = c.y();
    v.sum_z = c.z();
    v.count = 1;
}

/// Voxel centre of index (i, 0, 25) at 2 cm: x = 0.02 i + 0.01, z = 0.51.
Eigen::Vector3f along(int i)
{
    return {0.02f * static_cast<float>(i) + 0.01f, 0.01f, 0.51f};
}
}  // namespace

TEST(StaticMapSegmentation, BuildGridBackProjectsTheDecimatedPixels)
{
    core::RgbdFrame f;
    f.width = 8;
    f.height = 6;
    f.fx = f.fy = 10;
    f.cx = 4;
    f.cy = 3;
    f.depth_m.assign(48, 2.0f);
    f.depth_m[0] = 0.0f;                                             // (0, 0): no depth
    f.depth_m[2 * 8 + 2] = std::numeric_limits<float>::quiet_NaN();  // (2, 2)
    FrameGrid g;
    buildGrid(f, mrpt::poses::CPose3D(1, 2, 3, 0, 0, 0), 2, g);
    ASSERT_EQ(g.gw, 4);
    ASSERT_EQ(g.gh, 3);
    ASSERT_EQ(g.depth.size(), 12u);
    EXPECT_EQ(g.depth[g.index(0, 0)], 0.0f);
    EXPECT_EQ(g.depth[g.index(1, 1)], 0.0f);  // pixel (2, 2)
    EXPECT_EQ(g.depth[g.index(1, 2)], 2.0f);
    // Cell (1, 2) is pixel (2, 4): camera ((2 - 4) / 10 * 2, (4 - 3) / 10 * 2, 2), then + t.
    const Eigen::Vector3f q = g.p_world[g.index(1, 2)];
    EXPECT_NEAR(q.x(), 1.0f - 0.4f, 1e-6);
    EXPECT_NEAR(q.y(), 2.0f + 0.2f, 1e-6);
    EXPECT_NEAR(q.z(), 3.0f + 2.0f, 1e-6);
    EXPECT_EQ(std::count(g.structure.begin(), g.structure.end(), 0), 12);
    EXPECT_EQ(std::count(g.member.begin(), g.member.end(), 0), 12);
}

TEST(StaticMapSegmentation, SegmentFrameGrowsTheObjectNotTheWallBehindIt)
{
    const StaticMapParams p = strideOne();
    const auto f = boxFrame();
    const mrpt::poses::CPose3D T_wc;  // camera = world
    FrameGrid g;
    buildGrid(f, T_wc, 1, g);
    // From an observation pixel on the box.
    segmentFrame(p, f, T_wc, {dynamicAt({9, 9, 9}, false)}, {{15.0, 15.0}}, g);
    EXPECT_EQ(members(g), 100u);
    for (size_t i = 0; i < g.member.size(); ++i) EXPECT_EQ(g.member[i] != 0, inBox(g, i)) << i;

    // From the landmark's place on the box's surface (pixel (15, 15) at 1.5 m), no pixel.
    buildGrid(f, T_wc, 1, g);
    segmentFrame(p, f, T_wc, {dynamicAt({-0.25, 0.0, 1.5})}, {}, g);
    EXPECT_EQ(members(g), 100u);
    // A place 0.5 m in front of the surface seeds nothing; nor does a static landmark.
    buildGrid(f, T_wc, 1, g);
    segmentFrame(p, f, T_wc, {dynamicAt({-0.25, 0.0, 1.0})}, {}, g);
    EXPECT_EQ(members(g), 0u);
    auto stat = dynamicAt({-0.25, 0.0, 1.5});
    stat.cls = core::LandmarkClass::Static;
    segmentFrame(p, f, T_wc, {stat}, {{15.0, 15.0}}, g);
    EXPECT_EQ(members(g), 0u);
}

TEST(StaticMapSegmentation, StructureCellsJoinButDoNotGrow)
{
    const StaticMapParams p = strideOne();
    const auto f = boxFrame();
    const mrpt::poses::CPose3D T_wc;
    FrameGrid g;
    buildGrid(f, T_wc, 1, g);
    for (int v = 10; v < 20; ++v) g.structure[g.index(15, v)] = 1;  // a column across the box
    segmentFrame(p, f, T_wc, {dynamicAt({9, 9, 9}, false)}, {{12.0, 15.0}}, g);
    EXPECT_EQ(members(g), 60u);  // columns 10..14 and the structure column 15
    EXPECT_TRUE(g.member[g.index(15, 12)]);
    EXPECT_FALSE(g.member[g.index(16, 12)]);
}

TEST(StaticMapSegmentation, SegmentFrameRespectsTheExtentBound)
{
    StaticMapParams p = strideOne();
    p.segment_max_radius_m = 0.12;  // box cells are 5 cm apart at 1.5 m
    const auto f = boxFrame();
    const mrpt::poses::CPose3D T_wc;
    FrameGrid g;
    buildGrid(f, T_wc, 1, g);
    segmentFrame(p, f, T_wc, {dynamicAt({9, 9, 9}, false)}, {{15.0, 15.0}}, g);
    // cells within 0.12 m of the seed: offsets (du, dv) with 0.05 |(du, dv)| <= 0.12
    size_t expected = 0;
    for (int dv = -5; dv <= 5; ++dv)
        for (int du = -5; du <= 5; ++du)
            if (0.05 * std::hypot(du, dv) <= 0.119) ++expected;
    EXPECT_EQ(members(g), expected);
}

TEST(StaticMapSegmentation, SeedBallContainsWithinTheRadiusOfASeed)
{
    const SeedBall ball({{0, 0, 0}, {2, 0, 0}}, 1.0);
    EXPECT_TRUE(ball.contains({0.9f, 0, 0}));
    EXPECT_TRUE(ball.contains({2.0f, 0.95f, 0}));
    EXPECT_FALSE(ball.contains({1.0f, 0.8f, 0}));  // in the box, 1.28 m from both seeds
    EXPECT_FALSE(ball.contains({-1.1f, 0, 0}));
    EXPECT_FALSE(ball.contains({0, 0, 1.01f}));
}

TEST(StaticMapSegmentation, GrowInMapStopsAtGapsAtStructureAndAtTheBall)
{
    StaticMapParams p;
    p.map_link_m = 0.03;  // only face neighbours (2 cm) link
    p.plane_band_m = 0.005;
    VoxelMap m(p.voxel_size_m);
    for (int i = 0; i < 10; ++i) addPoint(m, along(i));
    for (int i = 12; i < 16; ++i) addPoint(m, along(i));  // 6 cm gap
    const StructureModel none(p);
    std::vector<MapCand> out;
    growInMap(p, m, none, {m.keyOf(along(0))}, SeedBall({along(0)}, 1.0), out);
    ASSERT_EQ(out.size(), 10u);
    for (size_t i = 1; i < out.size(); ++i) EXPECT_LT(out[i - 1].key, out[i].key);  // sorted
    for (const auto& c : out)
    {
        EXPECT_TRUE(c.member);
        EXPECT_FALSE(c.structure);
    }

    // A wall through voxel 5: it joins, flagged structure, and the growth stops there.
    StructureModel wall(p);
    StructurePlane pl;
    pl.n = Eigen::Vector3d::UnitX();
    pl.d = -static_cast<double>(along(5).x());
    pl.lo = Eigen::Vector3d(along(5).x(), -1, -1);
    pl.hi = Eigen::Vector3d(along(5).x(), 1, 2);
    wall.mergePlane(pl);
    growInMap(p, m, wall, {m.keyOf(along(0))}, SeedBall({along(0)}, 1.0), out);
    ASSERT_EQ(out.size(), 6u);
    EXPECT_EQ(out.back().key, m.keyOf(along(5)));
    EXPECT_TRUE(out.back().structure);

    // The ball bounds the extent: within 9 cm of voxel 0's centroid.
    growInMap(p, m, none, {m.keyOf(along(0))}, SeedBall({along(0)}, 0.09), out);
    EXPECT_EQ(out.size(), 5u);
    // A seed outside the ball takes nothing.
    growInMap(p, m, none, {m.keyOf(along(13))}, SeedBall({along(0)}, 0.09), out);
    EXPECT_TRUE(out.empty());
}

TEST(StaticMapSegmentation, RemoveMappedObjectsErasesTheObjectAtTheLandmark)
{
    StaticMapParams p;
    VoxelMap m(p.voxel_size_m);
    for (int i = 0; i < 10; ++i) addPoint(m, along(i));                            // the object
    for (int i = 0; i < 5; ++i) addPoint(m, along(i) + Eigen::Vector3f(3, 0, 0));  // far away
    const StructureModel s(p);
    const Eigen::Vector3d place = along(3).cast<double>() + Eigen::Vector3d(0, 0.01, 0);

    // Not dynamic, or 10 cm off the surface: nothing.
    auto l = dynamicAt(place);
    l.cls = core::LandmarkClass::Static;
    EXPECT_FALSE(removeMappedObjects(p, m, s, {l}));
    EXPECT_FALSE(removeMappedObjects(p, m, s, {dynamicAt(place + Eigen::Vector3d(0, 0, 0.1))}));
    EXPECT_EQ(m.size(), 15u);

    const auto r = removeMappedObjects(p, m, s, {dynamicAt(place)});
    ASSERT_TRUE(r);
    EXPECT_EQ(r->centroids.size(), 10u);
    EXPECT_EQ(m.size(), 5u);
    for (int i = 0; i < 10; ++i) EXPECT_EQ(m.find(m.keyOf(along(i))), nullptr);
    EXPECT_TRUE(r->ball.contains(place.cast<float>()));
    EXPECT_FALSE(r->ball.contains(along(0) + Eigen::Vector3f(3, 0, 0)));
}
