// Issue 2: the apps' command lines, configuration checks, bad input and MRPT interoperability.
#include "TestSupport.h"

#include <dekf/core/Config.h>
#include <dekf/core/GroundTruth.h>
#include <dekf/core/Trajectory.h>
#include <gtest/gtest.h>
#include <mrpt/io/CFileGZOutputStream.h>
#include <mrpt/obs/CActionCollection.h>
#include <mrpt/obs/CActionRobotMovement2D.h>
#include <mrpt/obs/CObservationBearingRange.h>
#include <mrpt/obs/CSensoryFrame.h>
#include <mrpt/serialization/CArchive.h>
#include <unistd.h>

#include <cmath>
#include <functional>
#include <limits>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>

namespace fs = std::filesystem;
using namespace dekf;

namespace
{
const std::string kBin = DEKF_BIN_DIR;
const std::string kSrc = DEKF_SOURCE_DIR;
const std::string kOut = std::string(DEKF_BIN_DIR) + "/../test_out/apps";

using dekf::test::readFile;
using dekf::test::sh;

std::string dir(const std::string& name)
{
    const std::string d = kOut + "/" + name;
    fs::remove_all(d);
    fs::create_directories(d);
    return d;
}

/// A short paper-world rawlog (one loop, K = 0) for the CLI tests.
std::string smallRawlog()
{
    static std::string path;
    if (!path.empty()) return path;
    // One per test process: ctest runs the tests of this file in parallel processes.
    const std::string d = dir("small_" + std::to_string(::getpid()));
    path = d + "/small.rawlog";
    const auto r = sh(kBin + "/dekf-simulate --config " + kSrc + "/config/paper.ini --out " + path +
                      " --set vehicle.loops=1 --set moves.moved_count=0 --quiet");
    EXPECT_EQ(r.code, 0) << r.out;
    return path;
}
}  // namespace

TEST(DekfSlam, WritesTheDocumentedOutputs)
{
    const std::string out = dir("slam_outputs");
    const auto r = sh(kBin + "/dekf-slam --config " + kSrc + "/config/paper.ini --rawlog " +
                      smallRawlog() + " --out " + out + " --quiet");
    ASSERT_EQ(r.code, 0) << r.out;
    for (const char* f :
         {"trajectory.tum", "landmarks.csv", "events.csv", "summary.json", "config_effective.ini"})
        EXPECT_TRUE(fs::exists(out + "/" + f)) << f;
    const auto traj = core::readTum(out + "/trajectory.tum");
    const auto gt = core::readTum(core::stripExtension(smallRawlog()) + ".gt.tum");
    EXPECT_EQ(traj.size(), gt.size());
    const std::string lm = readFile(out + "/landmarks.csv");
    EXPECT_EQ(lm.rfind("id,x,y,z,class,state\n", 0), 0u);
    const std::string js = readFile(out + "/summary.json");
    for (const char* k : {"\"frames\"", "\"policy\"", "\"runtime_s\"", "\"robot_error_mean_m\"",
                          "\"landmark_error_mean_m\"", "\"ate_rmse_m\"", "\"nees_mean\"",
                          "\"ingoing_correct\"", "\"outgoing_wrong\"", "\"main_covariance_side\""})
        EXPECT_NE(js.find(k), std::string::npos) << k;
}

TEST(DekfSlam, SetOverridesAnyKey)
{
    const std::string out = dir("slam_set");
    const auto r = sh(kBin + "/dekf-slam --config " + kSrc + "/config/paper.ini --rawlog " +
                      smallRawlog() + " --out " + out + " --quiet --set backend.policy=naive");
    ASSERT_EQ(r.code, 0) << r.out;
    EXPECT_NE(readFile(out + "/summary.json").find("\"policy\": \"naive\""), std::string::npos);
    EXPECT_NE(readFile(out + "/config_effective.ini").find("policy = naive"), std::string::npos);
}

// Issue 11: the parameters in effect go to config_effective.ini, to the terminal only with
// --verbose; a misspelt --set key suggests the right one.
TEST(DekfSlam, ParametersPrintedOnlyWithVerbose)
{
    const std::string out = dir("slam_verbose");
    const std::string cmd = kBin + "/dekf-slam --config " + kSrc + "/config/paper.ini --rawlog " +
                            smallRawlog() + " --out " + out;
    const auto plain = sh(cmd);
    ASSERT_EQ(plain.code, 0) << plain.out;
    EXPECT_EQ(plain.out.find("parameters in effect"), std::string::npos) << plain.out;
    EXPECT_EQ(plain.out.find("gate_probability"), std::string::npos) << plain.out;
    EXPECT_NE(plain.out.find("dekf-slam: "), std::string::npos) << plain.out;
    EXPECT_NE(readFile(out + "/config_effective.ini").find("gate_probability = "),
              std::string::npos);
    const auto verbose = sh(cmd + " --verbose");
    ASSERT_EQ(verbose.code, 0) << verbose.out;
    EXPECT_NE(verbose.out.find("# dekf-slam parameters in effect\n[backend]"), std::string::npos)
        << verbose.out;
    EXPECT_NE(verbose.out.find("gate_probability = "), std::string::npos);
    EXPECT_EQ(sh(cmd + " --verbose --quiet").out, "");
    const auto typo = sh(cmd + " --quiet --set backend.gate_probabilty=0.99");
    EXPECT_EQ(typo.code, 1);
    EXPECT_NE(typo.out.find("unknown key [backend] gate_probabilty = '0.99' (did you mean "
                            "gate_probability?)"),
              std::string::npos)
        << typo.out;
}

