/// Issue 4: every shipped RGB-D config loads with no unknown key, and bad scenario configs fail
/// with a message naming the key.
#include "RgbdTestUtil.h"

#include <gtest/gtest.h>

using namespace dekf;
using namespace dekf::sim;
using dekf::sim::test::configPath;
using dekf::sim::test::testConfig;

namespace
{
/// Loads and validates; returns the ConfigError text ("" when the config is accepted).
std::string errorOf(const std::vector<std::string>& overrides)
{
    try
    {
        const auto cfg = testConfig(overrides);
        RgbdSimulator sim(RgbdScenario::load(cfg), 1);
        sim.validate(cfg);
        return "";
    }
    catch (const core::ConfigError& e)
    {
        return e.what();
    }
}
}  // namespace

TEST(RgbdConfig, ShippedConfigsLoadValidateAndUseEveryKey)
{
    for (const char* name : {"rgbd_test.ini", "rgbd_room.ini", "rgbd_hard.ini"})
    {
        SCOPED_TRACE(name);
        auto cfg = core::Config::fromFile(configPath(name));
        EXPECT_EQ(cfg.getString("simulation", "mode", ""), "rgbd");
        RgbdSimulator sim(RgbdScenario::load(cfg), 1);
        EXPECT_NO_THROW(sim.validate(cfg));
        EXPECT_NO_THROW(cfg.checkAllUsed());
        EXPECT_GE(sim.path().lap_end_s.size(), 2u);
    }
}

TEST(RgbdConfig, RoomConfigIsVgaWithTwoMovesAndARemoval)
{
    const auto sc = RgbdScenario::load(core::Config::fromFile(configPath("rgbd_room.ini")));
    EXPECT_EQ(sc.camera.width_px, 640);
    EXPECT_EQ(sc.camera.height_px, 480);
    int moves = 0, removes = 0;
    for (const auto& e : sc.events)
    {
        moves += e.action == "move";
        removes += e.action == "remove";
    }
    EXPECT_GE(moves, 2);
    EXPECT_GE(removes, 1);
}

TEST(RgbdConfig, TestConfigIsAcceptedAsShipped)
{
    EXPECT_EQ(errorOf({}), "");
}

TEST(RgbdConfig, ObjectOutsideTheRoomNamesThePose)
{
    const auto e = errorOf({"object_crate.pose=4.9,0.5,15"});
    EXPECT_NE(e.find("[object_crate] pose"), std::string::npos) << e;
    EXPECT_NE(e.find("leaves the room"), std::string::npos) << e;
}

TEST(RgbdConfig, MoveTargetOutsideTheRoomNamesTheKey)
{
    const auto e = errorOf({"event_move_crate.to=6,1,0"});
    EXPECT_NE(e.find("[event_move_crate] to"), std::string::npos) << e;
}

TEST(RgbdConfig, MoveInViewIsRefusedNamingTheTime)
{
    // The crate stands in front of the camera during the first seconds of the path.
    const auto e = errorOf({"event_move_crate.time_s=3"});
    EXPECT_NE(e.find("[event_move_crate] time_s"), std::string::npos) << e;
    EXPECT_NE(e.find("in view"), std::string::npos) << e;
}

TEST(RgbdConfig, MoveTargetInViewIsRefused)
{
    // At t = 18 s the old place is out of view; a new place in front of the camera is not.
    const auto e = errorOf({"event_move_crate.to=1.0,0.4,0"});
    EXPECT_NE(e.find("[event_move_crate] time_s"), std::string::npos) << e;
}

TEST(RgbdConfig, EventAfterThePathEndsIsRefused)
{
    const auto e = errorOf({"event_remove_panel.time_s=500"});
    EXPECT_NE(e.find("[event_remove_panel] time_s"), std::string::npos) << e;
}

TEST(RgbdConfig, ZeroImageSizeNamesTheKey)
{
    auto e = errorOf({"camera.width_px=0"});
    EXPECT_NE(e.find("[camera] width_px"), std::string::npos) << e;
    e = errorOf({"camera.height_px=0"});
    EXPECT_NE(e.find("[camera] height_px"), std::string::npos) << e;
}

TEST(RgbdConfig, NegativeNoiseNamesTheKey)
{
    for (const char* key : {"camera.depth_noise_coeff_per_m", "camera.color_noise_sigma",
                            "odometry.slip_sigma_per_sqrt_m"})
    {
        const std::string k(key);
        const auto e = errorOf({k + "=-0.1"});
        const std::string expect =
            "[" + k.substr(0, k.find('.')) + "] " + k.substr(k.find('.') + 1);
        EXPECT_NE(e.find(expect), std::string::npos) << e;
    }
}

TEST(RgbdConfig, RobotDrivingIntoAnObjectNamesThePose)
{
    const auto e = errorOf({"object_table.pose=2.5,1.3,0"});
    EXPECT_NE(e.find("[object_table] pose"), std::string::npos) << e;
    EXPECT_NE(e.find("runs into"), std::string::npos) << e;
}

TEST(RgbdConfig, UnknownObjectInEventNamesTheKey)
{
    const auto e = errorOf({"event_move_crate.object=sofa"});
    EXPECT_NE(e.find("[event_move_crate] object"), std::string::npos) << e;
}

TEST(RgbdConfig, UnknownKeyIsReported)
{
    auto cfg = testConfig({"camera.focal_px=500"});
    RgbdScenario::load(cfg);
    try
    {
        cfg.checkAllUsed();
        FAIL() << "unknown key accepted";
    }
    catch (const core::ConfigError& e)
    {
        EXPECT_NE(std::string(e.what()).find("focal_px"), std::string::npos) << e.what();
    }
}

TEST(RgbdConfig, UnknownKeyOrSectionFailsBeforeRendering)
{
    // simulateRgbd refuses before writing anything (no rawlog appears).
    const std::string dir = dekf::sim::test::freshDir("rgbd_unknown");
    for (const char* o : {"camera.focal_px=500", "object_sofa.pose=1,1,0"})
    {
        const auto cfg = testConfig({o});
        try
        {
            simulateRgbd(cfg, dir + "/x.rawlog", 1);
            ADD_FAILURE() << o << " accepted";
        }
        catch (const core::ConfigError& e)
        {
            const std::string what = e.what();
            EXPECT_TRUE(what.find("focal_px") != std::string::npos ||
                        what.find("object_sofa") != std::string::npos)
                << what;
        }
        EXPECT_FALSE(mrpt::system::fileExists(dir + "/x.rawlog"));
    }
    std::filesystem::remove_all(dir);
}
