// Issue 5: the RGB-D pipeline end to end on the default demo scene (config/sim/rgbd_demo.ini)
// and on the real MRPT rawlog: accuracy, change detection, map contamination, and that every
// output is readable by its own ecosystem's tools.
#include "TestSupport.h"

#include <dekf/core/Trajectory.h>
#include <gtest/gtest.h>
#include <octomap/ColorOcTree.h>
#include <octomap/OcTree.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <sstream>
#include <string>

namespace fs = std::filesystem;

namespace
{
const std::string kBin = DEKF_BIN_DIR;
const std::string kSrc = DEKF_SOURCE_DIR;
const std::string kShared = DEKF_SHARED_DATA_DIR;

using dekf::test::readFile;
using dekf::test::sh;

/// A number of summary.json; NaN when absent or not a number.
constexpr auto& num = dekf::test::summaryNumber;

std::string tempDir(const std::string& name)
{
    const std::string d = std::string(DEKF_BIN_DIR) + "/../test_out/pipeline/" + name + "_" +
                          std::to_string(getpid());
    fs::remove_all(d);
    fs::create_directories(d);
    return d;
}

/// dekf-simulate of a config under config/sim/ into `rawlog`.
dekf::test::ShResult simulate(const std::string& sim_ini, const std::string& rawlog, int seed)
{
    return sh(kBin + "/dekf-simulate --config " + kSrc + "/config/sim/" + sim_ini + " --out " +
              rawlog + " --seed " + std::to_string(seed) + " --quiet");
}

/// dekf-slam with config/rgbd.ini (and `extra` options) over `rawlog` into `out`.
dekf::test::ShResult slam(const std::string& rawlog, const std::string& out,
                          const std::string& extra = "")
{
    return sh(kBin + "/dekf-slam --config " + kSrc + "/config/rgbd.ini --rawlog " + rawlog +
              " --out " + out + extra + " --quiet");
}

/// Figures of one run, read from its summary.json.
struct Figures
{
    double ate = 0, landmark = 0, contamination = 0, in_p = 0, in_r = 0, out_p = 0, out_r = 0,
           fps = 0;
    size_t landmarks_evaluated = 0, map_points = 0, in_expected = 0, out_expected = 0, in_wrong = 0,
           out_wrong = 0;
};

Figures readFigures(const std::string& out)
{
    const std::string js = readFile(out + "/summary.json");
    Figures f;
    f.ate = num(js, "ate_rmse_m");
    f.landmark = num(js, "landmark_error_mean_m");
    f.contamination = num(js, "map_contamination");
    f.in_p = num(js, "ingoing_precision");
    f.in_r = num(js, "ingoing_recall");
    f.out_p = num(js, "outgoing_precision");
    f.out_r = num(js, "outgoing_recall");
    f.fps = num(js, "fps");
    f.landmarks_evaluated = static_cast<size_t>(num(js, "landmarks_evaluated"));
    f.map_points = static_cast<size_t>(num(js, "map_points"));
    f.in_expected = static_cast<size_t>(num(js, "ingoing_expected"));
    f.out_expected = static_cast<size_t>(num(js, "outgoing_expected"));
    f.in_wrong = static_cast<size_t>(num(js, "ingoing_wrong"));
    f.out_wrong = static_cast<size_t>(num(js, "outgoing_wrong"));
    return f;
}

class DemoScene : public ::testing::TestWithParam<int>
{
};

// The targets, per seed, for the proposed method, against the baselines on the same
// scene: `gated` (EKF SLAM as practitioners run it: the same association and chi-square gate,
// no landmark state analysis) and `naive` (no gate, the paper's 2-D "traditional EKF SLAM").
TEST_P(DemoScene, DynamicMeetsTargetsAgainstBaselines)
{
    const int seed = GetParam();
    const std::string d = tempDir("demo_seed" + std::to_string(seed));
    const std::string rawlog = d + "/room.rawlog";
    auto r = simulate("rgbd_demo.ini", rawlog, seed);
    ASSERT_EQ(r.code, 0) << r.out;

    std::map<std::string, Figures> fig;
    for (const std::string policy : {"dynamic", "gated", "naive"})
    {
        r = slam(rawlog, d + "/" + policy, " --set backend.policy=" + policy);
        ASSERT_EQ(r.code, 0) << policy << ": " << r.out;
        fig[policy] = readFigures(d + "/" + policy);
    }
    const Figures& dy = fig["dynamic"];
    const Figures& gt = fig["gated"];
    const Figures& nv = fig["naive"];
    std::printf(
        "seed %d        ATE [m]  landmark [m]  contamination  in P/R       out P/R      fps\n"
        "  dynamic  %8.4f  %12.4f  %13.4f  %.2f/%.2f  %.2f/%.2f  %5.1f\n"
        "  gated    %8.4f  %12.4f  %13.4f  %.2f/%.2f  %.2f/%.2f  %5.1f\n"
        "  naive    %8.4f  %12.4f  %13.4f  %.2f/%.2f  %.2f/%.2f  %5.1f\n",
        seed, dy.ate, dy.landmark, dy.contamination, dy.in_p, dy.in_r, dy.out_p, dy.out_r, dy.fps,
        gt.ate, gt.landmark, gt.contamination, gt.in_p, gt.in_r, gt.out_p, gt.out_r, gt.fps, nv.ate,
        nv.landmark, nv.contamination, nv.in_p, nv.in_r, nv.out_p, nv.out_r, nv.fps);

    // The targets. The crate is carried to a place where the robot sees its mapped side
    // again, so ingoing is expected (the evaluation counts a move as expected only when its
    // landmarks are re-observable): recall cannot pass vacuously. At most one wrong ingoing
    // event per run and two wrong outgoing ones. On seed 2 two shelf landmarks on board edges
    // are declared outgoing and restored at their old places 4 and 18 frames later: one at
    // 0.74 m (issue 11), and one 4.5 cm up, no longer taken for floor since the floor test
    // follows the landmark's height gate (issue 12; docs/backend.md).
    EXPECT_LE(dy.ate, 0.05);
    EXPECT_LE(dy.landmark, 0.05);
    EXPECT_GE(dy.landmarks_evaluated, 50u);
    EXPECT_GE(dy.out_expected, 1u);
    EXPECT_GE(dy.out_r, 0.9);
    EXPECT_LE(dy.out_wrong, 2u);
    EXPECT_GE(dy.in_expected, 1u);
    EXPECT_GE(dy.in_r, 0.9);
    EXPECT_LE(dy.in_wrong, 1u);
    EXPECT_GT(dy.map_points, 10000u);
    EXPECT_LE(dy.contamination, 0.01);
    // gated: the same pose (change detection does not cost accuracy), but its moved landmarks
    // stay where they were: a larger landmark error. Its static map is kept clean by the
    // mapping stage's own geometric change detection (measured: within 15 % of dynamic's).
    EXPECT_LE(dy.ate, 1.2 * gt.ate + 0.001);
    EXPECT_LT(dy.landmark, 0.5 * gt.landmark);
    EXPECT_LE(gt.contamination, 0.01);
    // naive has no gate: the moved objects' landmarks pull the robot off (ATE > 1 m).
    EXPECT_GT(nv.ate, 20 * dy.ate);
    fs::remove_all(d);
}

INSTANTIATE_TEST_SUITE_P(Seeds, DemoScene, ::testing::Values(1, 2, 3));

// The larger room of issue 4 (config/sim/rgbd_room.ini, 7 m x 6 m, 648 VGA frames): the map
// must keep growing where the robot goes under the 400-landmark bound (before the need-driven
// creation and eviction of docs/backend.md it filled in 2 s and the run drifted to 0.41 m ATE).
// Its two moves put the objects where the sides the robot mapped are not seen again, so no
// ingoing is expected there (printed; the demo scene asserts ingoing).
class RoomScene : public ::testing::TestWithParam<int>
{
};

TEST_P(RoomScene, LargerRoomStaysAccurate)
{
    const int seed = GetParam();
    const std::string d = tempDir("room_seed" + std::to_string(seed));
    const std::string rawlog = d + "/room.rawlog";
    auto r = simulate("rgbd_room.ini", rawlog, seed);
    ASSERT_EQ(r.code, 0) << r.out;
    r = slam(rawlog, d + "/dynamic");
    ASSERT_EQ(r.code, 0) << r.out;
    const Figures f = readFigures(d + "/dynamic");
    std::printf(
        "room seed %d: ATE %.4f m, landmark %.4f m, contamination %.4f, in P/R %.2f/%.2f, "
        "out P/R %.2f/%.2f, %zu landmarks evaluated\n",
        seed, f.ate, f.landmark, f.contamination, f.in_p, f.in_r, f.out_p, f.out_r,
        f.landmarks_evaluated);
    EXPECT_LE(f.ate, 0.05);
    EXPECT_LE(f.landmark, 0.05);
    EXPECT_GE(f.landmarks_evaluated, 200u);
    // Outgoing precision per event: 13 events on seed 2, where observation_decorrelation_m
    // (issue 14, chosen on the random-scene tuning block) turns 12 right / 1 wrong into 11 / 2
    // (0.85); on the reporting block the same key raised it (98 / 17 to 98 / 13, seeds
    // 1000-1008). At most two wrong of 13.
    EXPECT_GE(f.out_p, 0.84);
    EXPECT_LE(f.contamination, 0.01);
    // All three changes found, the removed 3 cm wall panel too: its place shows the wall at the
    // same depth (no depth evidence), only the appearance test at its pixels tells.
    EXPECT_GE(f.out_expected, 3u);
    EXPECT_GE(f.out_r, 0.9);
    const std::string steps = readFile(d + "/dynamic/steps.csv");
    EXPECT_EQ(steps.rfind("step,time,x,y,theta_deg,", 0), 0u);
    fs::remove_all(d);
}

INSTANTIATE_TEST_SUITE_P(Seeds, RoomScene, ::testing::Values(1, 2, 3));

// Each output file read by its own ecosystem's tools: .bt and .ot by liboctomap, PNG by
// OpenCV, TUM by the project's evaluator; the PCD is read by PCL in test/mapping.
TEST(Outputs, ReadableByTheirTools)
{
    const std::string d = tempDir("outputs");
    const std::string rawlog = d + "/room.rawlog";
    auto r = simulate("rgbd_test.ini", rawlog, 7);
    ASSERT_EQ(r.code, 0) << r.out;
    const std::string out = d + "/out";
    // Not --quiet: issue 11, the terminal shows our summary, neither the parameters (only with
    // --verbose) nor OctoMap's "Writing N nodes to output stream".
    r = sh(kBin + "/dekf-slam --config " + kSrc + "/config/rgbd.ini --rawlog " + rawlog +
           " --out " + out);
    ASSERT_EQ(r.code, 0) << r.out;
    EXPECT_NE(r.out.find("dekf-slam: "), std::string::npos) << r.out;
    EXPECT_EQ(r.out.find("Writing"), std::string::npos) << r.out;
    EXPECT_EQ(r.out.find("parameters in effect"), std::string::npos) << r.out;
    for (const char* f : {"map_static.pcd", "map_static.ply", "map_static.bt", "map_static.ot",
                          "trajectory.tum", "trajectory_camera.tum", "landmarks.csv", "events.csv",
                          "steps.csv", "summary.json", "render_topdown.png", "render_3d.png"})
        EXPECT_TRUE(fs::exists(out + "/" + f)) << f;

    // Issue 11: the camera trajectory against the simulator's gt_camera.tum, TUM metrics.
    const auto cam = dekf::core::readTum(out + "/trajectory_camera.tum");
    const auto gt_cam = dekf::core::readTum(d + "/room.gt_camera.tum");
    EXPECT_EQ(cam.size(), gt_cam.size());
    const std::string js = readFile(out + "/summary.json");
    EXPECT_EQ(num(js, "camera_pairs"), static_cast<double>(gt_cam.size()));
    EXPECT_LT(num(js, "camera_ate_rmse_m"), 0.05);
    EXPECT_LT(num(js, "camera_rpe_trans_m_per_s"), 0.05);
    EXPECT_LT(num(js, "camera_rpe_rot_deg_per_s"), 1.0);
    EXPECT_GT(num(js, "camera_rpe_windows"), 100.0);

    // --quiet: not even the stages' routine INFO lines (the static map's summary).
    r = slam(rawlog, d + "/out_quiet");
    ASSERT_EQ(r.code, 0) << r.out;
    EXPECT_EQ(r.out, "");

    octomap::OcTree tree(0.1);
    ASSERT_TRUE(tree.readBinary(out + "/map_static.bt"));
    EXPECT_GT(tree.getNumLeafNodes(), 1000u);
    std::unique_ptr<octomap::AbstractOcTree> ot(
        octomap::AbstractOcTree::read(out + "/map_static.ot"));
    ASSERT_TRUE(ot);
    EXPECT_EQ(ot->getTreeType(), "ColorOcTree");

    for (const char* png : {"render_topdown.png", "render_3d.png"})
    {
        const cv::Mat img = cv::imread(out + "/" + png, cv::IMREAD_COLOR);
        ASSERT_FALSE(img.empty()) << png;
        EXPECT_GE(img.cols, 64) << png;
    }
    const auto traj = dekf::core::readTum(out + "/trajectory.tum");
    const auto gt = dekf::core::readTum(d + "/room.gt.tum");
    EXPECT_EQ(traj.size(), gt.size());
    fs::remove_all(d);
}

/// One entry of summary.json's stage_budgets: {"budget_ms", "measured_ms", "within"}.
struct BudgetEntry
{
    double budget = std::nan(""), measured = std::nan("");
    bool found = false, within = false;
};

BudgetEntry budgetEntry(const std::string& js, const std::string& name)
{
    BudgetEntry e;
    const auto sb = js.find("\"stage_budgets\": {");
    if (sb == std::string::npos) return e;
    const auto p = js.find("\"" + name + "\": {", sb);
    if (p == std::string::npos) return e;
    const std::string obj = js.substr(p, js.find('}', p) - p + 1);
    e.found = true;
    e.budget = num(obj, "budget_ms");
    e.measured = num(obj, "measured_ms");
    e.within = obj.find("\"within\": true") != std::string::npos;
    return e;
}

// Issue 16: each stage's time per frame against its [budget] key, the worker's per keyframe, in
// summary.json and on the terminal; the mapping's own counters and every stage's sub-stages.
TEST(Outputs, StageTimesAgainstTheirBudgets)
{
    const std::string d = tempDir("budgets");
    const std::string rawlog = d + "/room.rawlog";
    auto r = simulate("rgbd_test.ini", rawlog, 7);
    ASSERT_EQ(r.code, 0) << r.out;
    const std::string out = d + "/out";
    // One budget nobody meets, one everybody meets, the rest as shipped.
    r = sh(kBin + "/dekf-slam --config " + kSrc + "/config/rgbd.ini --rawlog " + rawlog +
           " --out " + out + " --set budget.features_ms=0.000001 --set budget.filter_ms=100000");
    ASSERT_EQ(r.code, 0) << r.out;
    EXPECT_NE(r.out.find("over budget"), std::string::npos) << r.out;
    EXPECT_NE(r.out.find("features "), std::string::npos) << r.out;
    EXPECT_EQ(r.out.find("filter "), std::string::npos) << r.out;
    const std::string js = readFile(out + "/summary.json");
    const double frames = num(js, "frames");
    ASSERT_GT(frames, 10.0);

    const BudgetEntry f = budgetEntry(js, "features_ms");
    ASSERT_TRUE(f.found) << js;
    EXPECT_EQ(f.budget, 0.000001);
    EXPECT_FALSE(f.within);
    EXPECT_NEAR(f.measured, 1e3 * num(js, "features_s") / frames, 1e-6 * f.measured);
    const BudgetEntry k = budgetEntry(js, "filter_ms");
    ASSERT_TRUE(k.found);
    EXPECT_EQ(k.budget, 100000.0);
    EXPECT_TRUE(k.within);
    EXPECT_NEAR(k.measured, 1e3 * num(js, "filter_s") / frames, 1e-6 * k.measured + 1e-9);
    for (const char* name : {"frame_ms", "ingest_ms", "visual_odometry_ms", "association_ms",
                             "mapping_ms", "mapping_worker_ms_per_keyframe"})
    {
        const BudgetEntry e = budgetEntry(js, name);
        ASSERT_TRUE(e.found) << name;
        EXPECT_GT(e.budget, 0.0) << name;
        EXPECT_GE(e.measured, 0.0) << name;
        EXPECT_EQ(e.within, e.measured <= e.budget) << name;
    }
    // The worker's time is per keyframe: the mapping's own count divides it.
    const double keyframes = num(js, "keyframes");
    ASSERT_GE(keyframes, 1.0);
    EXPECT_LE(keyframes, frames);
    EXPECT_NEAR(budgetEntry(js, "mapping_worker_ms_per_keyframe").measured,
                1e3 * num(js, "mapping_worker_s") / keyframes, 1e-6);
    for (const char* key : {"\"frontend_stage_times\"", "\"backend_stage_times\"",
                            "\"mapping_stage_times\"", "\"map_octomap_s\""})
        EXPECT_NE(js.find(key), std::string::npos) << key;

    // Bad budgets are named, with the file, the section and the key.
    r = slam(rawlog, d + "/bad", " --set budget.filter_ms=-1");
    EXPECT_NE(r.code, 0);
    EXPECT_NE(r.out.find("filter_ms"), std::string::npos) << r.out;
    EXPECT_NE(r.out.find("budget"), std::string::npos) << r.out;
    r = slam(rawlog, d + "/bad2", " --set budget.filter_mss=3");
    EXPECT_NE(r.code, 0);
    EXPECT_NE(r.out.find("filter_mss"), std::string::npos) << r.out;
    fs::remove_all(d);
}

// The real Kinect-class frame of MRPT's test data: runs, yields features and map points.
TEST(RealRawlog, TestsRgbdRuns)
{
    const std::string path = kShared + "/mrpt/tests_rgbd.rawlog";
    if (!fs::exists(path)) GTEST_SKIP() << "no " << path;
    const std::string d = tempDir("real");
    const auto r = slam(path, d);
    ASSERT_EQ(r.code, 0) << r.out;
    const std::string js = readFile(d + "/summary.json");
    EXPECT_EQ(num(js, "frames"), 1.0);
    EXPECT_GT(num(js, "landmarks_static"), 10.0);
    EXPECT_GT(num(js, "map_points"), 1000.0);
    fs::remove_all(d);
}

}  // namespace
