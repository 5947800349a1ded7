// Issue 12 (random scenes, the RGB-D study): dekf-experiment with [experiment] kind = rgbd
// simulates one scene per seed and runs every policy on it; results.csv, report.md and
// report.json; same seeds give the same results; bad input fails naming the key.
#include "TestSupport.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <regex>
#include <sstream>
#include <string>
#include <vector>

namespace fs = std::filesystem;

namespace
{
const std::string kBin = DEKF_BIN_DIR;
const std::string kSrc = DEKF_SOURCE_DIR;
const std::string kStudy = kSrc + "/test/apps/rgbd_study_test.ini";

using dekf::test::csvTable;
using dekf::test::readFile;
using dekf::test::sh;

std::string dir(const std::string& name)
{
    const std::string d =
        kBin + "/../test_out/apps_rgbd_study/" + name + "_" + std::to_string(getpid());
    fs::remove_all(d);
    fs::create_directories(d);
    return d;
}

/// results.csv without its timing columns (runtime_s, fps).
std::string untimed(const std::string& path)
{
    std::string out;
    for (const auto& r : csvTable(path))
    {
        for (const auto& [k, v] : r)
            if (k != "runtime_s" && k != "fps") out += k + "=" + v + ";";
        out += "\n";
    }
    return out;
}

/// The number after `"key": ` following the first occurrence of `after` in `json`.
double jsonNumber(const std::string& json, const std::string& after, const std::string& key)
{
    const auto a = json.find(after);
    if (a == std::string::npos) return std::nan("");
    std::smatch m;
    const std::string rest = json.substr(a);
    if (!std::regex_search(rest, m, std::regex("\"" + key + "\": (-?[0-9.eE+-]+|null)")))
        return std::nan("");
    return m[1] == "null" ? std::nan("") : std::stod(m[1]);
}

/// The two-seed study of test/apps/rgbd_study_test.ini.
struct StudyRun
{
    std::string out;
    dekf::test::ShResult r;
};
StudyRun study()
{
    StudyRun s;
    s.out = dir("a");
    s.r = sh(kBin + "/dekf-experiment --config " + kStudy + " --out " + s.out + " --quiet");
    return s;
}
}  // namespace

