// Issue 5 (batch use): several rawlogs in one dekf-slam call, N runs in parallel, each into its
// own folder, one summary table; a failing run does not stop the others.
#include "TestSupport.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <random>
#include <set>
#include <sstream>
#include <string>
#include <vector>

namespace fs = std::filesystem;

namespace
{
const std::string kBin = DEKF_BIN_DIR;
const std::string kSrc = DEKF_SOURCE_DIR;

using dekf::test::readFile;
using dekf::test::sh;

std::vector<std::string> lines(const std::string& text)
{
    std::vector<std::string> v;
    std::istringstream in(text);
    for (std::string l; std::getline(in, l);) v.push_back(l);
    return v;
}

/// Per-process folder (ctest runs the tests of this file in parallel processes).
std::string dir(const std::string& name)
{
    const std::string d = kBin + "/../test_out/apps_batch/" + name + "_" + std::to_string(getpid());
    fs::remove_all(d);
    fs::create_directories(d);
    return d;
}

/// Two short paper-world rawlogs (one loop, no moves), seeds 1 and 2, in their own folder.
const std::string& rawlogDir()
{
    static std::string d;
    if (!d.empty()) return d;
    d = dir("rawlogs");
    for (const char* seed : {"1", "2"})
    {
        const auto r = sh(kBin + "/dekf-simulate --config " + kSrc + "/config/paper.ini --out " +
                          d + "/run" + seed + ".rawlog --seed " + seed +
                          " --set vehicle.loops=1 --set moves.moved_count=0 --quiet");
        EXPECT_EQ(r.code, 0) << r.out;
    }
    return d;
}

std::string slam(const std::string& args)
{
    // Small renders keep the test fast; the batch logic does not depend on them.
    return kBin + "/dekf-slam --config " + kSrc + "/config/paper.ini " + args +
           " --set render.width_px=320 --set render.height_px=240";
}

/// `cut`: the first 200,000 bytes of run1's uncompressed stream (a recording stopped mid-record).
bool writeCutRawlog(const std::string& cut)
{
    return std::system(
               ("gzip -dc < " + rawlogDir() + "/run1.rawlog | head -c 200000 > " + cut).c_str()) ==
           0;
}

void expectCompleteRun(const std::string& out)
{
    for (const char* f :
         {"trajectory.tum", "landmarks.csv", "events.csv", "summary.json", "config_effective.ini"})
        EXPECT_TRUE(fs::exists(out + "/" + f)) << out << "/" << f;
    EXPECT_NE(readFile(out + "/summary.json").find("\"frames\""), std::string::npos) << out;
}
}  // namespace

TEST(DekfSlamBatch, TwoRawlogsInParallelWriteTwoFoldersAndOneTable)
{
    const std::string raw = rawlogDir();
    const std::string out = dir("two");
    const auto r = sh(slam("--rawlog " + raw + "/run1.rawlog --rawlog " + raw +
                           "/run2.rawlog --out " + out + " --jobs 2 --quiet"));
    ASSERT_EQ(r.code, 0) << r.out;
    EXPECT_EQ(r.out.find('\r'), std::string::npos) << "progress line printed without a tty";
    expectCompleteRun(out + "/run1");
    expectCompleteRun(out + "/run2");
    EXPECT_FALSE(fs::exists(out + "/summary.json"));  // per run, not at the top
    const auto csv = lines(readFile(out + "/batch_summary.csv"));
    ASSERT_EQ(csv.size(), 3u);
    EXPECT_EQ(csv[0].rfind("rawlog,out_dir,status,frames,fps,policy,ate_rmse_m,", 0), 0u);
    EXPECT_NE(csv[1].find("run1.rawlog"), std::string::npos);
    EXPECT_NE(csv[1].find(",ok,"), std::string::npos) << csv[1];
    EXPECT_NE(csv[2].find("run2.rawlog"), std::string::npos);
    EXPECT_NE(csv[2].find(",ok,"), std::string::npos) << csv[2];
    const std::string md = readFile(out + "/batch_summary.md");
    EXPECT_NE(md.find("| rawlog | status | frames |"), std::string::npos) << md;
    // Different seeds, different runs: the batch did not mix their outputs.
    EXPECT_NE(readFile(out + "/run1/trajectory.tum"), readFile(out + "/run2/trajectory.tum"));
}

