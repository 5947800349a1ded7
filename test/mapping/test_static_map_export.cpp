// Static map unit "exporters" (src/static_map/Exporters.h): atomic writes (no partial file when
// the writer throws, a failed rename reported), the output folder check, the four map files.
#include <gtest/gtest.h>
#include <octomap/OcTree.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <sstream>

#include "Exporters.h"
#include "OctoMapLayer.h"

using namespace dekf;
using namespace dekf::mapping;
using namespace dekf::mapping::detail;

namespace
{
std::string freshDir(const std::string& name)
{
    const auto d = std::filesystem::temp_directory_path() /
                   ("dekf_map_export_" + name + "_" + std::to_string(::getpid()));
    std::filesystem::remove_all(d);
    std::filesystem::create_directories(d);
    return d.string();
}

std::string slurp(const std::string& path)
{
    std::ifstream f(path);
    std::stringstream ss;
    ss << f.rdbuf();
    return ss.str();
}

void writeText(const std::string& path, const std::string& text)
{
    std::ofstream f(path);
    f << text;
}
}  // namespace

TEST(StaticMapExport, AtomicWriteRenamesTheTemporaryFile)
{
    const std::string dir = freshDir("ok");
    const std::string path = dir + "/out.txt";
    std::string written_to;
    atomicWrite(path,
                [&](const std::string& tmp)
                {
                    written_to = tmp;
                    writeText(tmp, "new");
                    EXPECT_FALSE(std::filesystem::exists(path));  // not before the rename
                });
    EXPECT_EQ(written_to, path + ".tmp");
    EXPECT_EQ(slurp(path), "new");
    EXPECT_FALSE(std::filesystem::exists(path + ".tmp"));
    std::filesystem::remove_all(dir);
}

TEST(StaticMapExport, AtomicWriteLeavesNoPartialFileWhenTheWriterThrows)
{
    const std::string dir = freshDir("throws");
    const std::string path = dir + "/out.txt";
    auto failing = [](const std::string& tmp)
    {
        writeText(tmp, "partial");
        throw std::runtime_error("disk full");
    };
    try
    {
        atomicWrite(path, failing);
        FAIL() << "no exception";
    }
    catch (const std::runtime_error& e)
    {
        EXPECT_STREQ(e.what(), "disk full");  // the writer's own error
    }
    EXPECT_FALSE(std::filesystem::exists(path));
    EXPECT_FALSE(std::filesystem::exists(path + ".tmp"));
    // An earlier file stays as it was.
    writeText(path, "old");
    EXPECT_THROW(atomicWrite(path, failing), std::runtime_error);
    EXPECT_EQ(slurp(path), "old");
    EXPECT_FALSE(std::filesystem::exists(path + ".tmp"));
    std::filesystem::remove_all(dir);
}

TEST(StaticMapExport, AtomicWriteReportsAFailedRename)
{
    const std::string dir = freshDir("rename");
    const std::string path = dir + "/taken";
    std::filesystem::create_directories(path + "/inside");  // a non-empty folder of that name
    try
    {
        atomicWrite(path, [](const std::string& tmp) { writeText(tmp, "x"); });
        FAIL() << "no exception";
    }
    catch (const std::runtime_error& e)
    {
        EXPECT_EQ(std::string(e.what()), "cannot rename '" + path + ".tmp' to '" + path + "'");
    }
    EXPECT_FALSE(std::filesystem::exists(path + ".tmp"));
    EXPECT_TRUE(std::filesystem::is_directory(path + "/inside"));
    std::filesystem::remove_all(dir);
}

TEST(StaticMapExport, CheckOutputFolderNeedsAFolder)
{
    const std::string dir = freshDir("check");
    EXPECT_NO_THROW(checkOutputFolder(dir));
    EXPECT_TRUE(std::filesystem::is_empty(dir));  // the probe is removed
    try
    {
        checkOutputFolder(dir + "/missing");
        FAIL() << "no exception";
    }
    catch (const std::runtime_error& e)
    {
        EXPECT_NE(std::string(e.what()).find("does not exist or is not a folder"),
                  std::string::npos);
    }
    writeText(dir + "/file", "x");
    EXPECT_THROW(checkOutputFolder(dir + "/file"), std::runtime_error);
    std::filesystem::remove_all(dir);
}

TEST(StaticMapExport, WriteMapFilesWritesTheFourFilesAndPrunesTheTree)
{
    const std::string dir = freshDir("files");
    StaticMapParams p;
    p.octomap_ray_stride = 1;
    OctoMapLayer layer(p);
    // A full 2 x 2 x 2 block of occupied leaves: pruned to one node before the .bt is written.
    for (int i = 0; i < 8; ++i)
        layer.octree->updateNode(
            octomap::point3d(0.02f + 0.04f * (i & 1), 0.02f + 0.04f * ((i >> 1) & 1),
                             0.02f + 0.04f * ((i >> 2) & 1)),
            true, true);
    core::MapPoints pts;
    pts.xyz = {{0.02f, 0.02f, 0.02f}, {0.06f, 0.02f, 0.02f}};
    pts.bgr = {{1, 2, 3}, {4, 5, 6}};
    writeMapFiles(dir + "/map_static", pts, layer);
    for (const char* ext : {".pcd", ".ply", ".bt", ".ot"})
    {
        const std::string f = dir + "/map_static" + ext;
        EXPECT_TRUE(std::filesystem::is_regular_file(f)) << f;
        EXPECT_GT(std::filesystem::file_size(f), 0u) << f;
        EXPECT_FALSE(std::filesystem::exists(f + ".tmp")) << f;
    }
    EXPECT_EQ(layer.octree->getNumLeafNodes(), 1u);
    octomap::OcTree back(0.1);
    ASSERT_TRUE(back.readBinary(dir + "/map_static.bt"));
    EXPECT_EQ(back.getNumLeafNodes(), 1u);
    EXPECT_NE(slurp(dir + "/map_static.pcd").find("POINTS 2"), std::string::npos);
    std::filesystem::remove_all(dir);
}