TEST(DekfSlam, SameInputSameOutput)
{
    const std::string a = dir("det_a"), b = dir("det_b");
    for (const auto& o : {a, b})
        ASSERT_EQ(sh(kBin + "/dekf-slam --config " + kSrc + "/config/paper.ini --rawlog " +
                     smallRawlog() + " --out " + o + " --quiet")
                      .code,
                  0);
    for (const char* f : {"trajectory.tum", "landmarks.csv", "events.csv"})
        EXPECT_EQ(readFile(a + "/" + f), readFile(b + "/" + f)) << f;
}

// dekf-slam on a rawlog from dekf-simulate runs what dekf-experiment runs in memory for the
// same seed and K: same robot error and NEES to the digits results.csv prints. (Before session
// 23 the rawlog lost the simulator's odometry covariance, and the two disagreed: seed 7,
// 8.83 m against 6.43 m.)
TEST(DekfSimulate, SlamOnTheRawlogEqualsTheExperimentsRun)
{
    const std::string d = dir("sim_vs_experiment");
    const std::string cfg = kSrc + "/config/paper.ini";
    ASSERT_EQ(sh(kBin + "/dekf-simulate --config " + cfg + " --out " + d +
                 "/scene.rawlog --seed 7 --set moves.moved_count=2 --quiet")
                  .code,
              0);
    ASSERT_EQ(sh(kBin + "/dekf-slam --config " + cfg + " --rawlog " + d + "/scene.rawlog --out " +
                 d + "/slam --quiet")
                  .code,
              0);
    ASSERT_EQ(sh(kBin + "/dekf-experiment --config " + cfg + " --out " + d +
                 "/exp --set experiment.seeds=1 --set experiment.first_seed=7 --set "
                 "experiment.moved_counts=2 --set experiment.policies=dynamic --quiet")
                  .code,
              0);
    const std::string js = readFile(d + "/slam/summary.json");
    const auto rows = dekf::test::csvTable(d + "/exp/results.csv");
    ASSERT_EQ(rows.size(), 1u);
    for (const char* key : {"robot_error_mean_m", "nees_mean", "landmark_error_mean_m"})
    {
        ASSERT_EQ(rows[0].count(key), 1u) << key;
        EXPECT_NEAR(dekf::test::summaryNumber(js, key), std::stod(rows[0].at(key)), 1e-5) << key;
    }
}

TEST(DekfSimulate, SameSeedSameBytesOtherSeedOtherBytes)
{
    const std::string d = dir("sim_det");
    const std::string cfg = kSrc + "/config/paper.ini";
    for (const char* n : {"a", "b"})
        ASSERT_EQ(sh(kBin + "/dekf-simulate --config " + cfg + " --out " + d + "/" + n +
                     ".rawlog --seed 5 --set vehicle.loops=1 --set moves.moved_count=0 --quiet")
                      .code,
                  0);
    ASSERT_EQ(sh(kBin + "/dekf-simulate --config " + cfg + " --out " + d +
                 "/c.rawlog --seed 6 --set vehicle.loops=1 --set moves.moved_count=0 --quiet")
                  .code,
              0);
    EXPECT_EQ(readFile(d + "/a.rawlog"), readFile(d + "/b.rawlog"));
    EXPECT_EQ(readFile(d + "/a.gt.tum"), readFile(d + "/b.gt.tum"));
    EXPECT_NE(readFile(d + "/a.rawlog"), readFile(d + "/c.rawlog"));
}

TEST(DekfSimulate, MovesAreOutOfViewAndGroundTruthIsConsistent)
{
    const std::string d = dir("sim_moves");
    ASSERT_EQ(sh(kBin + "/dekf-simulate --config " + kSrc + "/config/paper.ini --out " + d +
                 "/m.rawlog --seed 3 --quiet")
                  .code,
              0);
    const auto gt = core::GroundTruth::loadBeside(d + "/m.rawlog");
    ASSERT_TRUE(gt);
    ASSERT_EQ(gt->moves.size(), 4u);
    for (const auto& m : gt->moves)
    {
        // The robot at the move time is farther than max range (30 m) from both places.
        const auto pairs = core::associateByTime({core::planarPose(m.t, 0, 0, 0)}, gt->robot, 0.2);
        ASSERT_EQ(pairs.size(), 1u);
        const auto& p = gt->robot[pairs[0].second].p;
        EXPECT_GT((m.from - p).norm(), 30.0);
        EXPECT_GT((m.to - p).norm(), 30.0);
        EXPECT_LT((gt->landmarks.at(m.id).at(m.t + 1) - m.to).norm(), 1e-6);
        EXPECT_LT((gt->landmarks.at(m.id).at(m.t - 1) - m.from).norm(), 1e-6);
    }
}

