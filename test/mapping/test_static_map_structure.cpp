// Static map unit "structure model" (src/static_map/StructureModel.h): RANSAC planes fitted to
// synthetic walls, plane merging, the structure test in and out of a plane's band and box and
// of the floor band.
#include <gtest/gtest.h>

#include <cmath>

#include "StructureModel.h"

using namespace dekf::mapping;
using namespace dekf::mapping::detail;

namespace
{
/// Grid points of the wall x = x0 over y in [y0, y1], z in [z0, z1], 2 cm apart; depth 2 m.
void wall(float x0, float y0, float y1, float z0, float z1, std::vector<Eigen::Vector3f>& pts,
          std::vector<float>& depth)
{
    for (int iy = 0; y0 + 0.02f * iy <= y1 + 1e-4f; ++iy)
        for (int iz = 0; z0 + 0.02f * iz <= z1 + 1e-4f; ++iz)
        {
            pts.emplace_back(x0, y0 + 0.02f * iy, z0 + 0.02f * iz);
            depth.push_back(2.0f);
        }
}

StructurePlane plane(const Eigen::Vector3d& n, double d, const Eigen::Vector3d& lo,
                     const Eigen::Vector3d& hi, size_t support)
{
    StructurePlane pl;
    pl.n = n;
    pl.d = d;
    pl.lo = lo;
    pl.hi = hi;
    pl.support = support;
    return pl;
}
}  // namespace

TEST(StaticMapStructure, PlaneFittedToASyntheticWallHasItsNormalOffsetAndBox)
{
    std::vector<Eigen::Vector3f> pts;
    std::vector<float> depth;
    wall(2.0f, -1.5f, 1.5f, 0.2f, 2.2f, pts, depth);
    StructureModel s;  // default keys: extent >= 1.5 m, share >= 5 %
    s.detectPlanes(pts, depth, 0);
    ASSERT_EQ(s.planes().size(), 1u);
    const auto& pl = s.planes()[0];
    EXPECT_NEAR(std::abs(pl.n.x()), 1.0, 1e-9);
    EXPECT_NEAR(pl.n.y(), 0.0, 1e-6);
    EXPECT_NEAR(pl.n.z(), 0.0, 1e-6);
    EXPECT_NEAR(pl.d, pl.n.x() > 0 ? -2.0 : 2.0, 1e-6);  // n.p + d = 0 at x = 2
    EXPECT_EQ(pl.support, pts.size());                   // every point is an inlier
    EXPECT_NEAR(pl.lo.x(), 2.0, 1e-6);
    EXPECT_NEAR(pl.hi.x(), 2.0, 1e-6);
    EXPECT_NEAR(pl.lo.y(), -1.5, 1e-5);
    EXPECT_NEAR(pl.hi.y(), 1.5, 1e-5);
    EXPECT_NEAR(pl.lo.z(), 0.2, 1e-5);
    EXPECT_NEAR(pl.hi.z(), 2.2, 1e-5);

    // The same points again (another keyframe): merged, not a second plane.
    s.detectPlanes(pts, depth, 1);
    EXPECT_EQ(s.planes().size(), 1u);
}

TEST(StaticMapStructure, NarrowFarOrTiltedPlanesAreNoStructure)
{
    StructureModel s;
    std::vector<Eigen::Vector3f> pts;
    std::vector<float> depth;
    wall(2.0f, 0.0f, 1.0f, 0.2f, 2.2f, pts, depth);  // 1 m < plane_min_extent_m
    s.detectPlanes(pts, depth, 0);
    EXPECT_TRUE(s.planes().empty());

    // Wide, but beyond plane_max_depth_m.
    pts.clear();
    depth.clear();
    wall(2.0f, -1.5f, 1.5f, 0.2f, 2.2f, pts, depth);
    std::fill(depth.begin(), depth.end(), 3.5f);
    s.detectPlanes(pts, depth, 0);
    EXPECT_TRUE(s.planes().empty());

    // Wide, tilted 20 degrees from vertical.
    for (auto& q : pts) q.x() = 2.0f + std::tan(20.0f * static_cast<float>(M_PI) / 180.0f) * q.z();
    std::fill(depth.begin(), depth.end(), 2.0f);
    s.detectPlanes(pts, depth, 0);
    EXPECT_TRUE(s.planes().empty());
}