TEST(DekfSlamBatch, FailingRawlogGetsAnErrorRowOthersComplete)
{
    const std::string raw = rawlogDir();
    const std::string out = dir("fail");
    const std::string bad = out + "/garbage.rawlog";
    {
        std::ofstream f(bad, std::ios::binary);
        for (int i = 0; i < 5000; ++i) f.put(static_cast<char>((i * 7919) % 251));
    }
    const auto r = sh(slam("--rawlog " + raw + "/run1.rawlog --rawlog " + bad + " --rawlog " + raw +
                           "/run2.rawlog --out " + out + "/o --jobs 2 --quiet"));
    EXPECT_EQ(r.code, 1) << r.out;
    EXPECT_NE(r.out.find("garbage.rawlog record 0"), std::string::npos) << r.out;
    expectCompleteRun(out + "/o/run1");
    expectCompleteRun(out + "/o/run2");
    const auto csv = lines(readFile(out + "/o/batch_summary.csv"));
    ASSERT_EQ(csv.size(), 4u);
    EXPECT_NE(csv[1].find(",ok,"), std::string::npos) << csv[1];
    EXPECT_NE(csv[2].find("garbage.rawlog"), std::string::npos) << csv[2];
    EXPECT_NE(csv[2].find(",error,"), std::string::npos) << csv[2];
    EXPECT_NE(csv[2].find("record 0"), std::string::npos) << csv[2];
    EXPECT_NE(csv[3].find(",ok,"), std::string::npos) << csv[3];
    EXPECT_NE(readFile(out + "/o/batch_summary.md").find("error: "), std::string::npos);
}

// Issue 15, item 1: a run whose rawlog is cut is a "partial" row with its frames, and the
// batch exits with 3 (1 when a run failed).
TEST(DekfSlamBatch, CutRawlogGetsAPartialRowAndExitStatus3)
{
    const std::string raw = rawlogDir();
    const std::string out = dir("partial");
    const std::string cut = out + "/cut.rawlog";
    ASSERT_TRUE(writeCutRawlog(cut));
    const auto r = sh(slam("--rawlog " + raw + "/run2.rawlog --rawlog " + cut + " --out " + out +
                           "/o --jobs 2 --quiet"));
    EXPECT_EQ(r.code, 3) << r.out;
    EXPECT_NE(r.out.find("partial input: " + cut + " record "), std::string::npos) << r.out;
    expectCompleteRun(out + "/o/run2");
    expectCompleteRun(out + "/o/cut");
    const auto csv = lines(readFile(out + "/o/batch_summary.csv"));
    ASSERT_EQ(csv.size(), 3u);
    EXPECT_NE(csv[1].find(",ok,"), std::string::npos) << csv[1];
    EXPECT_NE(csv[2].find(",partial,"), std::string::npos) << csv[2];
    EXPECT_NE(csv[2].find("truncated"), std::string::npos) << csv[2];
    EXPECT_NE(readFile(out + "/o/batch_summary.md").find("partial: "), std::string::npos);
    EXPECT_NE(readFile(out + "/o/cut/summary.json").find("\"input_complete\": false"),
              std::string::npos);
    // --strict: the cut rawlog is an error row, exit 1.
    EXPECT_EQ(sh(slam("--rawlog " + raw + "/run2.rawlog --rawlog " + cut + " --out " + out +
                      "/s --quiet --strict"))
                  .code,
              1);
    EXPECT_NE(readFile(out + "/s/batch_summary.csv").find(",error,"), std::string::npos);
}

namespace
{
/// The table without its timing columns (fps, wall_s: the fields that differ between two
/// runs of the same inputs). Fields split at commas: the tables here hold no quoted field.
std::string withoutTimes(const std::string& csv)
{
    std::string out;
    for (const auto& line : lines(csv))
    {
        std::vector<std::string> f;
        std::stringstream ss(line);
        for (std::string x; std::getline(ss, x, ',');) f.push_back(x);
        if (line.back() == ',') f.emplace_back();
        for (size_t k = 0; k < f.size(); ++k)
            if (k != 4 && k + 2 != f.size()) out += f[k] + ",";
        out += "\n";
    }
    return out;
}
}  // namespace