TEST(DekfSimulate, WebmapEmbeddedInConfigEqualsSharedFile)
{
    const std::string shared = std::string(DEKF_SHARED_DATA_DIR) + "/webmap/webmap.txt";
    if (!fs::exists(shared)) GTEST_SKIP() << "shared data absent: " << shared;
    const auto cfg = core::Config::fromFile(kSrc + "/config/paper.ini");
    const auto lm = cfg.getDoubleList("world", "landmarks", {});
    const auto wp = cfg.getDoubleList("world", "waypoints", {});
    std::ifstream f(shared);
    std::vector<double> flm, fwp, *cur = nullptr;
    for (std::string line; std::getline(f, line);)
    {
        std::istringstream in(line);
        std::string a;
        if (!(in >> a) || a[0] == '#') continue;
        if (a == "lm")
        {
            cur = &flm;
            continue;
        }
        if (a == "wp")
        {
            cur = &fwp;
            continue;
        }
        cur->push_back(std::stod(a));
        double y;
        in >> y;
        cur->push_back(y);
    }
    EXPECT_EQ(lm, flm);
    EXPECT_EQ(wp, fwp);
}

TEST(Config, EveryShippedIniLoads)
{
    // Every INI in config/ is accepted by the apps that read it (unknown keys would fail).
    int n = 0;
    for (const auto& e : fs::recursive_directory_iterator(kSrc + "/config"))
    {
        if (e.path().extension() != ".ini") continue;
        ++n;
        const std::string p = e.path().string();
        const auto cfg = core::Config::fromFile(p);
        const std::string mode =
            cfg.hasKey("simulation", "mode") ? cfg.getString("simulation", "mode", "") : "";
        if (cfg.hasSection("pipeline") &&
            cfg.getString("pipeline", "frontend", "range_bearing") == "range_bearing")
        {
            const std::string out = dir("ini_" + e.path().stem().string());
            const auto r = sh(kBin + "/dekf-slam --config " + p + " --rawlog " + smallRawlog() +
                              " --out " + out + " --quiet");
            EXPECT_EQ(r.code, 0) << p << ": " << r.out;
        }
        if (mode == "landmarks2d")
        {
            const std::string out = dir("ini_sim_" + e.path().stem().string());
            const auto r = sh(kBin + "/dekf-simulate --config " + p + " --out " + out +
                              "/x.rawlog --set vehicle.loops=2 --quiet");
            EXPECT_EQ(r.code, 0) << p << ": " << r.out;
        }
    }
    EXPECT_GE(n, 2);
}

struct BadConfigCase
{
    std::string name, ini_patch, expect;
};

class DekfSlamBadConfig : public ::testing::TestWithParam<BadConfigCase>
{
};

TEST_P(DekfSlamBadConfig, FailsNamingFileSectionKeyAndValue)
{
    const auto& c = GetParam();
    const std::string d = dir("badcfg_" + c.name);
    const std::string ini = d + "/bad.ini";
    {
        std::ofstream f(ini);
        f << readFile(kSrc + "/config/range_bearing_2d.ini") << "\n" << c.ini_patch << "\n";
    }
    const auto r = sh(kBin + "/dekf-slam --config " + ini + " --rawlog " + smallRawlog() +
                      " --out " + d + "/out");
    EXPECT_NE(r.code, 0) << r.out;
    EXPECT_NE(r.out.find(c.expect), std::string::npos) << r.out;
    EXPECT_EQ(r.out.find("terminate called"), std::string::npos) << r.out;
}

