// Issue 11: any robot, any RGB-D rawlog. The shipped config/rgbd.ini, as it is, on simulated
// rooms whose odometry differs from every shipped scene (another encoder resolution, a wheel
// base 5 % off, wheel scale errors up to 20 %), and on the same rooms with the odometry records
// removed (observation-only RGB-D, as a hand-held or TUM recording). The seeds and calibrations
// here are used by no other test and were not used to choose any parameter.
#include "TestSupport.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <ostream>
#include <string>

namespace fs = std::filesystem;

namespace
{
const std::string kBin = DEKF_BIN_DIR;
const std::string kSrc = DEKF_SOURCE_DIR;

using dekf::test::readFile;
using dekf::test::sh;
constexpr auto& num = dekf::test::summaryNumber;

/// The string after `"key": "` in summary.json text; empty when absent.
std::string summaryString(const std::string& js, const std::string& key)
{
    const auto p = js.find("\"" + key + "\": \"");
    if (p == std::string::npos) return "";
    const auto b = p + key.size() + 5;
    return js.substr(b, js.find('"', b) - b);
}

std::string tempDir(const std::string& name)
{
    const std::string d =
        std::string(DEKF_BIN_DIR) + "/../test_out/motion/" + name + "_" + std::to_string(getpid());
    fs::remove_all(d);
    fs::create_directories(d);
    return d;
}

dekf::test::ShResult simulate(const std::string& rawlog, int seed, const std::string& sets)
{
    return sh(kBin + "/dekf-simulate --config " + kSrc + "/config/sim/rgbd_demo.ini --out " +
              rawlog + " --seed " + std::to_string(seed) + " --quiet" + sets);
}

dekf::test::ShResult slam(const std::string& rawlog, const std::string& out,
                          const std::string& extra = "")
{
    return sh(kBin + "/dekf-slam --config " + kSrc + "/config/rgbd.ini --rawlog " + rawlog +
              " --out " + out + extra + " --quiet");
}

struct RunFigures
{
    double ate = 0, wrong = 0, frames = 0, without_motion = 0;
    std::string source;
    std::string js;
};

RunFigures read(const std::string& out)
{
    RunFigures r;
    r.js = readFile(out + "/summary.json");
    r.ate = num(r.js, "ate_rmse_m");
    r.wrong = num(r.js, "ingoing_wrong") + num(r.js, "outgoing_wrong");
    r.frames = num(r.js, "frames");
    r.without_motion = num(r.js, "frames_without_motion");
    r.source = summaryString(r.js, "motion_source");
    return r;
}

/// Another robot: its own wheel base and encoder resolution, and odometry that integrates its
/// ticks with a wrong wheel base and wrong wheel radii.
struct Robot
{
    const char* name;
    int seed;
    double ticks_per_m, wheel_base_m, odo_wheel_base_m, left_scale, right_scale;
    std::string calibrated() const
    {
        return " --set robot.wheel_base_m=" + std::to_string(wheel_base_m) +
               " --set odometry.wheel_base_m=" + std::to_string(wheel_base_m) +
               " --set odometry.ticks_per_m=" + std::to_string(ticks_per_m) +
               " --set odometry.left_scale_error=0 --set odometry.right_scale_error=0";
    }
    std::string miscalibrated() const
    {
        return " --set robot.wheel_base_m=" + std::to_string(wheel_base_m) +
               " --set odometry.wheel_base_m=" + std::to_string(odo_wheel_base_m) +
               " --set odometry.ticks_per_m=" + std::to_string(ticks_per_m) +
               " --set odometry.left_scale_error=" + std::to_string(left_scale) +
               " --set odometry.right_scale_error=" + std::to_string(right_scale);
    }
};

void PrintTo(const Robot& r, std::ostream* os)
{
    *os << r.name;
}

class OtherRobot : public ::testing::TestWithParam<Robot>
{
};

TEST_P(OtherRobot, ShippedConfigNeedsNoCalibrationAndNoOdometry)
{
    const Robot& rb = GetParam();
    const std::string d = tempDir(rb.name);
    const std::string good = d + "/calibrated.rawlog", bad = d + "/miscalibrated.rawlog";
    auto r = simulate(good, rb.seed, rb.calibrated());
    ASSERT_EQ(r.code, 0) << r.out;
    r = simulate(bad, rb.seed, rb.miscalibrated());
    ASSERT_EQ(r.code, 0) << r.out;

    r = slam(good, d + "/good");
    ASSERT_EQ(r.code, 0) << r.out;
    r = slam(bad, d + "/bad");
    ASSERT_EQ(r.code, 0) << r.out;
    const RunFigures g = read(d + "/good"), b = read(d + "/bad");

    // Observation-only copy, as MRPT's own tool makes it, in its own folder beside the same
    // ground-truth files (same stem).
    fs::create_directories(d + "/obs");
    const std::string obs = d + "/obs/miscalibrated.rawlog";
    r = sh("rawlog-edit --remove-label ODOMETRY -i " + bad + " -o " + obs);
    ASSERT_EQ(r.code, 0) << r.out;
    for (const auto& e : fs::directory_iterator(d))
    {
        const std::string name = e.path().filename().string();
        if (name.rfind("miscalibrated", 0) == 0 && name != "miscalibrated.rawlog")
            fs::copy(e.path(), d + "/obs/" + name, fs::copy_options::recursive);
    }
    r = slam(obs, d + "/visual");
    ASSERT_EQ(r.code, 0) << r.out;
    const RunFigures v = read(d + "/visual");

    std::printf(
        "%s (seed %d): ATE calibrated %.4f m (%g wrong events), miscalibrated %.4f m (%g wrong), "
        "no odometry %.4f m (%g wrong); motion %s / %s / %s\n",
        rb.name, rb.seed, g.ate, g.wrong, b.ate, b.wrong, v.ate, v.wrong, g.source.c_str(),
        b.source.c_str(), v.source.c_str());

    // The targets.
    EXPECT_LE(b.ate, 0.01);
    EXPECT_LE(b.wrong, g.wrong);
    EXPECT_LE(v.ate, 0.02);
    // Every frame after the first had a motion, and the summary says where it came from.
    EXPECT_EQ(g.without_motion, 0);
    EXPECT_EQ(b.without_motion, 0);
    EXPECT_EQ(v.without_motion, 0);
    EXPECT_EQ(b.source, "fused");
    EXPECT_EQ(v.source, "visual");
    EXPECT_GT(v.frames, 150);
    // The online calibration finds the wheels' scale error (left and right both too large: the
    // odometry over-reports the distance by about their mean).
    const double scale = num(b.js, "odometry_scale_xy");
    EXPECT_NEAR(scale, 1.0 / (1.0 + 0.5 * (rb.left_scale + rb.right_scale)), 0.03);

    // Odometry alone on the observation-only copy: every frame without motion, said so.
    r = slam(obs, d + "/frozen", " --set frontend.motion=odometry");
    ASSERT_EQ(r.code, 0) << r.out;
    EXPECT_NE(r.out.find("had no motion"), std::string::npos) << r.out;
    const RunFigures f = read(d + "/frozen");
    EXPECT_EQ(f.without_motion, f.frames - 1);
    EXPECT_EQ(f.source, "none");
    EXPECT_NE(f.js.find("the rawlog has no odometry"), std::string::npos);
    fs::remove_all(d);
}

INSTANTIATE_TEST_SUITE_P(Robots, OtherRobot,
                         ::testing::Values(
                             // 8000 ticks/m, 0.335 m wheel base, odometry integrated with a wheel
                             // base 5 % long and both wheels 20 % and 12 % too large.
                             Robot{"robot_a", 21, 8000, 0.335, 0.335 * 1.05, 0.20, 0.12},
                             // 4096 ticks/m, 0.42 m, wheel base 5 % short, the left wheel 6 % too
                             // large and the right one 2 % too small.
                             Robot{"robot_b", 22, 4096, 0.42, 0.42 * 0.95, 0.06, -0.02}),
                         [](const ::testing::TestParamInfo<Robot>& i)
                         { return std::string(i.param.name); });

}  // namespace