// Issue 15, item 4: a batch killed (SIGKILL) at random moments leaves no half-written output;
// run again with --resume, it redoes only the unfinished runs, and its table and outputs are
// those of a batch that was never killed.
TEST(DekfSlamBatch, KilledAtRandomTimesResumesToTheSameTable)
{
    const std::string raw = rawlogDir();
    const std::string d = dir("resume");
    auto r = sh(kBin + "/dekf-simulate --config " + kSrc + "/config/paper.ini --out " + d +
                "/long.rawlog --seed 3 --set vehicle.loops=15 --set moves.moved_count=0 --quiet");
    ASSERT_EQ(r.code, 0) << r.out;
    const std::string inputs = "--rawlog " + raw + "/run1.rawlog --rawlog " + d +
                               "/long.rawlog --rawlog " + raw + "/run2.rawlog --jobs 1 --quiet";
    const auto t0 = std::chrono::steady_clock::now();
    r = sh(slam(inputs + " --out " + d + "/ref"));
    ASSERT_EQ(r.code, 0) << r.out;
    const double batch_s =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();

    // Kill times from a fixed seed, as fractions of the uninterrupted batch's wall time (so the
    // kills fall inside the batch on a fast machine as on a slow one). At most 0.6 of it: a
    // killed run is redone from its start, so two such invocations cannot finish the batch and
    // at least two kills cut it.
    std::mt19937 rng(15);
    std::uniform_real_distribution<double> when(0.05 * batch_s, 0.6 * batch_s);
    size_t cut = 0;  // kills that came before the batch was done
    const std::string out = d + "/out";
    for (int k = 0; k < 6; ++k)
    {
        char t[16];
        std::snprintf(t, sizeof(t), "%.3f", when(rng));
        sh("bash -c '( " + slam(inputs + " --resume --out " + out) +
           " ) > /dev/null 2>&1 & p=$!; sleep " + t + "; kill -KILL $p; wait $p'");
        if (!fs::exists(out + "/run2/batch_row")) ++cut;
        // Whatever is there is whole: every summary.json written is complete JSON.
        for (const char* stem : {"run1", "long", "run2"})
        {
            const std::string js = out + "/" + stem + "/summary.json";
            if (fs::exists(js))
            {
                const std::string text = readFile(js);
                EXPECT_EQ(text.rfind("{", 0), 0u) << js;
                EXPECT_EQ(text.substr(text.size() - 2), "}\n") << js;
            }
        }
    }
    EXPECT_GT(cut, 1u) << "the kills came too late to cut the batch";
    r = sh(slam(inputs + " --resume --out " + out));
    ASSERT_EQ(r.code, 0) << r.out;
    EXPECT_EQ(withoutTimes(readFile(out + "/batch_summary.csv")).size(),
              withoutTimes(readFile(d + "/ref/batch_summary.csv")).size());
    // Same rows but for the out folder's name.
    std::string got = withoutTimes(readFile(out + "/batch_summary.csv"));
    for (size_t p = got.find(out); p != std::string::npos; p = got.find(out))
        got.replace(p, out.size(), d + "/ref");
    EXPECT_EQ(got, withoutTimes(readFile(d + "/ref/batch_summary.csv")));
    for (const char* stem : {"run1", "long", "run2"})
    {
        for (const char* f : {"trajectory.tum", "landmarks.csv", "events.csv", "steps.csv"})
            EXPECT_EQ(readFile(out + "/" + stem + "/" + f), readFile(d + "/ref/" + stem + "/" + f))
                << stem << "/" << f;
        for (const auto& e : fs::directory_iterator(out + "/" + stem))
            EXPECT_EQ(e.path().string().find(".tmp"), std::string::npos) << e.path();
    }
    // A finished batch resumed again redoes nothing: the summaries are not rewritten.
    const auto before = fs::last_write_time(out + "/long/summary.json");
    r = sh(slam(inputs + " --resume --out " + out));
    ASSERT_EQ(r.code, 0) << r.out;
    EXPECT_EQ(fs::last_write_time(out + "/long/summary.json"), before);
    // Other parameters: every run is redone.
    r = sh(slam(inputs + " --resume --out " + out + " --set backend.policy=naive"));
    ASSERT_EQ(r.code, 0) << r.out;
    EXPECT_NE(fs::last_write_time(out + "/long/summary.json"), before);
    EXPECT_NE(readFile(out + "/batch_summary.csv").find(",naive,"), std::string::npos);
}