INSTANTIATE_TEST_SUITE_P(
    Cases, DekfSlamBadConfig,
    ::testing::Values(
        BadConfigCase{"unknown_key", "[backend]\ngate_prob = 0.9",
                      "unknown key [backend] gate_prob = '0.9'"},
        BadConfigCase{"unknown_section", "[bakend]\npolicy = naive", "unknown section [bakend]"},
        BadConfigCase{"bad_number", "[backend]\ngate_probability = high",
                      "[backend] gate_probability = 'high': not a number"},
        BadConfigCase{"out_of_range", "[backend]\ngate_probability = 1.5",
                      "[backend] gate_probability = '1.5': violates"},
        BadConfigCase{"no_update", "[backend]\nupdate_iterations = 0",
                      "[backend] update_iterations = '0': violates update_iterations >= 1"},
        BadConfigCase{"no_anchor", "[backend]\nanchor_sigma_ratio = 0",
                      "[backend] anchor_sigma_ratio = '0': violates 0 < anchor_sigma_ratio <= 1"},
        BadConfigCase{"negative_quorum", "[backend]\nanchor_quorum = -1",
                      "[backend] anchor_quorum = '-1': violates anchor_quorum >= 0"},
        BadConfigCase{"bad_jacobians", "[backend]\njacobians = first_estimate",
                      "[backend] jacobians = 'first_estimate': not one of: current, "
                      "observability_constrained"},
        BadConfigCase{"oc_se3", "[backend]\npose = se3\njacobians = observability_constrained",
                      "[backend] jacobians = 'observability_constrained': "
                      "observability_constrained needs pose = planar"},
        BadConfigCase{"bad_bearing_test", "[backend]\ncore_bearing_test = maybe",
                      "[backend] core_bearing_test = 'maybe'"},
        BadConfigCase{"bad_choice", "[backend]\npolicy = smart",
                      "[backend] policy = 'smart': not one of: dynamic, as_new, ignore, naive"},
        BadConfigCase{"bad_bool", "[backend]\nrelative_consistency = maybe",
                      "relative_consistency = 'maybe': not a boolean"},
        BadConfigCase{"unknown_backend", "[pipeline]\nbackend = ukf",
                      "unknown backend implementation 'ukf' (registered: ekf"},
        BadConfigCase{"missing_plugin", "[pipeline]\nplugins = /nonexistent/libfoo.so",
                      "cannot load plugin library '/nonexistent/libfoo.so'"},
        BadConfigCase{"syntax", "[backend\npolicy = naive", "malformed section header"}),
    [](const auto& info) { return info.param.name; });

TEST(DekfSlam, BadCommandLineAndUnwritableOutput)
{
    auto r = sh(kBin + "/dekf-slam --config " + kSrc + "/config/paper.ini");
    EXPECT_NE(r.code, 0);
    EXPECT_NE(r.out.find("missing required option --rawlog"), std::string::npos) << r.out;
    r = sh(kBin + "/dekf-slam --config " + kSrc + "/config/paper.ini --rawlog " + smallRawlog() +
           " --out /proc/dekf_cannot_write --quiet");
    EXPECT_NE(r.code, 0);
    EXPECT_NE(r.out.find("/proc/dekf_cannot_write"), std::string::npos) << r.out;
    r = sh(kBin + "/dekf-slam --config " + kSrc +
           "/config/paper.ini --rawlog /nonexistent.rawlog --out " + dir("nofile") + " --quiet");
    EXPECT_NE(r.code, 0);
    EXPECT_NE(r.out.find("/nonexistent.rawlog"), std::string::npos) << r.out;
    r = sh(kBin + "/dekf-slam --bogus");
    EXPECT_NE(r.code, 0);
    EXPECT_NE(r.out.find("unknown option '--bogus'"), std::string::npos) << r.out;
    r = sh(kBin + "/dekf-slam --help");
    EXPECT_EQ(r.code, 0);
    EXPECT_NE(r.out.find("Usage: dekf-slam"), std::string::npos);
}

namespace
{
/// An uncompressed copy of smallRawlog() (MRPT reads plain and gz rawlogs) in `d`.
std::string plainCopy(const std::string& d)
{
    const std::string plain = d + "/plain.rawlog";
    EXPECT_EQ(std::system(("gzip -dc < " + smallRawlog() + " > " + plain).c_str()), 0);
    return plain;
}
}  // namespace

TEST(DekfSlam, TruncatedRawlogUnderStrictFailsNamingTheRecordAndKeepsOutputsValid)
{
    const std::string d = dir("truncated");
    const std::string bytes = readFile(plainCopy(d));
    ASSERT_GT(bytes.size(), 10000u);
    {
        std::ofstream f(d + "/cut.rawlog", std::ios::binary);
        f.write(bytes.data(), static_cast<std::streamsize>(bytes.size() / 2 + 7));
    }
    const std::string out = d + "/out";
    fs::create_directories(out);
    {
        std::ofstream f(out + "/summary.json");
        f << "{\"previous\": true}\n";
    }
    const auto r = sh(kBin + "/dekf-slam --config " + kSrc + "/config/paper.ini --rawlog " + d +
                      "/cut.rawlog --out " + out + " --quiet --strict");
    EXPECT_EQ(r.code, 1);
    EXPECT_NE(r.out.find("cut.rawlog record "), std::string::npos) << r.out;
    EXPECT_NE(r.out.find("truncated"), std::string::npos) << r.out;
    EXPECT_EQ(readFile(out + "/summary.json"), "{\"previous\": true}\n");  // untouched
    // The plain (uncut) copy runs.
    EXPECT_EQ(sh(kBin + "/dekf-slam --config " + kSrc + "/config/paper.ini --rawlog " + d +
                 "/plain.rawlog --out " + d + "/ok --quiet --strict")
                  .code,
              0);
}