// One test: the second study is compared with the first (ctest runs each TEST in its own
// process).
TEST(RgbdStudy, TwoScenesTwoPoliciesGiveOneRowPerRunAReportAndTheSameResultsTwice)
{
    const auto s = study();
    ASSERT_EQ(s.r.code, 0) << s.r.out;
    const auto rows = csvTable(s.out + "/results.csv");
    ASSERT_EQ(rows.size(), 4u);
    const std::vector<std::pair<std::string, std::string>> order = {
        {"1", "dynamic"}, {"1", "gated"}, {"2", "dynamic"}, {"2", "gated"}};
    for (size_t i = 0; i < rows.size(); ++i)
    {
        const auto& r = rows[i];
        EXPECT_EQ(r.at("seed"), order[i].first);
        EXPECT_EQ(r.at("policy"), order[i].second);
        EXPECT_EQ(r.at("status"), "ok") << r.at("error");
        EXPECT_GT(std::stoi(r.at("frames")), 50);
        // The small scene: every run tracks to a few centimetres.
        EXPECT_LT(std::stod(r.at("ate_rmse_m")), 0.05);
        // Its three changes (two moves, one removal) are all counted per object.
        EXPECT_FALSE(r.at("outgoing_objects_expected").empty());
        // Each run is a normal dekf-slam folder with the per-object keys.
        const std::string run =
            s.out + "/runs/seed_" + r.at("seed") + "/" + r.at("policy") + "/summary.json";
        const std::string js = readFile(run);
        for (const char* k : {"\"outgoing_objects_expected\"", "\"ingoing_object_precision\"",
                              "\"false_dynamic_objects\"", "\"outgoing_recall\""})
            EXPECT_NE(js.find(k), std::string::npos) << run << " " << k;
        EXPECT_EQ(jsonNumber(js, "{", "false_dynamic_objects"),
                  std::stod(r.at("false_dynamic_objects")));
    }
    // The scene's ground truth stays, its rawlog and label images go (keep_rawlogs = false).
    EXPECT_TRUE(fs::exists(s.out + "/scenes/seed_1/scene.gt_moves.csv"));
    EXPECT_TRUE(fs::exists(s.out + "/scenes/seed_2/scene.gt_scene.ini"));
    EXPECT_FALSE(fs::exists(s.out + "/scenes/seed_1/scene.rawlog"));
    EXPECT_FALSE(fs::exists(s.out + "/scenes/seed_1/scene_gt_labels"));

    // report.json: one object (balanced braces), every policy, the paired difference.
    const std::string js = readFile(s.out + "/report.json");
    int depth = 0, min_depth = 1;
    for (size_t i = 0; i < js.size(); ++i)
    {
        depth += js[i] == '{' ? 1 : js[i] == '}' ? -1 : 0;
        if (i > 0 && i + 2 < js.size()) min_depth = std::min(min_depth, depth);
    }
    EXPECT_EQ(depth, 0);
    EXPECT_GE(min_depth, 1);
    EXPECT_EQ(jsonNumber(js, "{", "runs"), 4);
    EXPECT_EQ(jsonNumber(js, "{", "failed_runs"), 0);
    for (const char* p : {"\"dynamic\": {", "\"gated\": {"})
    {
        EXPECT_NE(js.find(p), std::string::npos) << p;
        EXPECT_EQ(jsonNumber(js, p, "runs"), 2) << p;
        // Mean ATE of the policy = mean of its two rows.
        double sum = 0;
        for (const auto& r : rows)
            if ("\"" + r.at("policy") + "\": {" == p) sum += std::stod(r.at("ate_rmse_m"));
        EXPECT_NEAR(jsonNumber(js, p, "mean"), sum / 2, 1e-5) << p;  // ate_rmse_m comes first
    }
    EXPECT_NE(js.find("\"dynamic_minus_gated\""), std::string::npos);
    // The dynamic landmarks' NEES by run (issue 14): the runs with updates, each run's mean.
    {
        double sum = 0;
        int n = 0;
        for (const auto& r : rows)
            if (r.at("policy") == "dynamic" && std::stoi(r.at("dynamic_updates")) > 0)
                sum += std::stod(r.at("dynamic_update_nees_mean")), ++n;
        const std::string key = "\"dynamic_landmark_nees_per_update_by_run\"";
        ASSERT_NE(js.find(key), std::string::npos);
        EXPECT_LT(js.find("\"dynamic\": {"), js.find(key));  // the first is dynamic's
        EXPECT_EQ(jsonNumber(js, key, "n"), n);
        if (n)
        {
            EXPECT_NEAR(jsonNumber(js, key, "mean"), sum / n, 1e-5);
        }
    }
    // gated has no change detection: no events at all.
    for (const auto& r : rows)
        if (r.at("policy") == "gated")
        {
            EXPECT_EQ(r.at("outgoing_correct"), "0");
            EXPECT_EQ(r.at("outgoing_wrong"), "0");
            EXPECT_EQ(r.at("ingoing_correct"), "0");
            EXPECT_EQ(r.at("ingoing_wrong"), "0");
            EXPECT_EQ(r.at("false_dynamic_objects"), "0");
        }
    // Measured on these two seeds (3 frames/s): dynamic contaminates the static map less than
    // gated on each scene, by 2.6e-4 and 2.9e-4 (of 4e-3); the tolerance is below that margin.
    for (const char* seed : {"1", "2"})
    {
        double dyn = NAN, gat = NAN;
        for (const auto& r : rows)
            if (r.at("seed") == seed)
                (r.at("policy") == "dynamic" ? dyn : gat) = std::stod(r.at("map_contamination"));
        EXPECT_LE(dyn, gat + 1e-4) << "seed " << seed;
    }
    const std::string md = readFile(s.out + "/report.md");
    for (const char* h :
         {"## Change detection per object", "## Change detection per event", "## dynamic vs gated",
          "| dynamic | 2 |", "| gated | 2 |", "## Consistency", "## `dynamic` against each policy"})
        EXPECT_NE(md.find(h), std::string::npos) << h;
    // Issue 14: every run has its robot NEES; the paired comparison is in the report.
    for (const auto& r : rows)
    {
        ASSERT_TRUE(r.count("nees_mean"));
        EXPECT_GT(std::stod(r.at("nees_mean")), 0.0) << "seed " << r.at("seed");
    }
    EXPECT_NE(js.find("\"other_minus_dynamic\""), std::string::npos);
    EXPECT_NE(js.find("\"robot_nees\""), std::string::npos);

    // Same seeds again, jobs = 1 this time: the parallel order must not change any figure.
    const std::string b = dir("b");
    const auto r = sh(kBin + "/dekf-experiment --config " + kStudy + " --out " + b +
                      " --set experiment.jobs=1 --quiet");
    ASSERT_EQ(r.code, 0) << r.out;
    EXPECT_EQ(untimed(s.out + "/results.csv"), untimed(b + "/results.csv"));
}