// Issue 15, item 5: a batch run as one task per rawlog (--batch-task, what a Slurm array task
// runs) and merged (--batch-merge, the dependent job) gives the table of the same batch run at
// once; a task that never ran is a "not_run" row, and the exit status is the batch's.
TEST(DekfSlamBatch, TasksMergeToTheTableOfTheWholeBatch)
{
    const std::string raw = rawlogDir();
    const std::string d = dir("tasks");
    const std::string cut = d + "/cut.rawlog";
    ASSERT_TRUE(writeCutRawlog(cut));
    const std::string inputs = "--rawlog " + raw + "/run1.rawlog --rawlog " + cut + " --rawlog " +
                               raw + "/run2.rawlog --quiet";
    auto r = sh(slam(inputs + " --jobs 2 --out " + d + "/ref"));
    ASSERT_EQ(r.code, 3) << r.out;
    const std::string out = d + "/out";
    auto table = [&]()
    {
        std::string t = withoutTimes(readFile(out + "/batch_summary.csv"));
        for (size_t p = t.find(out); p != std::string::npos; p = t.find(out))
            t.replace(p, out.size(), d + "/ref");
        return t;
    };
    // Tasks 2 and 0 (in that order); task 1 has not run: its row is not_run, exit 1.
    EXPECT_EQ(sh(slam(inputs + " --out " + out + " --batch-task 2")).code, 0);
    EXPECT_EQ(sh(slam(inputs + " --out " + out + " --batch-task 0")).code, 0);
    EXPECT_FALSE(fs::exists(out + "/batch_summary.csv")) << "a task wrote the table";
    r = sh(slam(inputs + " --out " + out + " --batch-merge"));
    EXPECT_EQ(r.code, 1) << r.out;
    const auto rows = lines(readFile(out + "/batch_summary.csv"));
    ASSERT_EQ(rows.size(), 4u);
    EXPECT_NE(rows[2].find(",not_run,"), std::string::npos) << rows[2];
    EXPECT_NE(rows[2].find("no row of this batch"), std::string::npos) << rows[2];
    const auto ref = lines(withoutTimes(readFile(d + "/ref/batch_summary.csv")));
    const auto got = lines(table());
    ASSERT_EQ(got.size(), ref.size());
    EXPECT_EQ(got[1], ref[1]);
    EXPECT_EQ(got[3], ref[3]);
    // The partial task exits with 3; the merge is then the whole batch's table and status.
    EXPECT_EQ(sh(slam(inputs + " --out " + out + " --batch-task 1")).code, 3);
    r = sh(slam(inputs + " --out " + out + " --batch-merge"));
    EXPECT_EQ(r.code, 3) << r.out;
    EXPECT_NE(r.out.find("partial input: " + cut + ": "), std::string::npos) << r.out;
    EXPECT_EQ(table(), withoutTimes(readFile(d + "/ref/batch_summary.csv")));
    EXPECT_EQ(readFile(out + "/run2/trajectory.tum"), readFile(d + "/ref/run2/trajectory.tum"));
    // A failed run leaves its row too: the merge names its error; --resume redoes it.
    std::ofstream(d + "/bad.rawlog") << "not a rawlog";
    const std::string bad_inputs = inputs + " --rawlog " + d + "/bad.rawlog";
    EXPECT_EQ(sh(slam(bad_inputs + " --out " + out + " --batch-task 3")).code, 1);
    EXPECT_NE(readFile(out + "/bad/batch_row").find("status error"), std::string::npos);
    r = sh(slam(bad_inputs + " --out " + out + " --batch-merge"));
    EXPECT_EQ(r.code, 1);
    EXPECT_NE(readFile(out + "/batch_summary.csv").find("bad.rawlog record 0"), std::string::npos)
        << readFile(out + "/batch_summary.csv");
    // Bad task numbers and modes together are command-line errors.
    r = sh(slam(inputs + " --out " + out + " --batch-task 3"));
    EXPECT_EQ(r.code, 1);
    EXPECT_NE(r.out.find("--batch-task 3: the batch has only 3 rawlogs (tasks 0..2)"),
              std::string::npos)
        << r.out;
    EXPECT_EQ(sh(slam(inputs + " --out " + out + " --batch-task -1")).code, 1);
    r = sh(slam(inputs + " --out " + out + " --batch-task 0 --batch-merge"));
    EXPECT_EQ(r.code, 1);
    EXPECT_NE(r.out.find("exclude each other"), std::string::npos) << r.out;
}