TEST(StaticMapStructure, MergePlaneKeepsTheBetterSupportedEquationAndWidensTheBox)
{
    StructureModel s;
    s.mergePlane(plane({1, 0, 0}, -2.0, {2, 0, 0}, {2, 1, 1}, 100));
    // The same wall with the opposite normal, 1 cm off, better supported, next to the first box.
    s.mergePlane(plane({-1, 0, 0}, 2.01, {2, 1, 0}, {2, 2, 1.5}, 200));
    ASSERT_EQ(s.planes().size(), 1u);
    const auto& pl = s.planes()[0];
    EXPECT_EQ(pl.n, Eigen::Vector3d(1, 0, 0));  // oriented as the known plane
    EXPECT_DOUBLE_EQ(pl.d, -2.01);
    EXPECT_EQ(pl.support, 200u);
    EXPECT_EQ(pl.lo, Eigen::Vector3d(2, 0, 0));
    EXPECT_EQ(pl.hi, Eigen::Vector3d(2, 2, 1.5));
    // A weaker one widens the box only.
    s.mergePlane(plane({1, 0, 0}, -2.0, {2, -1, 0}, {2, 0, 1}, 50));
    ASSERT_EQ(s.planes().size(), 1u);
    EXPECT_DOUBLE_EQ(s.planes()[0].d, -2.01);
    EXPECT_EQ(s.planes()[0].lo, Eigen::Vector3d(2, -1, 0));
    // 10 cm off, or 10 degrees off: other planes.
    s.mergePlane(plane({1, 0, 0}, -2.1, {2.1, 0, 0}, {2.1, 1, 1}, 100));
    const double c = std::cos(10.0 * M_PI / 180.0), sn = std::sin(10.0 * M_PI / 180.0);
    s.mergePlane(plane({c, sn, 0}, -2.0, {2, 0, 0}, {2, 1, 1}, 100));
    EXPECT_EQ(s.planes().size(), 3u);
    s.clear();
    EXPECT_TRUE(s.planes().empty());
}

TEST(StaticMapStructure, IsStructureInAndOutOfThePlaneBoxAndTheFloorBand)
{
    StaticMapParams p;  // plane_band_m 0.02, floor_band_m 0.03
    StructureModel s(p);
    s.mergePlane(plane({1, 0, 0}, -2.0, {2, -1, 0.5}, {2, 1, 2}, 100));
    EXPECT_TRUE(s.isStructure({2.01f, 0.0f, 1.0f}));   // in the band, in the box
    EXPECT_TRUE(s.isStructure({1.99f, 0.0f, 1.0f}));   // the other side
    EXPECT_FALSE(s.isStructure({2.05f, 0.0f, 1.0f}));  // out of the band
    EXPECT_TRUE(s.isStructure({2.0f, 1.15f, 1.0f}));   // in the box's 0.2 m margin
    EXPECT_FALSE(s.isStructure({2.0f, 1.25f, 1.0f}));  // beyond it: the plane's far extension
    EXPECT_FALSE(s.isStructure({2.0f, 0.0f, 0.25f}));  // below the box
    // The floor band: under up = z and floor offset 0, then a floor 1 m lower.
    EXPECT_TRUE(s.isStructure({0.0f, 0.0f, 0.02f}));
    EXPECT_FALSE(s.isStructure({0.0f, 0.0f, 0.05f}));
    s.setFloor(Eigen::Vector3f::UnitZ(), 1.0f, true);
    EXPECT_NEAR(s.height({0.0f, 0.0f, -0.98f}), 0.02f, 1e-6);
    EXPECT_TRUE(s.isStructure({0.0f, 0.0f, -0.98f}));
    EXPECT_FALSE(s.isStructure({0.0f, 0.0f, 0.02f}));
    s.setFloor(Eigen::Vector3f::UnitZ(), 0.0f, false);  // no floor known
    EXPECT_FALSE(s.isStructure({0.0f, 0.0f, 0.02f}));
}