TEST(RgbdStudy, BadInputFailsNamingFileKeyAndValue)
{
    const std::string d = dir("bad");
    auto run = [&](const std::string& sets)
    { return sh(kBin + "/dekf-experiment --config " + kStudy + " --out " + d + " " + sets); };
    auto expectError = [&](const std::string& sets, const std::vector<std::string>& words)
    {
        const auto r = run(sets);
        EXPECT_NE(r.code, 0) << sets;
        for (const auto& w : words)
            EXPECT_NE(r.out.find(w), std::string::npos) << sets << "\n" << r.out;
    };
    expectError("--set experiment.sedes=3", {"sedes", "seeds"});  // did-you-mean
    expectError("--set experiment.policies=dynamic,fancy", {"policies", "fancy"});
    expectError("--set experiment.scene=nowhere.ini", {"scene", "nowhere.ini", "not found"});
    expectError("--set experiment.kind=rgb", {"kind", "rgb"});
    expectError("--set backend.no_such_key=1", {"no_such_key"});
    expectError("--set backend.policy=gated", {"policy", "policies"});
    EXPECT_FALSE(fs::exists(d + "/results.csv"));  // nothing ran
}

TEST(RgbdStudy, AFailingSceneIsReportedAndTheExitCodeIsNonZero)
{
    // A scene the simulator rejects for every seed (checked when each scene is simulated: the
    // scene config may generate its scene from the seed): each row says why, the report
    // counts it.
    const std::string d = dir("fail");
    const auto r =
        sh(kBin + "/dekf-experiment --config " + kStudy + " --out " + d +
           " --set scene_overrides.camera.no_such_key=1 --set experiment.seeds=1 --quiet");
    EXPECT_NE(r.code, 0);
    EXPECT_NE(r.out.find("runs failed"), std::string::npos) << r.out;
    const auto rows = csvTable(d + "/results.csv");
    ASSERT_EQ(rows.size(), 2u);
    for (const auto& row : rows)
    {
        EXPECT_EQ(row.at("status"), "error");
        for (const char* w : {"rgbd_test.ini", "[camera] no_such_key"})
            EXPECT_NE(row.at("error").find(w), std::string::npos) << row.at("error");
    }
    EXPECT_EQ(jsonNumber(readFile(d + "/report.json"), "{", "failed_runs"), 2);
    EXPECT_NE(readFile(d + "/report.md").find("## Failed runs"), std::string::npos);
}

