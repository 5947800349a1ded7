// Static map outputs read back by their own ecosystems' tools (issue 5): PCD and PLY by PCL,
// .bt and .ot by liboctomap; atomic writes keep earlier outputs when a later write fails.
#include <dekf/mapping/StaticMap.h>
#include <gtest/gtest.h>
#include <octomap/AbstractOcTree.h>
#include <octomap/ColorOcTree.h>
#include <octomap/OcTree.h>
#include <pcl/io/pcd_io.h>
#include <pcl/io/ply_io.h>
#include <pcl/point_types.h>
#include <sys/stat.h>
#include <unistd.h>

#include <filesystem>
#include <memory>

#include "SyntheticScene.h"

using namespace dekf;
using namespace dekf::mapping;
using namespace dekf::mapping::test;

TEST(StaticMapFiles, ReadableByPclAndOctomap)
{
    Scene sc;
    StaticMap map;
    FakeBackend be;
    for (int k = 0; k < 8; ++k)
    {
        const Eigen::Vector3d r(0.2 + 0.05 * k, -0.3 + 0.1 * k, mrpt::DEG2RAD(10.0 - 3.0 * k));
        core::Step step;
        step.index = static_cast<size_t>(k);
        step.rgbd = renderFrame(sc, r, 160, 120, 7u + k);
        be.robot_est.x = r;
        map.update(step, be);
    }
    const auto d =
        std::filesystem::temp_directory_path() / ("dekf_map_files_" + std::to_string(::getpid()));
    std::filesystem::remove_all(d);
    std::filesystem::create_directories(d);
    const auto names = map.write(d.string());
    ASSERT_EQ(names.size(), 4u);
    const auto pts = map.staticPoints();
    ASSERT_GT(pts.xyz.size(), 1000u);
    ASSERT_EQ(pts.bgr.size(), pts.xyz.size());

    pcl::PointCloud<pcl::PointXYZRGB> pcd, ply;
    ASSERT_EQ(pcl::io::loadPCDFile(d.string() + "/map_static.pcd", pcd), 0);
    EXPECT_EQ(pcd.size(), pts.xyz.size());
    EXPECT_FLOAT_EQ(pcd[10].x, pts.xyz[10].x());
    EXPECT_EQ(pcd[10].b, pts.bgr[10][0]);
    EXPECT_EQ(pcd[10].r, pts.bgr[10][2]);
    ASSERT_EQ(pcl::io::loadPLYFile(d.string() + "/map_static.ply", ply), 0);
    EXPECT_EQ(ply.size(), pts.xyz.size());

    octomap::OcTree bt(0.1);
    ASSERT_TRUE(bt.readBinary(d.string() + "/map_static.bt"));
    EXPECT_GT(bt.getNumLeafNodes(), 1000u);
    std::unique_ptr<octomap::AbstractOcTree> at(
        octomap::AbstractOcTree::read(d.string() + "/map_static.ot"));
    ASSERT_NE(at, nullptr);
    auto* ct = dynamic_cast<octomap::ColorOcTree*>(at.get());
    ASSERT_NE(ct, nullptr);
    size_t occupied = 0, coloured = 0;
    for (auto it = ct->begin_leafs(); it != ct->end_leafs(); ++it)
        if (ct->isNodeOccupied(*it))
        {
            ++occupied;
            const auto c = it->getColor();
            if (!(c.r == 255 && c.g == 255 && c.b == 255)) ++coloured;
        }
    EXPECT_GT(occupied, 500u);
    EXPECT_GT(coloured, occupied / 2);

    // A failing write (folder made read-only) throws and leaves the earlier files as they were.
    if (::geteuid() != 0)
    {
        ::chmod(d.c_str(), 0555);
        EXPECT_THROW(map.write(d.string()), std::runtime_error);
        ::chmod(d.c_str(), 0755);
        pcl::PointCloud<pcl::PointXYZRGB> again;
        ASSERT_EQ(pcl::io::loadPCDFile(d.string() + "/map_static.pcd", again), 0);
        EXPECT_EQ(again.size(), pts.xyz.size());
    }
    // Root ignores permissions: a folder in the way of map_static.ply makes its rename fail.
    std::filesystem::remove(d / "map_static.ply");
    std::filesystem::create_directories(d / "map_static.ply" / "x");
    EXPECT_THROW(map.write(d.string()), std::runtime_error);
    pcl::PointCloud<pcl::PointXYZRGB> again;
    ASSERT_EQ(pcl::io::loadPCDFile(d.string() + "/map_static.pcd", again), 0);
    EXPECT_EQ(again.size(), pts.xyz.size());
    EXPECT_FALSE(std::filesystem::exists(d / "map_static.ply.tmp"));
    EXPECT_TRUE(std::filesystem::exists(d / "map_static.bt"));  // the earlier one, untouched
    std::filesystem::remove_all(d);
}