// Issue 15, item 1: without --strict a cut recording keeps every frame before the cut.
TEST(DekfSlam, TruncatedRawlogKeepsTheFramesBeforeTheCutAndExitsWith3)
{
    const std::string d = dir("truncated_partial");
    const std::string plain = plainCopy(d);
    const std::string bytes = readFile(plain);
    // Cut 9 bytes into the sensory frame closest to the middle: the frames before are whole.
    const std::string sf =
        std::string(1, static_cast<char>(0x80 | 24)) + "mrpt::obs::CSensoryFrame";
    const size_t at = bytes.find(sf, bytes.size() / 2);
    ASSERT_NE(at, std::string::npos);
    {
        std::ofstream f(d + "/cut.rawlog", std::ios::binary);
        f.write(bytes.data(), static_cast<std::streamsize>(at + 9));
    }
    const auto whole = sh(kBin + "/dekf-slam --config " + kSrc + "/config/paper.ini --rawlog " +
                          plain + " --out " + d + "/whole --quiet");
    ASSERT_EQ(whole.code, 0) << whole.out;
    const std::string out = d + "/out";
    const auto r = sh(kBin + "/dekf-slam --config " + kSrc + "/config/paper.ini --rawlog " + d +
                      "/cut.rawlog --out " + out + " --quiet");
    EXPECT_EQ(r.code, 3) << r.out;
    // Said on the terminal, even under --quiet: file, record, byte offset, what.
    EXPECT_NE(r.out.find("cut.rawlog record "), std::string::npos) << r.out;
    EXPECT_NE(r.out.find("(byte " + std::to_string(at) + "): truncated"), std::string::npos)
        << r.out;
    EXPECT_NE(r.out.find("input_complete: false"), std::string::npos) << r.out;
    // Every output is there, for the frames before the cut (one pose per sensory frame), with
    // the estimate of the whole run up to there.
    for (const char* f : {"trajectory.tum", "landmarks.csv", "events.csv", "summary.json"})
        EXPECT_TRUE(fs::exists(out + "/" + f)) << f;
    const auto cut_traj = core::readTum(out + "/trajectory.tum");
    const auto whole_traj = core::readTum(d + "/whole/trajectory.tum");
    size_t frames_before = 0;
    for (size_t p = bytes.find(sf); p != std::string::npos && p < at; p = bytes.find(sf, p + 1))
        ++frames_before;
    EXPECT_EQ(cut_traj.size(), frames_before);
    ASSERT_LE(cut_traj.size(), whole_traj.size());
    for (size_t i = 0; i < cut_traj.size(); ++i)  // the same estimate up to the cut
        EXPECT_NEAR((cut_traj[i].p - whole_traj[i].p).norm(), 0.0, 1e-9) << i;
    const std::string js = readFile(out + "/summary.json");
    EXPECT_NE(js.find("\"input_complete\": false"), std::string::npos) << js;
    EXPECT_NE(js.find("\"first_bad_record\": "), std::string::npos) << js;
    EXPECT_NE(js.find("\"first_bad_byte_offset\": " + std::to_string(at)), std::string::npos) << js;
    EXPECT_NE(js.find("\"frames\": " + std::to_string(frames_before)), std::string::npos) << js;
    EXPECT_NE(readFile(d + "/whole/summary.json").find("\"input_complete\": true"),
              std::string::npos);
}

// Issue 15, item 1: a corrupt record in the middle is skipped; reading goes on after it.
TEST(DekfSlam, CorruptRecordInTheMiddleIsSkippedAndTheRestIsRead)
{
    const std::string d = dir("corrupt_middle");
    std::string bytes = readFile(plainCopy(d));
    // Break the class name of the action collection closest to a third of the file.
    const std::string ac =
        std::string(1, static_cast<char>(0x80 | 28)) + "mrpt::obs::CActionCollection";
    const size_t at = bytes.find(ac, bytes.size() / 3);
    ASSERT_NE(at, std::string::npos);
    bytes[at + 1] = 'X';
    bytes[at + 12] = 'Q';
    {
        std::ofstream f(d + "/mid.rawlog", std::ios::binary);
        f.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
    }
    const std::string out = d + "/out";
    const auto r = sh(kBin + "/dekf-slam --config " + kSrc + "/config/paper.ini --rawlog " + d +
                      "/mid.rawlog --out " + out + " --quiet");
    EXPECT_EQ(r.code, 3) << r.out;
    EXPECT_NE(r.out.find("reading went on at byte"), std::string::npos) << r.out;
    // Every frame is there: only one odometry increment was lost.
    const auto gt = core::readTum(core::stripExtension(smallRawlog()) + ".gt.tum");
    EXPECT_EQ(core::readTum(out + "/trajectory.tum").size(), gt.size());
    const std::string js = readFile(out + "/summary.json");
    EXPECT_NE(js.find("\"first_bad_byte_offset\": " + std::to_string(at)), std::string::npos) << js;
    EXPECT_NE(js.find("\"resynchronised\": true"), std::string::npos) << js;
    // --strict stops there.
    EXPECT_EQ(sh(kBin + "/dekf-slam --config " + kSrc + "/config/paper.ini --rawlog " + d +
                 "/mid.rawlog --out " + d + "/strict --quiet --strict")
                  .code,
              1);
}