// Issue 15, item 4: SIGINT during the RGB-D study. The run in hand stops, no other starts; every
// run is a row, those not finished with status not_run (not counted as failed), the report says
// the study is partial, and the exit status is 130. Run again with --resume, the study does only
// what is left.
TEST(RgbdStudy, InterruptWritesTheFinishedRunsAndResumeRunsTheRest)
{
    const std::string d = dir("interrupt");
    const std::string cmd = kBin + "/dekf-experiment --config " + kStudy + " --out " + d +
                            " --set experiment.seeds=3 --set experiment.jobs=1 --quiet";
    // Interrupted while the second run (seed 1, gated) is under way.
    const std::string marker = d + "/runs/seed_1/gated/config_effective.ini";
    const std::string script = "( " + cmd + " ) > /dev/null 2>&1 & p=$!; for i in $(seq 60000); " +
                               "do [ -e " + marker + " ] && break; sleep 0.005; done; " +
                               "sleep 0.5; kill -INT $p; wait $p; exit $?";
    EXPECT_EQ(sh("bash -c '" + script + "'").code, 130);
    const auto rows = csvTable(d + "/results.csv");
    ASSERT_EQ(rows.size(), 6u);
    EXPECT_EQ(rows[0].at("status"), "ok") << rows[0].at("error");
    EXPECT_GT(std::stoi(rows[0].at("frames")), 50);
    size_t not_run = 0;
    for (size_t i = 1; i < rows.size(); ++i)
    {
        SCOPED_TRACE(i);
        if (rows[i].at("status") == "ok") continue;  // finished before the signal came
        EXPECT_EQ(rows[i].at("status"), "not_run");
        EXPECT_NE(rows[i].at("error").find("SIGINT"), std::string::npos) << rows[i].at("error");
        ++not_run;
    }
    EXPECT_GE(not_run, 4u);  // seeds 2 and 3 never start
    const std::string js = readFile(d + "/report.json");
    EXPECT_EQ(jsonNumber(js, "{", "failed_runs"), 0);
    EXPECT_EQ(jsonNumber(js, "{", "not_run_runs"), static_cast<double>(not_run));
    EXPECT_NE(js.find("\"interrupted\": true"), std::string::npos) << js;
    EXPECT_NE(readFile(d + "/report.md").find("**Partial study: interrupted by SIGINT"),
              std::string::npos);
    EXPECT_FALSE(fs::exists(d + "/scenes/seed_3"));  // no scene is simulated after the signal

    // Run again with --resume: the finished run is read back (its row the same, bit for bit,
    // timings included), the others are run; nothing is left not_run.
    const auto before = csvTable(d + "/results.csv");
    auto r = sh(cmd + " --resume");
    ASSERT_EQ(r.code, 0) << r.out;
    const auto after = csvTable(d + "/results.csv");
    ASSERT_EQ(after.size(), 6u);
    EXPECT_EQ(after[0], before[0]);
    for (const auto& row : after) EXPECT_EQ(row.at("status"), "ok") << row.at("error");
    EXPECT_EQ(jsonNumber(readFile(d + "/report.json"), "{", "resumed_runs"),
              static_cast<double>(6 - not_run));
    EXPECT_NE(readFile(d + "/report.md").find("resumed: done by an earlier run"),
              std::string::npos);
    // All done: a second resume runs nothing and gives the same table.
    r = sh(cmd + " --resume");
    ASSERT_EQ(r.code, 0) << r.out;
    EXPECT_EQ(csvTable(d + "/results.csv"), after);
    EXPECT_EQ(jsonNumber(readFile(d + "/report.json"), "{", "resumed_runs"), 6);

    // The dynamic landmarks' NEES by run (issue 14), from figures set in the finished runs'
    // study_row files and read back by a resume: seed 1 has 4 updates of NEES sum 8, all on a
    // changed object; seed 2 has 10 of sum 50, 2 of them (sum 2) on a changed object; seed 3
    // none. By run: (2 + 5) / 2; on changed objects (2 + 1) / 2; elsewhere 48 / 8 alone.
    auto setFigures = [&](int seed, int updates, double sum, int on_changed, double sum_changed)
    {
        const std::string f = d + "/runs/seed_" + std::to_string(seed) + "/dynamic/study_row";
        std::istringstream in(readFile(f));
        std::ostringstream out;
        for (std::string line; std::getline(in, line);)
        {
            const std::string name = line.substr(0, line.find(' '));
            if (name == "dynamic_updates") line = name + " " + std::to_string(updates);
            if (name == "dynamic_update_nees_sum") line = name + " " + std::to_string(sum);
            if (name == "dynamic_updates_on_changed")
                line = name + " " + std::to_string(on_changed);
            if (name == "dynamic_update_nees_on_changed_sum")
                line = name + " " + std::to_string(sum_changed);
            out << line << "\n";
        }
        std::ofstream(f) << out.str();
    };
    setFigures(1, 4, 8, 4, 8);
    setFigures(2, 10, 50, 2, 2);
    setFigures(3, 0, 0, 0, 0);
    r = sh(cmd + " --resume");
    ASSERT_EQ(r.code, 0) << r.out;
    {
        const std::string rj = readFile(d + "/report.json");
        EXPECT_EQ(jsonNumber(rj, "{", "resumed_runs"), 6);
        const std::string all = "\"dynamic_landmark_nees_per_update_by_run\"",
                          changed =
                              "\"dynamic_landmark_nees_per_update_by_run_on_changed_objects\"",
                          elsewhere = "\"dynamic_landmark_nees_per_update_by_run_elsewhere\"";
        EXPECT_EQ(jsonNumber(rj, all, "n"), 2);
        EXPECT_DOUBLE_EQ(jsonNumber(rj, all, "mean"), 3.5);
        EXPECT_EQ(jsonNumber(rj, changed, "n"), 2);
        EXPECT_DOUBLE_EQ(jsonNumber(rj, changed, "mean"), 1.5);
        EXPECT_EQ(jsonNumber(rj, elsewhere, "n"), 1);
        EXPECT_DOUBLE_EQ(jsonNumber(rj, elsewhere, "mean"), 6.0);
        // Pooled over the updates: 58 / 14.
        EXPECT_NEAR(jsonNumber(rj, "\"dynamic\": {", "dynamic_landmark_nees_per_update"),
                    58.0 / 14.0, 1e-9);
        const auto t = csvTable(d + "/results.csv");
        EXPECT_EQ(t[2].at("dynamic_updates_on_changed"), "2");
        EXPECT_EQ(std::stod(t[2].at("dynamic_update_nees_on_changed_mean")), 1.0);
        const std::string md = readFile(d + "/report.md");
        EXPECT_NE(md.find("| dynamic | 2 | 1.50 | "), std::string::npos) << md;
    }
    // Other parameters: nothing is resumed.
    r = sh(cmd + " --resume --set experiment.seeds=1 --set backend.dynamic_rejoin_observations=3");
    ASSERT_EQ(r.code, 0) << r.out;
    EXPECT_EQ(jsonNumber(readFile(d + "/report.json"), "{", "resumed_runs"), 0);
    // The 2-D study has no --resume.
    r = sh(kBin + "/dekf-experiment --config " + kSrc + "/config/paper.ini --out " + d +
           "/paper --resume");
    EXPECT_EQ(r.code, 1);
    EXPECT_NE(r.out.find("--resume is for the RGB-D study"), std::string::npos) << r.out;
}