// Issue 15, item 4: dekf-experiment killed (SIGKILL) at random moments leaves no half-written
// file: whatever output is there is the whole file of a finished study (but its run times);
// run again, it removes the temporaries the kills left.
TEST(DekfExperiment, KilledAtRandomTimesLeavesNoHalfWrittenFile)
{
    const std::string d = dir("experiment_kill");
    const std::string study = kBin + "/dekf-experiment --config " + kSrc +
                              "/config/paper.ini --set experiment.seeds=4 --set "
                              "experiment.moved_counts=0,4 --set vehicle.loops=2 --quiet --out ";
    const auto t0 = std::chrono::steady_clock::now();
    auto r = sh(study + d + "/ref");
    const double took =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    ASSERT_EQ(r.code, 0) << r.out;
    // Without the columns and lines that hold run times.
    auto stable = [](const std::string& text, bool csv)
    {
        std::string out;
        for (const auto& l : lines(text))
        {
            if (!csv)
            {
                if (l.find(" runs in ") == std::string::npos) out += l + "\n";
                continue;
            }
            size_t a = 0;
            for (int k = 0; k < 4; ++k) a = l.find(',', a) + 1;
            out += l.substr(0, a) + l.substr(l.find(',', a) + 1) + "\n";
        }
        return out;
    };
    std::mt19937 rng(15);
    std::uniform_real_distribution<double> when(0.05, took);
    const std::string out = d + "/out";
    size_t seen_tmp = 0;
    for (int k = 0; k < 6; ++k)
    {
        char t[16];
        std::snprintf(t, sizeof(t), "%.3f", when(rng));
        fs::remove_all(out);
        sh("bash -c '( " + study + out + " ) > /dev/null 2>&1 & p=$!; sleep " + t +
           "; kill -KILL $p; wait $p'");
        if (!fs::exists(out)) continue;
        for (const auto& e : fs::directory_iterator(out))
        {
            const std::string name = e.path().filename().string();
            if (name.find(".tmp") != std::string::npos || name.find(".gp.run") != std::string::npos)
            {
                ++seen_tmp;
                continue;
            }
            SCOPED_TRACE(name);
            const std::string got = readFile(e.path().string());
            const std::string ref = readFile(d + "/ref/" + name);
            if (name == "results.csv")
                EXPECT_EQ(stable(got, true), stable(ref, true));
            else if (name == "report.md")
                EXPECT_EQ(stable(got, false), stable(ref, false));
            else if (name.size() > 4 && name.substr(name.size() - 4) != ".png")
            {
                std::string g = got;  // the .gp scripts name their folder
                for (size_t p = g.find(out + "/"); p != std::string::npos; p = g.find(out + "/"))
                    g.replace(p, out.size(), d + "/ref");
                EXPECT_EQ(g, ref);
            }
            else
                EXPECT_EQ(got.size() > 8 ? got.substr(0, 8) : got, ref.substr(0, 8));  // PNG
        }
    }
    // A last kill mid-way, then a whole run into the same folder: no temporary is left.
    r = sh(study + out);
    ASSERT_EQ(r.code, 0) << r.out;
    for (const auto& e : fs::directory_iterator(out))
        EXPECT_EQ(e.path().string().find(".tmp"), std::string::npos) << e.path();
    EXPECT_EQ(stable(readFile(out + "/results.csv"), true),
              stable(readFile(d + "/ref/results.csv"), true));
    std::printf("[          ] %zu temporaries seen after kills\n", seen_tmp);
}