TEST(DekfSlam, GarbageAndWrongObjectTypes)
{
    const std::string d = dir("garbage");
    {
        std::ofstream f(d + "/garbage.rawlog", std::ios::binary);
        for (int i = 0; i < 5000; ++i) f.put(static_cast<char>((i * 7919) % 251));
    }
    auto r = sh(kBin + "/dekf-slam --config " + kSrc + "/config/paper.ini --rawlog " + d +
                "/garbage.rawlog --out " + d + "/o1 --quiet");
    EXPECT_NE(r.code, 0);
    EXPECT_NE(r.out.find("garbage.rawlog record 0"), std::string::npos) << r.out;
    // A rawlog with no range-bearing observation at all: the real RGB-D file.
    const std::string rgbd = std::string(DEKF_SHARED_DATA_DIR) + "/mrpt/tests_rgbd.rawlog";
    if (fs::exists(rgbd))
    {
        r = sh(kBin + "/dekf-slam --config " + kSrc + "/config/paper.ini --rawlog " + rgbd +
               " --out " + d + "/o2 --quiet");
        EXPECT_NE(r.code, 0);
        EXPECT_NE(r.out.find("no CObservationBearingRange"), std::string::npos) << r.out;
    }
}

TEST(DekfSlam, ExternalPluginIsLoadedFromTheListAndUnloadedCleanly)
{
    const std::string d = dir("plugin");
    const std::string ini = d + "/plugin.ini";
    {
        std::ofstream f(ini);
        f << "[pipeline]\nfrontend = range_bearing\nbackend = test_constant\nmapping = "
             "none\nplugins = "
          << DEKF_LIB_DIR << "/libdekf_test_plugin.so\n[backend]\nx_m = 4.5\n";
    }
    const auto r = sh(kBin + "/dekf-slam --config " + ini + " --rawlog " + smallRawlog() +
                      " --out " + d + "/out --quiet");
    ASSERT_EQ(r.code, 0) << r.out;  // also: no crash at exit after dlclose
    const auto traj = core::readTum(d + "/out/trajectory.tum");
    ASSERT_FALSE(traj.empty());
    EXPECT_DOUBLE_EQ(traj.back().p.x(), 4.5);
}

TEST(MrptInterop, RunsSimulLandmarksRawlogWithItsGroundTruth)
{
    if (sh("command -v simul-landmarks").code != 0)
        GTEST_SKIP() << "simul-landmarks (mrpt-apps) not installed";
    const std::string d = dir("simul_landmarks");
    {
        std::ofstream f(d + "/sim.ini");
        f << "[Params]\nrandom_seed = 1234\noutFile = sl.rawlog\noutDir = " << d
          << "\nnSteps = 300\ncircularPath = false\nsquarePathLength = 40\nsensorDetectsIDs = "
             "true\n"
             "odometryNoiseXY_std = 0.005\nodometryNoisePhi_std_deg = 0.1\nmaxSensorDistance = 6\n"
             "fieldOfView_deg = 180\nstdRange = 0.02\nstdYaw_deg = 0.5\nstdPitch_deg = 0.5\n"
             "[RANDOMSET_1]\nnLandmarks = 60\nmin_x = -4\nmax_x = 12\nmin_y = -4\nmax_y = "
             "12\nmin_z = 0\nmax_z = 0\n";
    }
    ASSERT_EQ(sh("cd " + d + " && simul-landmarks sim.ini").code, 0);
    const auto r =
        sh(kBin + "/dekf-slam --config " + kSrc + "/config/range_bearing_2d.ini --rawlog " + d +
           "/sl.rawlog --out " + d + "/out --quiet");
    ASSERT_EQ(r.code, 0) << r.out;
    const std::string js = readFile(d + "/out/summary.json");
    auto num = [&](const std::string& key)
    {
        const double v = dekf::test::summaryNumber(js, key);
        EXPECT_FALSE(std::isnan(v)) << key;
        return v;
    };
    EXPECT_EQ(num("frames"), 300);
    EXPECT_LT(num("robot_error_mean_m"), 0.15);
    EXPECT_LT(num("landmark_error_mean_m"), 0.15);
    EXPECT_GT(num("landmarks_evaluated"), 20);
    EXPECT_EQ(num("ingoing_wrong") + num("outgoing_wrong"), 0);
}

