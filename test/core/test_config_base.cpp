// Issue 13: a config file built on another ([config] base), as config/rgbd_handheld.ini is.
#include <dekf/core/Config.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <string>

namespace fs = std::filesystem;
using namespace dekf::core;

namespace
{
std::string folder()
{
    const std::string d =
        (fs::temp_directory_path() / ("dekf_config_base_" + std::to_string(::getpid()))).string();
    fs::create_directories(d + "/sub");
    return d;
}
void write(const std::string& path, const std::string& text)
{
    std::ofstream(path) << text;
}
}  // namespace

TEST(ConfigBase, KeysOverTheBaseRelativeToTheFile)
{
    const std::string d = folder();
    write(d + "/base.ini", "[a]\nx = 1\ny = 2\n[b]\nz = 3\n");
    write(d + "/sub/mid.ini", "[config]\nbase = ../base.ini\n[a]\ny = 20\n");
    write(d + "/sub/top.ini", "[config]\nbase = mid.ini\n[b]\nz = 30\n[c]\nw = 4\n");
    const Config c = Config::fromFile(d + "/sub/top.ini", {"a.x=100"});
    EXPECT_EQ(c.getString("a", "x", ""), "100");  // --set over everything
    EXPECT_EQ(c.getString("a", "y", ""), "20");   // the middle file over the base
    EXPECT_EQ(c.getString("b", "z", ""), "30");
    EXPECT_EQ(c.getString("c", "w", ""), "4");
    EXPECT_FALSE(c.hasSection("config"));  // consumed, not a section of the merged config
    fs::remove_all(d);
}

TEST(ConfigBase, ErrorsNameTheFileAndKey)
{
    const std::string d = folder();
    write(d + "/missing.ini", "[config]\nbase = nowhere.ini\n");
    EXPECT_THROW(
        {
            try
            {
                Config::fromFile(d + "/missing.ini");
            }
            catch (const ConfigError& e)
            {
                EXPECT_NE(std::string(e.what()).find("nowhere.ini"), std::string::npos);
                throw;
            }
        },
        ConfigError);
    write(d + "/loop.ini", "[config]\nbase = loop.ini\n");
    EXPECT_THROW(Config::fromFile(d + "/loop.ini"), ConfigError);
    write(d + "/typo.ini", "[config]\nbase = loop.ini\nbsae = x\n");
    try
    {
        Config::fromFile(d + "/typo.ini");
        ADD_FAILURE() << "an unknown [config] key must fail";
    }
    catch (const ConfigError& e)
    {
        EXPECT_NE(std::string(e.what()).find("bsae"), std::string::npos) << e.what();
    }
    fs::remove_all(d);
}

TEST(ConfigBase, ShippedHandHeldConfigIsRgbdWithItsOwnKeys)
{
    const Config c = Config::fromFile(std::string(DEKF_SOURCE_DIR) + "/config/rgbd_handheld.ini");
    EXPECT_EQ(c.getString("backend", "pose", ""), "se3");
    EXPECT_EQ(c.getString("frontend", "motion", ""), "visual");
    EXPECT_EQ(c.getString("backend", "policy", ""), "dynamic");  // from rgbd.ini
}