// Issue 15, item 4: SIGINT stops dekf-experiment's 2-D study (no run starts, the running ones
// stop). results.csv and report.md hold the (seed, K) pairs whose runs all finished, each row
// as in an uninterrupted study, and the exit status is 130. A seed block interrupted by SIGTERM
// (what Slurm sends) writes no block file: a block is whole or absent.
TEST(DekfExperiment, InterruptWritesTheFinishedRuns)
{
    const std::string d = dir("experiment_interrupt");
    const std::string study = kBin + "/dekf-experiment --config " + kSrc +
                              "/config/paper.ini --set experiment.moved_counts=0,4 --set "
                              "vehicle.loops=2 --quiet ";
    // 200 seeds: minutes of work, interrupted after about a second.
    const std::string out = d + "/out";
    const std::string cmd = study + "--set experiment.seeds=200 --out " + out;
    const std::string script = "( " + cmd + " ) > /dev/null 2>&1 & p=$!; for i in $(seq 6000); " +
                               "do [ -e " + out +
                               "/config_effective.ini ] && break; sleep 0.005; " +
                               "done; sleep 1; kill -INT $p; wait $p; exit $?";
    EXPECT_EQ(sh("bash -c '" + script + "'").code, 130);
    const auto got = lines(readFile(out + "/results.csv"));
    ASSERT_GE(got.size(), 1u);
    const size_t runs = got.size() - 1;
    EXPECT_LT(runs, 200u * 2 * 4);
    EXPECT_EQ(runs % 4, 0u) << "whole (seed, K) pairs only";
    const std::string report = readFile(out + "/report.md");
    EXPECT_NE(report.find("**Partial study: interrupted by SIGINT after " + std::to_string(runs) +
                          " of 1600 runs.**"),
              std::string::npos)
        << report;
    for (const auto& e : fs::directory_iterator(out))  // no temporary left behind
        EXPECT_EQ(e.path().string().find(".tmp"), std::string::npos) << e.path();

    // Each row is the one an uninterrupted study of the same seeds gives (but its run time).
    int last_seed = 0;
    for (size_t i = 1; i < got.size(); ++i) last_seed = std::max(last_seed, std::stoi(got[i]));
    if (runs > 0)
    {
        const std::string ref = d + "/ref";
        const auto r =
            sh(study + "--set experiment.seeds=" + std::to_string(last_seed) + " --out " + ref);
        ASSERT_EQ(r.code, 0) << r.out;
        auto untimed = [](const std::string& l)
        {
            size_t a = 0;
            for (int k = 0; k < 4; ++k) a = l.find(',', a) + 1;
            return l.substr(0, a) + l.substr(l.find(',', a) + 1);
        };
        std::set<std::string> want;
        for (const auto& l : lines(readFile(ref + "/results.csv"))) want.insert(untimed(l));
        for (const auto& l : got) EXPECT_EQ(want.count(untimed(l)), 1u) << l;
    }

    // A seed block stopped by SIGTERM: exit 143, no block file.
    const std::string blk = d + "/block";
    const std::string bcmd =
        study + "--set experiment.seeds=200 --seed-block 0 --block-seeds 200 --out " + blk;
    const std::string bscript =
        "( " + bcmd + " ) > /dev/null 2>&1 & p=$!; sleep 1; " + "kill -TERM $p; wait $p; exit $?";
    EXPECT_EQ(sh("bash -c '" + bscript + "'").code, 143);
    EXPECT_FALSE(fs::exists(blk + "/blocks/block_0000.rows"));
}

