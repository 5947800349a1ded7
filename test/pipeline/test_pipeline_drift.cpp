// Issue 12, "drift is not a move": a random room of 13-15 m x 8-10 m (config/sim/random.ini,
// seed 3, a seed of the tuning block), driven on the wheel odometry alone with 3 % wheel scale
// errors and slip, so the robot is 5-20 cm off when it comes back to the start. The shipped
// config/rgbd.ini must not read that error as objects moving: no unchanged object or room
// surface is declared dynamic. QVGA at 5 Hz keeps the test under two minutes.
#include "TestSupport.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <string>

namespace fs = std::filesystem;

namespace
{
const std::string kBin = DEKF_BIN_DIR;
const std::string kSrc = DEKF_SOURCE_DIR;
constexpr auto& num = dekf::test::summaryNumber;
}  // namespace

TEST(Drift, LoopErrorOfDecimetresIsNotAMove)
{
    const std::string dir = kBin + "/../test_out/drift/run_" + std::to_string(getpid());
    fs::remove_all(dir);
    fs::create_directories(dir);
    const std::string rawlog = dir + "/hall.rawlog";
    const std::string scene =
        " --set random.room_x_m=13,15 --set random.room_y_m=8,10"
        " --set random.path_margin_m=1.5,2.0 --set random.slip_sigma_per_sqrt_m=0.008"
        " --set random.wheel_scale_error=-0.03,0.03 --set camera.width_px=320"
        " --set camera.height_px=240 --set camera.fx_px=262.5 --set camera.fy_px=262.5"
        " --set camera.cx_px=159.5 --set camera.cy_px=119.5 --set camera.frame_rate_hz=5";
    const auto sim =
        dekf::test::sh(kBin + "/dekf-simulate --config " + kSrc +
                       "/config/sim/random.ini --seed 3 --quiet --out " + rawlog + scene);
    ASSERT_EQ(sim.code, 0) << sim.out;
    const auto run = dekf::test::sh(kBin + "/dekf-slam --config " + kSrc +
                                    "/config/rgbd.ini --rawlog " + rawlog + " --out " + dir +
                                    "/run --set frontend.motion=odometry"
                                    " --set frontend.odometry_calibration=false --quiet");
    ASSERT_EQ(run.code, 0) << run.out;
    const std::string js = dekf::test::readFile(dir + "/run/summary.json");
    // The scene is what it claims: decimetres of error at the loop (measured 0.197 m).
    EXPECT_GT(num(js, "robot_error_max_m"), 0.05) << js;
    EXPECT_LT(num(js, "robot_error_max_m"), 0.30) << js;
    // No false dynamic object (measured 0; per event 3 wrong ingoing and 4 wrong outgoing
    // landmark events, none making a surface dynamic).
    EXPECT_EQ(num(js, "false_dynamic_objects"), 0) << js;
    EXPECT_EQ(num(js, "outgoing_objects_declared_wrong"), 0) << js;
    EXPECT_EQ(num(js, "ingoing_objects_declared_wrong"), 0) << js;
    // The real removal of this scene is still found (measured: 1 of 1 objects).
    EXPECT_EQ(num(js, "outgoing_objects_found"), num(js, "outgoing_objects_expected")) << js;
    fs::remove_all(dir);
}