namespace
{
/// Writes a rawlog of `n` action/sensory-frame pairs; `spoil` may corrupt step k.
void writeRawlog(const std::string& path, int n,
                 const std::function<void(int, mrpt::obs::CActionRobotMovement2D&,
                                          mrpt::obs::CObservationBearingRange&)>& spoil,
                 const mrpt::serialization::CSerializable* extra = nullptr)
{
    mrpt::io::CFileGZOutputStream f(path);
    auto ar = mrpt::serialization::archiveFrom(f);
    for (int k = 0; k < n; ++k)
    {
        mrpt::obs::CActionRobotMovement2D mv;
        mrpt::obs::CActionRobotMovement2D::TMotionModelOptions opts;
        opts.modelSelection = mrpt::obs::CActionRobotMovement2D::mmGaussian;
        mv.computeFromOdometry(mrpt::poses::CPose2D(0.1, 0, 0.01), opts);
        auto obs = mrpt::obs::CObservationBearingRange::Create();
        obs->maxSensorDistance = 10;
        obs->sensor_std_range = 0.05f;
        obs->sensor_std_yaw = 0.01f;
        mrpt::obs::CObservationBearingRange::TMeasurement m;
        m.range = 3.0f;
        m.yaw = 0.2f;
        m.pitch = 0;
        m.landmarkID = 1;
        obs->sensedData.push_back(m);
        spoil(k, mv, *obs);
        mrpt::obs::CActionCollection acts;
        acts.insert(mv);
        mrpt::obs::CSensoryFrame sf;
        sf.insert(obs);
        ar << acts << sf;
        if (extra && k == n / 2) ar << *extra;
    }
}
}  // namespace

TEST(DekfSlam, NanAndWrongObjectsInRawlogFailNamingTheRecord)
{
    const std::string d = dir("nan");
    const std::string cfg = kSrc + "/config/range_bearing_2d.ini";
    auto run = [&](const std::string& rawlog)
    {
        return sh(kBin + "/dekf-slam --config " + cfg + " --rawlog " + rawlog + " --out " + d +
                  "/out --quiet");
    };
    writeRawlog(d + "/ok.rawlog", 10, [](int, auto&, auto&) {});
    EXPECT_EQ(run(d + "/ok.rawlog").code, 0);

    writeRawlog(d + "/nan_range.rawlog", 10,
                [](int k, auto&, auto& o)
                {
                    if (k == 6) o.sensedData[0].range = std::numeric_limits<float>::quiet_NaN();
                });
    auto r = run(d + "/nan_range.rawlog");
    EXPECT_NE(r.code, 0);
    // Records alternate action, frame: step 6's frame is record 13.
    EXPECT_NE(r.out.find("nan_range.rawlog record 13 measurement 0: range/yaw not finite"),
              std::string::npos)
        << r.out;

    writeRawlog(d + "/nan_odo.rawlog", 10,
                [](int k, auto& mv, auto&)
                {
                    if (k == 3)
                    {
                        mrpt::obs::CActionRobotMovement2D::TMotionModelOptions opts;
                        opts.modelSelection = mrpt::obs::CActionRobotMovement2D::mmGaussian;
                        mv.computeFromOdometry(mrpt::poses::CPose2D(std::nan(""), 0, 0), opts);
                    }
                });
    r = run(d + "/nan_odo.rawlog");
    EXPECT_NE(r.code, 0);
    EXPECT_NE(r.out.find("nan_odo.rawlog record 6"), std::string::npos) << r.out;

    writeRawlog(d + "/zero_noise.rawlog", 10,
                [](int k, auto&, auto& o)
                {
                    if (k == 2) o.sensor_std_range = 0;
                });
    r = run(d + "/zero_noise.rawlog");
    EXPECT_NE(r.code, 0);
    EXPECT_NE(
        r.out.find("zero_noise.rawlog record 5 measurement 0: observation noise is not positive"),
        std::string::npos)
        << r.out;

    const mrpt::poses::CPose2D stray(1, 2, 3);
    writeRawlog(
        d + "/stray.rawlog", 10, [](int, auto&, auto&) {}, &stray);
    r = run(d + "/stray.rawlog");
    EXPECT_NE(r.code, 0);
    EXPECT_NE(r.out.find("stray.rawlog record 12: unexpected object of class mrpt::poses::CPose2D"),
              std::string::npos)
        << r.out;
}

namespace
{
/// Starts `cmd` in the background, waits for `marker` to exist (config_effective.ini: the run
/// has started), then `delay` more (a sleep argument), then sends `sig`; the exit status. 2 s
/// lets frames be done (0.3 s was not enough on a loaded machine, where reading the rawlog and
/// ground truth comes first).
int interruptAfterStart(const std::string& cmd, const std::string& marker, const char* sig,
                        const std::string& delay = "2")
{
    const std::string script = "( " + cmd + " ) > /dev/null 2>&1 & p=$!; for i in $(seq 6000); " +
                               "do [ -e " + marker + " ] && break; sleep 0.005; done; sleep " +
                               delay + "; kill -" + sig + " $p; wait $p; exit $?";
    return sh("bash -c '" + script + "'").code;
}

/// The paper's world driven `loops` times, nothing moved: a run long enough to interrupt.
void simulateLongRawlog(const std::string& rawlog, int loops)
{
    const auto r =
        sh(kBin + "/dekf-simulate --config " + kSrc + "/config/paper.ini --out " + rawlog +
           " --set vehicle.loops=" + std::to_string(loops) + " --set moves.moved_count=0 --quiet");
    ASSERT_EQ(r.code, 0) << r.out;
}
}  // namespace