TEST(DekfSlamBatch, GlobListFileAndUniqueStems)
{
    const std::string raw = rawlogDir();
    const std::string out = dir("glob");
    // Glob (quoted: dekf-slam expands it, sorted).
    auto r = sh(slam("--rawlog '" + raw + "/run*.rawlog' --out " + out + "/g --quiet"));
    ASSERT_EQ(r.code, 0) << r.out;
    auto csv = lines(readFile(out + "/g/batch_summary.csv"));
    ASSERT_EQ(csv.size(), 3u);
    EXPECT_LT(csv[1].find("run1.rawlog"), std::string::npos);
    EXPECT_LT(csv[2].find("run2.rawlog"), std::string::npos);
    expectCompleteRun(out + "/g/run1");
    expectCompleteRun(out + "/g/run2");

    // List file with a comment, a relative path and the same rawlog twice: unique folders.
    fs::copy_file(raw + "/run1.rawlog", out + "/local.rawlog");
    {
        std::ofstream f(out + "/list.txt");
        f << "# rawlogs of the test\n"
          << raw << "/run2.rawlog\n\nlocal.rawlog\n"
          << raw << "/run2.rawlog\n";
    }
    r = sh(slam("--rawlog-list " + out + "/list.txt --out " + out + "/l --jobs 3 --quiet"));
    ASSERT_EQ(r.code, 0) << r.out;
    csv = lines(readFile(out + "/l/batch_summary.csv"));
    ASSERT_EQ(csv.size(), 4u);
    expectCompleteRun(out + "/l/run2");
    expectCompleteRun(out + "/l/local");
    expectCompleteRun(out + "/l/run2_2");

    // A pattern without matches fails naming it.
    r = sh(slam("--rawlog '" + raw + "/nothing*.rawlog' --out " + out + "/n --quiet"));
    EXPECT_NE(r.code, 0);
    EXPECT_NE(r.out.find("nothing*.rawlog"), std::string::npos) << r.out;
    // One rawlog from a glob: outputs in DIR itself, as for a single --rawlog.
    r = sh(slam("--rawlog '" + raw + "/run1*.rawlog' --out " + out + "/one --quiet"));
    ASSERT_EQ(r.code, 0) << r.out;
    expectCompleteRun(out + "/one");
    EXPECT_FALSE(fs::exists(out + "/one/batch_summary.csv"));
}

TEST(DekfSlamBatch, BadConfigFailsOnceBeforeAnyRun)
{
    const std::string raw = rawlogDir();
    const std::string out = dir("badcfg");
    const auto r = sh(slam("--rawlog " + raw + "/run1.rawlog --rawlog " + raw +
                           "/run2.rawlog --out " + out + " --set backend.gate_probability=1.5"));
    EXPECT_EQ(r.code, 1) << r.out;
    EXPECT_NE(r.out.find("[backend] gate_probability = '1.5'"), std::string::npos) << r.out;
    EXPECT_FALSE(fs::exists(out + "/run1"));
}

TEST(DekfSlamOutputs, RendersPlotsStageTimesAndRenderErrorAfterTheOtherOutputs)
{
    const std::string raw = rawlogDir();
    const std::string out = dir("render");
    auto r = sh(slam("--rawlog " + raw + "/run1.rawlog --out " + out + "/ok --quiet"));
    ASSERT_EQ(r.code, 0) << r.out;
    const std::string js = readFile(out + "/ok/summary.json");
    for (const char* k : {"\"ingest_s\"", "\"features_s\"", "\"association_s\"", "\"filter_s\"",
                          "\"mapping_s\"", "\"export_s\"", "\"frontend_s\"", "\"backend_s\"",
                          "\"fps\"", "\"peak_rss_mb\"", "\"map_points\""})
        EXPECT_NE(js.find(k), std::string::npos) << k;
    if (sh("command -v gnuplot").code == 0)
    {
        for (const char* f : {"plot_error.png", "plot_states.png"})
            EXPECT_GT(fs::file_size(out + "/ok/" + f), 1000u) << f;
    }
    if (!fs::exists(out + "/ok/render_3d.png")) GTEST_SKIP() << "built without the renderer";
    EXPECT_GT(fs::file_size(out + "/ok/render_topdown.png"), 1000u);

    // The render cannot be written (a folder has its name): clear error, exit 1, and every
    // other output complete.
    fs::create_directories(out + "/bad/render_topdown.png/x");
    r = sh(slam("--rawlog " + raw + "/run1.rawlog --out " + out + "/bad --quiet"));
    EXPECT_EQ(r.code, 1) << r.out;
    EXPECT_NE(r.out.find("render_topdown.png"), std::string::npos) << r.out;
    expectCompleteRun(out + "/bad");
    EXPECT_TRUE(fs::exists(out + "/bad/render_3d.png"));
    EXPECT_NE(readFile(out + "/bad/summary.json").find("\"output_errors\""), std::string::npos);

    // enabled = false: no renders.
    r = sh(slam("--rawlog " + raw + "/run1.rawlog --out " + out +
                "/off --quiet --set "
                "render.enabled=false"));
    ASSERT_EQ(r.code, 0) << r.out;
    EXPECT_FALSE(fs::exists(out + "/off/render_topdown.png"));
}
