// Issue 13: a hand-held camera. Simulated rooms seen by a camera carried along the path, rolling
// and pitching by up to 15 deg and moving up and down by 0.3 m, with no wheel odometry
// ([camera] path = handheld), run with the shipped config/rgbd_handheld.ini (pose = se3); the
// same rawlog under the planar config says that it is not planar. The seeds here are used by
// no other test and were not used to choose any parameter.
#include "TestSupport.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <string>

namespace fs = std::filesystem;

namespace
{
const std::string kBin = DEKF_BIN_DIR;
const std::string kSrc = DEKF_SOURCE_DIR;

using dekf::test::readFile;
using dekf::test::sh;
constexpr auto& num = dekf::test::summaryNumber;

std::string tempDir(const std::string& name)
{
    const std::string d = std::string(DEKF_BIN_DIR) + "/../test_out/handheld/" + name + "_" +
                          std::to_string(getpid());
    fs::remove_all(d);
    fs::create_directories(d);
    return d;
}

struct Scene
{
    const char* name;
    const char* config;  ///< under config/sim
    int seed;
    const char* sets;  ///< extra dekf-simulate overrides
};

class HandHeld : public ::testing::TestWithParam<Scene>
{
};
}  // namespace

TEST_P(HandHeld, Se3HoldsTheTargetsAndPlanarSaysItIsNotPlanar)
{
    const Scene sc = GetParam();
    const std::string d = tempDir(sc.name);
    const std::string rawlog = d + "/scene.rawlog";
    const auto s = sh(kBin + "/dekf-simulate --config " + kSrc + "/config/sim/" + sc.config +
                      " --out " + rawlog + " --seed " + std::to_string(sc.seed) +
                      " --set camera.path=handheld" + sc.sets + " --quiet");
    ASSERT_EQ(s.code, 0) << s.out;
    // No wheel odometry in the rawlog: the 6-DoF pose comes from visual odometry.
    const auto r = sh(kBin + "/dekf-slam --config " + kSrc + "/config/rgbd_handheld.ini --rawlog " +
                      rawlog + " --out " + d + "/se3 --quiet");
    ASSERT_EQ(r.code, 0) << r.out;
    const std::string js = readFile(d + "/se3/summary.json");
    const double ate = num(js, "ate_rmse_m"), rpe_rot = num(js, "camera_rpe_rot_deg_per_s");
    std::printf(
        "%s (seed %d), se3: ATE %.4f m, camera ATE %.4f m, rotation RPE %.3f deg/s, "
        "NEES %.2f; ingoing %g right %g wrong, outgoing %g right %g wrong, contamination "
        "%.4f, prior steps %g\n",
        sc.name, sc.seed, ate, num(js, "camera_ate_rmse_m"), rpe_rot, num(js, "nees_mean"),
        num(js, "ingoing_correct"), num(js, "ingoing_wrong"), num(js, "outgoing_correct"),
        num(js, "outgoing_wrong"), num(js, "map_contamination"), num(js, "motion_prior_steps"));
    EXPECT_NE(js.find("\"pose\": \"se3\""), std::string::npos);
    EXPECT_LE(ate, 0.02);
    EXPECT_LE(rpe_rot, 1.0);
    EXPECT_EQ(num(js, "false_dynamic_objects"), 0);

    // The planar model on the same rawlog: the violation is reported.
    const auto p = sh(kBin + "/dekf-slam --config " + kSrc + "/config/rgbd.ini --rawlog " + rawlog +
                      " --out " + d + "/planar");
    ASSERT_EQ(p.code, 0) << p.out;
    EXPECT_NE(p.out.find("does not move in a plane"), std::string::npos) << p.out;
    const std::string pj = readFile(d + "/planar/summary.json");
    EXPECT_NE(pj.find("\"violated\": true"), std::string::npos);
    std::printf("%s, planar: ATE %.4f m\n", sc.name, num(pj, "ate_rmse_m"));
    fs::remove_all(d);
}

INSTANTIATE_TEST_SUITE_P(Rooms, HandHeld,
                         // VGA, as the shipped config's targets (issue 12). At the test room's
                         // own QVGA, seed 31 ends with ATE 3.9 cm: half the pixels give too
                         // few landmarks to hold the first lap's drift (docs/backend.md).
                         ::testing::Values(Scene{"test_room", "rgbd_test.ini", 31,
                                                 " --set camera.width_px=640"
                                                 " --set camera.height_px=480"},
                                           Scene{"demo_room", "rgbd_demo.ini", 32, ""}),
                         [](const auto& info) { return std::string(info.param.name); });