// Issue 15, item 4: SIGINT or SIGTERM stops the run after the frame in hand; the outputs of the
// frames done are written and say so; the exit status is 128 + the signal.
TEST(DekfSlam, InterruptWritesTheOutputsOfTheFramesDone)
{
    const std::string d = dir("interrupt");
    const std::string rawlog = d + "/long.rawlog";
    ASSERT_NO_FATAL_FAILURE(simulateLongRawlog(rawlog, 300));
    const std::string slam = kBin + "/dekf-slam --config " + kSrc + "/config/paper.ini " +
                             "--set render.enabled=false --quiet ";
    const std::string out = d + "/single";
    // 2 s after the start is enough for frames to be done here; under AddressSanitizer the
    // first frame can come later (measured: none after 2 s), so the run is made again with a
    // longer wait (zero frames done is InterruptAtTheStartWritesValidOutputs's case). The run
    // takes about 15-25 s in a Release build, more under a sanitizer.
    core::Trajectory traj;
    for (const char* delay : {"2", "5", "10"})
    {
        fs::remove_all(out);
        EXPECT_EQ(interruptAfterStart(slam + "--rawlog " + rawlog + " --out " + out,
                                      out + "/config_effective.ini", "INT", delay),
                  130);
        traj = core::readTum(out + "/trajectory.tum");
        if (!traj.empty()) break;
    }
    const std::string js = readFile(out + "/summary.json");
    EXPECT_NE(js.find("\"interrupted\": true"), std::string::npos) << js;
    EXPECT_NE(js.find("\"interrupted_by\": \"SIGINT\""), std::string::npos) << js;
    EXPECT_NE(js.find("\"input_complete\": false"), std::string::npos) << js;
    const auto gt = core::readTum(core::stripExtension(rawlog) + ".gt.tum");
    EXPECT_GT(traj.size(), 0u);
    EXPECT_LT(traj.size(), gt.size());
    EXPECT_NE(js.find("\"frames\": " + std::to_string(traj.size())), std::string::npos) << js;
    for (const auto& f : fs::directory_iterator(out))  // no temporary left behind
        EXPECT_NE(f.path().extension(), ".tmp") << f.path();

    // A batch, one job: the run in hand stops and is "partial", the next is "not_run".
    const std::string b = d + "/batch";
    EXPECT_EQ(interruptAfterStart(
                  slam + "--rawlog " + rawlog + " --rawlog " + smallRawlog() + " --out " + b,
                  b + "/long/config_effective.ini", "TERM"),
              143);
    const std::string csv = readFile(b + "/batch_summary.csv");
    EXPECT_NE(csv.find("long.rawlog," + b + "/long,partial,"), std::string::npos) << csv;
    EXPECT_NE(csv.find(",not_run,"), std::string::npos) << csv;
    EXPECT_NE(csv.find("interrupted by SIGTERM after "), std::string::npos) << csv;
}

// Found under AddressSanitizer (slower start): SIGINT before the first frame made dekf-slam fail
// with "gnuplot failed" (a plot of no data) and exit 1. Now: exit 130, the outputs of zero
// frames, and no error figures (not zeros) in summary.json. The signal is sent as soon as the
// run has started; whether a frame was done by then depends on the machine, and both must hold.
TEST(DekfSlam, InterruptAtTheStartWritesValidOutputs)
{
    const std::string d = dir("interrupt_start");
    const std::string rawlog = d + "/long.rawlog";
    ASSERT_NO_FATAL_FAILURE(simulateLongRawlog(rawlog, 100));
    const std::string out = d + "/single";
    EXPECT_EQ(interruptAfterStart(kBin + "/dekf-slam --config " + kSrc + "/config/paper.ini " +
                                      "--set render.enabled=false --quiet --rawlog " + rawlog +
                                      " --out " + out,
                                  out + "/config_effective.ini", "INT", "0"),
              130);
    const std::string js = readFile(out + "/summary.json");
    EXPECT_NE(js.find("\"interrupted\": true"), std::string::npos) << js;
    const auto traj = core::readTum(out + "/trajectory.tum");
    EXPECT_NE(js.find("\"frames\": " + std::to_string(traj.size())), std::string::npos) << js;
    if (traj.empty())
        EXPECT_EQ(js.find("\"ate_rmse_m\""), std::string::npos) << js;
    else
        EXPECT_NE(js.find("\"ate_rmse_m\""), std::string::npos) << js;
}
