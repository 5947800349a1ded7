#include <dekf/app/ExperimentApp.h>
#include <dekf/app/RgbdStudy.h>
#include <dekf/app/SlamApp.h>
#include <dekf/app/Slurm.h>
#include <dekf/backend/DynamicEkfBackend.h>
#include <dekf/core/CommandLine.h>
#include <dekf/core/Gnuplot.h>
#include <dekf/core/Interrupt.h>
#include <dekf/core/Json.h>
#include <dekf/core/Progress.h>
#include <dekf/frontend/RangeBearingFrontend.h>
#include <dekf/simulation/LandmarkSimulator.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <limits>
#include <map>
#include <mutex>
#include <set>
#include <sstream>
#include <thread>

#include "TableText.h"

namespace dekf::app
{
void ExperimentParams::load(const core::Config& cfg, const std::string& s)
{
    DEKF_LOAD(cfg, s, *this, seeds);
    DEKF_LOAD(cfg, s, *this, first_seed);
    moved_counts = cfg.getDoubleList(s, "moved_counts", moved_counts);
    policies = cfg.getList(s, "policies", policies);
    DEKF_LOAD(cfg, s, *this, threads);
    DEKF_LOAD(cfg, s, *this, plot_moved_count);
    DEKF_LOAD(cfg, s, *this, landmark_error_every_steps);
    if (seeds < 1) cfg.fail(s, "seeds", "violates seeds >= 1");
    if (first_seed < 0) cfg.fail(s, "first_seed", "violates first_seed >= 0");
    if (moved_counts.empty()) cfg.fail(s, "moved_counts", "needs at least one value");
    for (double k : moved_counts)
        if (k < 0 || k != std::floor(k))
            cfg.fail(s, "moved_counts", "values must be integers >= 0");
    if (policies.empty()) cfg.fail(s, "policies", "needs at least one policy");
    for (const auto& p : policies)
        if (p != "dynamic" && p != "as_new" && p != "ignore" && p != "naive" && p != "gated")
            cfg.fail(s, "policies",
                     "'" + p + "' is not one of: dynamic, as_new, ignore, naive, gated");
    if (threads < 1 || threads > 64) cfg.fail(s, "threads", "violates 1 <= threads <= 64");
    if (landmark_error_every_steps < 1)
        cfg.fail(s, "landmark_error_every_steps", "violates landmark_error_every_steps >= 1");
}

namespace
{
std::string fmt(double v, int decimals = 3)
{
    return detail::fixedNumber(v, decimals, "n/a");
}

/// Per seed (first_seed .. first_seed + seeds - 1) with both runs at K moved landmarks:
/// f(other) - f(dynamic) in `diff` and f(other) in `other` (finite values only).
template <typename F>
void pairedWithDynamic(const std::vector<ExperimentRow>& rows, const ExperimentParams& ep, int K,
                       const std::string& pol, F f, std::vector<double>& diff,
                       std::vector<double>& other)
{
    for (int s = 0; s < ep.seeds; ++s)
    {
        const ExperimentRow *a = nullptr, *b = nullptr;
        for (const auto& r : rows)
            if (r.seed == ep.first_seed + s && r.moved == K)
            {
                if (r.policy == "dynamic") a = &r;
                if (r.policy == pol) b = &r;
            }
        if (!a || !b || !std::isfinite(f(*a)) || !std::isfinite(f(*b))) continue;
        diff.push_back(f(*b) - f(*a));
        other.push_back(f(*b));
    }
}

double meanLandmarkError(const std::vector<core::LandmarkEstimate>& lms,
                         const core::GroundTruth& gt, double t)
{
    double s = 0;
    size_t n = 0;
    for (const auto& l : lms)
    {
        if (l.cls != core::LandmarkClass::Static || !l.located) continue;
        const auto it = gt.landmarks.find(l.id);
        if (it == gt.landmarks.end()) continue;
        s += (l.p_world - it->second.at(t)).norm();
        ++n;
    }
    return n ? s / n : std::nan("");
}

struct Job
{
    int seed, moved;
};
}  // namespace

namespace
{
/// The 2-D study's parameters from its config (every key checked).
struct StudySetup
{
    ExperimentParams ep;
    sim::LandmarkSimParams sp;
    frontend::RangeBearingParams fp;
    backend::BackendParams bp;
    EvaluationParams evp;
    std::string effective;  ///< config_effective.ini's text
};

StudySetup loadStudy(const std::string& config_path, const std::vector<std::string>& overrides)
{
    const core::Config cfg = core::Config::fromFile(config_path, overrides);
    StudySetup st;
    st.ep.load(cfg, "experiment");
    // kind = rgbd is RgbdStudy's (main() dispatches); read only when given, so that the
    // effective config of the 2-D study is unchanged.
    if (cfg.hasKey("experiment", "kind"))
        cfg.getChoice("experiment", "kind", "paper2d", {"paper2d"});
    cfg.getChoice("simulation", "mode", "landmarks2d", {"landmarks2d"});
    cfg.getInt("simulation", "seed", 1);  // per-run seeds come from [experiment]
    st.sp.load(cfg);
    st.fp.load(cfg, "frontend");
    st.bp.load(cfg, "backend");
    st.evp.load(cfg, "evaluation");
    // The pipeline is fixed here (range_bearing + ekf, no map products).
    cfg.markSectionUsed("pipeline");
    cfg.markSectionUsed("mapping");
    cfg.markSectionUsed("budget");  // dekf-slam's stage budgets: no per-frame report here
    cfg.checkAllUsed();
    st.effective = cfg.effective();
    return st;
}
}  // namespace

std::vector<ExperimentRow> ExperimentApp::run(const std::string& config_path,
                                              const std::string& out_dir,
                                              const std::vector<std::string>& overrides, bool quiet)
{
    const StudySetup st = loadStudy(config_path, overrides);
    ensureWritableDir(out_dir);
    removeStaleTemporaries(out_dir);  // of a study killed before
    core::writeFileAtomic(out_dir + "/config_effective.ini", st.effective);
    const auto wall0 = std::chrono::steady_clock::now();
    auto rows = computeRows(config_path, overrides, st.ep.first_seed, st.ep.seeds, quiet);
    const double wall =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - wall0).count();
    std::string timing = std::to_string(rows.size()) + " runs in " + fmt(wall, 1) +
                         " s wall time on " + std::to_string(st.ep.threads) + " threads";
    if (!interrupted_by_.empty())
    {
        const size_t planned =
            static_cast<size_t>(st.ep.seeds) * st.ep.moved_counts.size() * st.ep.policies.size();
        const std::string what = "interrupted by " + interrupted_by_ + " after " +
                                 std::to_string(rows.size()) + " of " + std::to_string(planned) +
                                 " runs";
        timing = "**Partial study: " + what +
                 ".** The tables and results.csv hold only the (seed, K) pairs whose runs all "
                 "finished; the other runs are not in them. " +
                 timing;
        std::cerr << "dekf-experiment: " << what << "; " << out_dir
                  << "/results.csv and report.md hold the finished (seed, K) pairs\n";
    }
    writeStudy(rows, config_path, overrides, out_dir, timing, quiet);
    if (!quiet)
        std::printf("dekf-experiment: %zu runs in %.1f s; %s/results.csv, %s/report.md\n",
                    rows.size(), wall, out_dir.c_str(), out_dir.c_str());
    return rows;
}

std::vector<ExperimentRow> ExperimentApp::computeRows(const std::string& config_path,
                                                      const std::vector<std::string>& overrides,
                                                      int first_seed, int seeds, bool quiet)
{
    const StudySetup st = loadStudy(config_path, overrides);
    const ExperimentParams& ep = st.ep;
    const auto& sp = st.sp;
    const auto& fp = st.fp;
    const auto& bp = st.bp;
    const auto& evp = st.evp;
    (void)quiet;  // progress is quiet without a terminal (core::Progress)
    std::vector<Job> jobs;
    for (int s = 0; s < seeds; ++s)
        for (double k : ep.moved_counts) jobs.push_back({first_seed + s, static_cast<int>(k)});
    const size_t P = ep.policies.size();
    std::vector<ExperimentRow> rows(jobs.size() * P);
    std::atomic<size_t> next{0}, done{0}, workers_done{0};
    // 1: every policy of the job ran to its end (an interrupted study keeps only these).
    std::vector<std::atomic<int>> job_done(jobs.size());
    for (auto& d : job_done) d = 0;
    interrupted_by_.clear();
    std::mutex err_m;
    std::string first_error;
    core::Progress progress("dekf-experiment", rows.size(), "runs");

    auto work = [&]()
    {
        while (true)
        {
            const size_t j = next++;
            if (j >= jobs.size()) return;
            if (core::interruptRequested()) continue;  // not run
            try
            {
                sim::LandmarkSimParams spj = sp;
                spj.moved_count = jobs[j].moved;
                const auto simres =
                    sim::simulateLandmarks(spj, static_cast<uint64_t>(jobs[j].seed));
                frontend::RangeBearingConverter conv(fp);
                std::vector<core::Step> steps;
                core::Step st;
                for (size_t r = 0; r < simres.records.size(); ++r)
                    if (conv.push(simres.records[r], "simulation record " + std::to_string(r), st))
                        steps.push_back(st);
                for (size_t pi = 0; pi < P; ++pi)
                {
                    backend::BackendParams bpp = bp;
                    bpp.policy = ep.policies[pi];
                    backend::DynamicEkfBackend be;
                    be.setParams(bpp);
                    ExperimentRow& row = rows[j * P + pi];
                    row.seed = jobs[j].seed;
                    row.moved = jobs[j].moved;
                    row.policy = bpp.policy;
                    const bool series = jobs[j].moved == ep.plot_moved_count;
                    std::vector<StepRecord> recs;
                    std::vector<core::StateEvent> events;
                    recs.reserve(steps.size());
                    const auto t0 = std::chrono::steady_clock::now();
                    for (const auto& s : steps)
                    {
                        if (core::interruptRequested()) break;
                        be.process(s);
                        StepRecord rec = makeStepRecord(s, be.robot());
                        if (series)
                        {
                            row.t.push_back(rec.t);
                            row.robot_std_m.push_back(
                                std::sqrt(rec.robot.P(0, 0) + rec.robot.P(1, 1)));
                            if (s.index % static_cast<size_t>(ep.landmark_error_every_steps) == 0)
                                row.landmark_error_t.emplace_back(
                                    rec.t, meanLandmarkError(be.landmarks(), simres.truth, rec.t));
                        }
                        recs.push_back(std::move(rec));
                        for (auto& e : be.takeEvents()) events.push_back(e);
                    }
                    if (core::interruptRequested()) break;  // this job stays unfinished
                    row.runtime_s =
                        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0)
                            .count();
                    row.frames = steps.size();
                    const auto lms = be.landmarks();
                    row.ev = evaluate(recs, lms, events, simres.truth, evp);
                    if (!series) row.ev.robot_error_per_step.clear();
                    row.ev.nees_per_step.clear();
                    const auto st2 = be.stats();
                    row.static_landmarks = st2.static_landmarks;
                    row.dynamic_landmarks = st2.dynamic_landmarks;
                    ++done;
                    if (pi + 1 == P) job_done[j] = 1;
                }
            }
            catch (const std::exception& e)
            {
                std::lock_guard<std::mutex> lk(err_m);
                if (first_error.empty())
                    first_error = "seed " + std::to_string(jobs[j].seed) +
                                  ", K = " + std::to_string(jobs[j].moved) + ": " + errorText(e);
                next = jobs.size();
                return;
            }
        }
    };
    auto worker = [&]()
    {
        work();
        ++workers_done;
    };
    std::vector<std::thread> pool;
    for (int i = 0; i < ep.threads; ++i) pool.emplace_back(worker);
    while (workers_done < pool.size())
    {
        progress.update(done);
        std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    for (auto& th : pool) th.join();
    progress.update(done);
    progress.finish();
    if (!first_error.empty()) throw std::runtime_error(first_error);
    size_t jobs_done = 0;
    for (const auto& d : job_done) jobs_done += d ? 1 : 0;
    if (jobs_done == jobs.size()) return rows;
    // SIGINT/SIGTERM: the rows of the jobs that finished, in the same order.
    interrupted_by_ = core::interruptSignalName();
    std::vector<ExperimentRow> finished;
    for (size_t j = 0; j < jobs.size(); ++j)
        if (job_done[j])
            for (size_t pi = 0; pi < P; ++pi) finished.push_back(std::move(rows[j * P + pi]));
    return finished;
}

void ExperimentApp::writeStudy(const std::vector<ExperimentRow>& rows,
                               const std::string& config_path,
                               const std::vector<std::string>& overrides,
                               const std::string& out_dir, const std::string& timing, bool quiet)
{
    (void)quiet;
    const StudySetup st = loadStudy(config_path, overrides);
    const ExperimentParams& ep = st.ep;
    const size_t P = ep.policies.size();
    // results.csv
    std::ostringstream csv;
    csv << "seed,moved,policy,frames,runtime_s,robot_error_mean_m,robot_error_max_m,"
           "landmark_error_mean_m,landmark_error_unmoved_mean_m,ate_rmse_m,nees_mean,"
           "ingoing_correct,ingoing_wrong,ingoing_expected,ingoing_found,outgoing_correct,"
           "outgoing_wrong,outgoing_expected,outgoing_found,static_landmarks,dynamic_landmarks,"
           "dynamic_evaluated,dynamic_error_mean_m,dynamic_nees_mean\n";
    for (const auto& r : rows)
    {
        char b[512];
        std::snprintf(
            b, sizeof(b),
            "%d,%d,%s,%zu,%.6f,%.6f,%.6f,%.6f,%.6f,%.6f,%.6f,%zu,%zu,%zu,%zu,%zu,%zu,%zu,%zu,%zu,%"
            "zu,%zu,%.6f,%.6f\n",
            r.seed, r.moved, r.policy.c_str(), r.frames, r.runtime_s, r.ev.robot_error_mean_m,
            r.ev.robot_error_max_m, r.ev.landmark_error_mean_m, r.ev.landmark_error_unmoved_mean_m,
            r.ev.ate_rmse_m, r.ev.nees_mean, r.ev.ingoing.correct, r.ev.ingoing.wrong,
            r.ev.ingoing.expected, r.ev.ingoing.found, r.ev.outgoing.correct, r.ev.outgoing.wrong,
            r.ev.outgoing.expected, r.ev.outgoing.found, r.static_landmarks, r.dynamic_landmarks,
            r.ev.dynamic_evaluated, r.ev.dynamic_error_mean_m, r.ev.dynamic_nees_mean);
        csv << b;
    }
    core::writeFileAtomic(out_dir + "/results.csv", csv.str());

    // Aggregates.
    auto select = [&](int k, const std::string& pol, auto f)
    {
        std::vector<double> v;
        for (const auto& r : rows)
            if (r.moved == k && r.policy == pol) v.push_back(f(r));
        return core::sampleStats(v);
    };
    std::ostringstream md;
    md << "# dekf-experiment report\n\n"
       << "Monte Carlo study of the paper's 2D simulation (method.md section 6): " << ep.seeds
       << " seeds (" << ep.first_seed << ".." << ep.first_seed + ep.seeds - 1
       << "), K moved landmarks in {";
    for (size_t i = 0; i < ep.moved_counts.size(); ++i)
        md << (i ? ", " : "") << static_cast<int>(ep.moved_counts[i]);
    md << "}, policies {";
    for (size_t i = 0; i < P; ++i) md << (i ? ", " : "") << ep.policies[i];
    md << "}.\n\n"
       << timing << " (config: `" << config_path << "`).\n\n"
       << "Errors are means over seeds with 95 % confidence half-widths (Student t). Robot error: "
          "mean over steps of the unaligned distance between estimated and true position. "
          "Landmark error: estimated static landmarks against their true position at the end "
          "(each policy's own static set); unmoved: only landmarks that never moved.\n\n";
    md << "| K | policy | robot error [m] | landmark error [m] | unmoved landmark error [m] | ATE "
          "[m] | NEES |\n"
       << "|---|---|---|---|---|---|---|\n";
    for (double kd : ep.moved_counts)
    {
        const int k = static_cast<int>(kd);
        for (const auto& pol : ep.policies)
        {
            const auto re =
                select(k, pol, [](const ExperimentRow& r) { return r.ev.robot_error_mean_m; });
            const auto le =
                select(k, pol, [](const ExperimentRow& r) { return r.ev.landmark_error_mean_m; });
            const auto ue = select(
                k, pol, [](const ExperimentRow& r) { return r.ev.landmark_error_unmoved_mean_m; });
            const auto at = select(k, pol, [](const ExperimentRow& r) { return r.ev.ate_rmse_m; });
            const auto ne = select(k, pol, [](const ExperimentRow& r) { return r.ev.nees_mean; });
            md << "| " << k << " | " << pol << " | " << fmt(re.mean) << " ± " << fmt(re.ci95)
               << " | " << fmt(le.mean) << " ± " << fmt(le.ci95) << " | " << fmt(ue.mean) << " ± "
               << fmt(ue.ci95) << " | " << fmt(at.mean) << " ± " << fmt(at.ci95) << " | "
               << fmt(ne.mean, 2) << " |\n";
        }
    }
    // Paper comparison at the plot K.
    const int K = ep.plot_moved_count;
    const bool has_dyn =
        std::find(ep.policies.begin(), ep.policies.end(), "dynamic") != ep.policies.end();
    if (has_dyn)
    {
        md << "\n## The paper's comparison, K = " << K << "\n\n"
           << "Reduction of the mean error by `dynamic` against each other policy: "
              "1 - mean(dynamic) / mean(other), with a 95 % interval from the per-seed paired "
              "differences. The paper reports 7.85 % (robot) and 27.85 % (landmarks) for K = 4.\n\n"
           << "| against | robot error reduction | landmark error reduction | unmoved landmark "
              "error reduction |\n|---|---|---|---|\n";
        for (const auto& pol : ep.policies)
        {
            if (pol == "dynamic") continue;
            auto reduction = [&](auto f)
            {
                std::vector<double> diff, other;
                pairedWithDynamic(rows, ep, K, pol, f, diff, other);
                const auto d = core::sampleStats(diff);
                const auto o = core::sampleStats(other);
                if (o.n == 0 || o.mean == 0) return std::string("n/a");
                return fmt(100.0 * d.mean / o.mean, 1) + " % ± " + fmt(100.0 * d.ci95 / o.mean, 1) +
                       " %";
            };
            md << "| " << pol << " | "
               << reduction([](const ExperimentRow& r) { return r.ev.robot_error_mean_m; }) << " | "
               << reduction([](const ExperimentRow& r) { return r.ev.landmark_error_mean_m; })
               << " | "
               << reduction([](const ExperimentRow& r)
                            { return r.ev.landmark_error_unmoved_mean_m; })
               << " |\n";
        }
    }
    // Issue 14: the paired comparison at every K, the worst seed and the consistency figures.
    if (has_dyn)
    {
        md << "\n## `dynamic` against each policy at every K\n\n"
           << "Mean of the per-seed paired difference other - dynamic (positive: `dynamic` has "
              "the lower error) with its 95 % interval (Student t); the verdict is `better` or "
              "`worse` when the interval excludes zero, else `same`.\n\n"
           << "| K | against | robot error diff [m] | verdict | landmark error diff [m] | "
              "verdict |\n|---|---|---|---|---|---|\n";
        for (double kd : ep.moved_counts)
        {
            const int k = static_cast<int>(kd);
            for (const auto& pol : ep.policies)
            {
                if (pol == "dynamic") continue;
                auto paired = [&](auto f)
                {
                    std::vector<double> diff, other;
                    pairedWithDynamic(rows, ep, k, pol, f, diff, other);
                    const auto d = core::sampleStats(diff);
                    const char* verdict = d.n < 2               ? "n/a"
                                          : d.mean - d.ci95 > 0 ? "better"
                                          : d.mean + d.ci95 < 0 ? "worse"
                                                                : "same";
                    return fmt(d.mean) + " ± " + fmt(d.ci95) + " | " + verdict;
                };
                md << "| " << k << " | " << pol << " | "
                   << paired([](const ExperimentRow& r) { return r.ev.robot_error_mean_m; })
                   << " | "
                   << paired([](const ExperimentRow& r) { return r.ev.landmark_error_mean_m; })
                   << " |\n";
            }
        }
    }
    const double kNaN = std::numeric_limits<double>::quiet_NaN();
    md << "\n## Worst seed and consistency\n\n"
       << "Worst seed: the largest robot error over the seeds against their median. NEES: robot "
          "(pose dimension), mean over steps and seeds, and dynamic landmarks (landmark "
          "dimension) at the end of each run. Pooled: the mean over all N dynamic landmarks, "
          "against the band chi-square(N d) / N, which holds only if they were independent. "
          "By run: the mean over the R runs of each run's mean, against chi-square(R d) / R. "
          "The landmarks of one run share the robot's error, so the runs are the independent "
          "samples (Bar-Shalom's Monte Carlo runs): the band by run is the valid test, and "
          "it is conservative when the landmarks of a run are less than fully correlated.\n\n"
       << "| K | policy | median robot error [m] | worst seed | worst / median | robot NEES | "
          "dynamic landmarks | dynamic NEES, pooled | band | runs | dynamic NEES, by run | "
          "band |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n";
    for (double kd : ep.moved_counts)
    {
        const int k = static_cast<int>(kd);
        for (const auto& pol : ep.policies)
        {
            std::vector<std::pair<double, int>> err;
            double nees_sum = 0, dyn_sum = 0, run_sum = 0;
            size_t nees_n = 0, dyn_n = 0, run_n = 0;
            constexpr int ldim = 2;  // the 2-D study: range-bearing landmarks
            for (const auto& r : rows)
            {
                if (r.moved != k || r.policy != pol) continue;
                err.emplace_back(r.ev.robot_error_mean_m, r.seed);
                if (std::isfinite(r.ev.nees_mean)) nees_sum += r.ev.nees_mean, ++nees_n;
                dyn_sum += r.ev.dynamic_nees_sum;
                dyn_n += r.ev.dynamic_evaluated;
                if (r.ev.dynamic_evaluated) run_sum += r.ev.dynamic_nees_mean, ++run_n;
            }
            if (err.empty()) continue;
            std::sort(err.begin(), err.end());
            const size_t m = err.size();
            const double median =
                m % 2 ? err[m / 2].first : 0.5 * (err[m / 2 - 1].first + err[m / 2].first);
            md << "| " << k << " | " << pol << " | " << fmt(median) << " | " << err.back().second
               << " (" << fmt(err.back().first) << " m) | "
               << fmt(median > 0 ? err.back().first / median : kNaN, 2) << " | "
               << fmt(nees_n ? nees_sum / static_cast<double>(nees_n) : kNaN, 2) << " | " << dyn_n
               << " | ";
            // The mean of n chi-square(ldim) samples and its 95 % band.
            auto meanAndBand = [&](double sum, size_t n)
            {
                if (!n) return std::string("- | -");
                const double nn = static_cast<double>(n), dof = nn * ldim;
                return fmt(sum / nn, 2) + " | " + fmt(core::chi2Quantile(0.025, dof) / nn, 2) +
                       " - " + fmt(core::chi2Quantile(0.975, dof) / nn, 2);
            };
            md << meanAndBand(dyn_sum, dyn_n) << " | " << run_n << " | "
               << meanAndBand(run_sum, run_n) << " |\n";
        }
    }
    // Detection quality.
    md << "\n## Change detection (runs with K > 0)\n\n| policy | ingoing precision | ingoing "
          "recall | outgoing precision | outgoing recall |\n|---|---|---|---|---|\n";
    for (const auto& pol : ep.policies)
    {
        if (pol == "naive" || pol == "gated") continue;  // no change detection
        DetectionCounts in, out;
        for (const auto& r : rows)
            if (r.policy == pol && r.moved > 0)
            {
                in.correct += r.ev.ingoing.correct;
                in.wrong += r.ev.ingoing.wrong;
                in.expected += r.ev.ingoing.expected;
                in.found += r.ev.ingoing.found;
                out.correct += r.ev.outgoing.correct;
                out.wrong += r.ev.outgoing.wrong;
                out.expected += r.ev.outgoing.expected;
                out.found += r.ev.outgoing.found;
            }
        md << "| " << pol << " | " << fmt(in.precision()) << " (" << in.correct << "/"
           << in.correct + in.wrong << ") | " << fmt(in.recall()) << " (" << in.found << "/"
           << in.expected << ") | " << fmt(out.precision()) << " (" << out.correct << "/"
           << out.correct + out.wrong << ") | " << fmt(out.recall()) << " (" << out.found << "/"
           << out.expected << ") |\n";
    }
    // False alarms on the static world.
    {
        size_t fa = 0, runs = 0;
        for (const auto& r : rows)
            if (r.moved == 0 && r.policy != "naive" && r.policy != "gated")
            {
                fa += r.ev.ingoing.wrong + r.ev.outgoing.wrong;
                ++runs;
            }
        md << "\nFalse detections in static worlds (K = 0, all policies but naive and gated): "
           << fa << " in " << runs << " runs.\n";
    }

    // Plots (none when an interrupted study finished no run).
    const std::string pd = out_dir;
    std::vector<std::string> plots;
    if (!rows.empty())
    {
        // Time series averaged over seeds, by step index.
        std::map<std::string, std::vector<std::vector<double>>> err, sd;
        std::map<std::string, std::map<double, std::vector<double>>> lerr;
        std::vector<double> tgrid;
        for (const auto& r : rows)
        {
            if (r.moved != K) continue;
            auto& e = err[r.policy];
            auto& s = sd[r.policy];
            if (e.size() < r.t.size()) e.resize(r.t.size());
            if (s.size() < r.t.size()) s.resize(r.t.size());
            if (tgrid.size() < r.t.size()) tgrid = r.t;
            for (size_t i = 0; i < r.t.size(); ++i)
            {
                if (i < r.ev.robot_error_per_step.size() &&
                    std::isfinite(r.ev.robot_error_per_step[i]))
                    e[i].push_back(r.ev.robot_error_per_step[i]);
                s[i].push_back(r.robot_std_m[i]);
            }
            for (const auto& [t, v] : r.landmark_error_t)
                if (std::isfinite(v)) lerr[r.policy][t].push_back(v);
        }
        const double tstart = tgrid.empty() ? 0.0 : tgrid.front();
        auto writeSeries = [&](const std::string& name,
                               const std::map<std::string, std::vector<std::vector<double>>>& m)
        {
            std::ostringstream f;
            f << "# t";
            for (const auto& pol : ep.policies) f << " " << pol;
            f << "\n";
            for (size_t i = 0; i < tgrid.size(); i += 5)
            {
                f << tgrid[i] - tstart;
                for (const auto& pol : ep.policies)
                {
                    const auto it = m.find(pol);
                    double v = std::nan("");
                    if (it != m.end() && i < it->second.size() && !it->second[i].empty())
                        v = core::sampleStats(it->second[i]).mean;
                    f << " " << (std::isfinite(v) ? std::to_string(v) : "NaN");
                }
                f << "\n";
            }
            core::writeFileAtomic(pd + "/" + name + ".dat", f.str());
        };
        writeSeries("robot_error_time", err);
        writeSeries("robot_std_time", sd);
        {
            std::ostringstream f;
            f << "# t";
            for (const auto& pol : ep.policies) f << " " << pol;
            f << "\n";
            std::set<double> ts;
            for (const auto& [pol, m] : lerr)
                for (const auto& [t, v] : m) ts.insert(t);
            for (double t : ts)
            {
                f << t - tstart;
                for (const auto& pol : ep.policies)
                {
                    double v = std::nan("");
                    auto it = lerr.find(pol);
                    if (it != lerr.end() && it->second.count(t))
                        v = core::sampleStats(it->second.at(t)).mean;
                    f << " " << (std::isfinite(v) ? std::to_string(v) : "NaN");
                }
                f << "\n";
            }
            core::writeFileAtomic(pd + "/landmark_error_time.dat", f.str());
        }
        {
            std::ostringstream f;
            f << "# K";
            for (const auto& pol : ep.policies)
                f << " " << pol << "_robot " << pol << "_robot_ci " << pol << "_lm " << pol
                  << "_lm_ci";
            f << "\n";
            for (double kd : ep.moved_counts)
            {
                const int k = static_cast<int>(kd);
                f << k;
                for (const auto& pol : ep.policies)
                {
                    const auto re = select(
                        k, pol, [](const ExperimentRow& r) { return r.ev.robot_error_mean_m; });
                    const auto le = select(
                        k, pol, [](const ExperimentRow& r) { return r.ev.landmark_error_mean_m; });
                    f << " " << re.mean << " " << re.ci95 << " " << le.mean << " " << le.ci95;
                }
                f << "\n";
            }
            core::writeFileAtomic(pd + "/errors_vs_k.dat", f.str());
        }
        const bool have_k = std::any_of(ep.moved_counts.begin(), ep.moved_counts.end(),
                                        [&](double k) { return static_cast<int>(k) == K; });
        if (!have_k)
            md << "\nNo time-series figures: plot_moved_count = " << K
               << " is not among moved_counts.\n";
        if (core::gnuplotAvailable() && have_k)
        {
            auto series =
                [&](const std::string& name, const std::string& title, const std::string& ylabel)
            {
                std::ostringstream gp;
                gp << "set terminal pngcairo noenhanced size 1000,600\nset output '" << pd << "/"
                   << name << ".png'\n"
                   << "set title '" << title << "'\nset xlabel 'time [s]'\nset ylabel '" << ylabel
                   << "'\nset grid\nset key top left\n"
                   << "set datafile missing 'NaN'\nplot ";
                for (size_t i = 0; i < P; ++i)
                    gp << (i ? ", " : "") << "'" << pd << "/" << name << ".dat' using 1:" << i + 2
                       << " with lines lw 2 title '" << ep.policies[i] << "'";
                gp << "\n";
                core::runGnuplot(gp.str(), pd + "/" + name + ".gp", pd + "/" + name + ".png");
                plots.push_back(name + ".png");
            };
            const std::string kk = " (K = " + std::to_string(K) + ", mean over seeds)";
            series("robot_error_time", "robot location error" + kk, "error [m]");
            series("robot_std_time", "robot position standard deviation" + kk,
                   "sqrt(var x + var y) [m]");
            series("landmark_error_time", "static landmark error" + kk, "mean error [m]");
        }
        if (core::gnuplotAvailable())
        {
            std::ostringstream gp;
            gp << "set terminal pngcairo noenhanced size 1200,500\nset output '" << pd
               << "/errors_vs_k.png'\n"
               << "set multiplot layout 1,2\nset grid\nset xlabel 'number of moved landmarks "
                  "K'\nset key top left\n"
               << "set title 'robot error'\nset ylabel 'mean error [m]'\nplot ";
            for (size_t i = 0; i < P; ++i)
                gp << (i ? ", " : "") << "'" << pd << "/errors_vs_k.dat' using ($1+" << (0.08 * i)
                   << "):" << 2 + 4 * i << ":" << 3 + 4 * i << " with yerrorlines lw 2 title '"
                   << ep.policies[i] << "'";
            gp << "\nset title 'static landmark error'\nplot ";
            for (size_t i = 0; i < P; ++i)
                gp << (i ? ", " : "") << "'" << pd << "/errors_vs_k.dat' using ($1+" << (0.08 * i)
                   << "):" << 4 + 4 * i << ":" << 5 + 4 * i << " with yerrorlines lw 2 title '"
                   << ep.policies[i] << "'";
            gp << "\nunset multiplot\n";
            core::runGnuplot(gp.str(), pd + "/errors_vs_k.gp", pd + "/errors_vs_k.png");
            plots.push_back("errors_vs_k.png");
        }
    }
    md << "\n## Figures\n\n";
    if (rows.empty())
        md << "No figures: no run finished.\n";
    else if (plots.empty())
        md << "gnuplot was not found: no figures (the .dat files hold the data).\n";
    for (const auto& p : plots) md << "![" << p << "](" << p << ")\n\n";
    core::writeFileAtomic(out_dir + "/report.md", md.str());
}

namespace
{
// A block's rows, exactly: doubles as C99 hexadecimal floats (nan and inf as such).
using detail::exactNumber;

void putSeries(std::ostringstream& o, const char* name, const std::vector<double>& v)
{
    o << name << " " << v.size();
    for (double x : v) o << " " << exactNumber(x);
    o << "\n";
}

std::string rowsText(const std::vector<ExperimentRow>& rows)
{
    std::ostringstream o;
    for (const auto& r : rows)
    {
        const auto& e = r.ev;
        o << "row " << r.seed << " " << r.moved << " " << r.policy << " " << r.frames << " "
          << exactNumber(r.runtime_s) << " " << e.matched_steps << " "
          << exactNumber(e.robot_error_mean_m) << " " << exactNumber(e.robot_error_max_m) << " "
          << exactNumber(e.ate_rmse_m) << " " << exactNumber(e.rpe_trans_m) << " "
          << exactNumber(e.nees_mean) << " " << e.nees_steps << " "
          << exactNumber(e.landmark_error_mean_m) << " " << e.landmarks_evaluated << " "
          << exactNumber(e.landmark_error_unmoved_mean_m) << " " << e.moved_landmarks << " "
          << e.dynamic_evaluated << " " << exactNumber(e.dynamic_error_mean_m) << " "
          << exactNumber(e.dynamic_nees_sum) << " " << exactNumber(e.dynamic_nees_mean);
        for (const auto* d : {&e.ingoing, &e.outgoing})
            o << " " << d->correct << " " << d->wrong << " " << d->expected << " " << d->found;
        o << " " << r.static_landmarks << " " << r.dynamic_landmarks << "\n";
        putSeries(o, "robot_error_per_step", e.robot_error_per_step);
        putSeries(o, "t", r.t);
        putSeries(o, "robot_std_m", r.robot_std_m);
        std::vector<double> le;
        for (const auto& [t, v] : r.landmark_error_t)
        {
            le.push_back(t);
            le.push_back(v);
        }
        putSeries(o, "landmark_error_t", le);
    }
    return o.str();
}

/// Reads what rowsText wrote; throws naming `file` and the line.
std::vector<ExperimentRow> parseRows(std::istream& in, const std::string& file, size_t line_no)
{
    std::vector<ExperimentRow> rows;
    std::string line;
    auto fail = [&](const std::string& what)
    {
        throw std::runtime_error(file + " line " + std::to_string(line_no) + ": " + what +
                                 " (a block written by another version, or damaged)");
    };
    auto number = [&](std::istringstream& is, double& v)
    {
        std::string tok;
        if (!(is >> tok)) fail("missing value");
        char* end = nullptr;
        v = std::strtod(tok.c_str(), &end);
        if (end != tok.c_str() + tok.size()) fail("'" + tok + "' is not a number");
    };
    auto count = [&](std::istringstream& is, size_t& v)
    {
        long long x = -1;
        if (!(is >> x) || x < 0) fail("missing or negative count");
        v = static_cast<size_t>(x);
    };
    auto series = [&](const char* name, std::vector<double>& v)
    {
        ++line_no;
        if (!std::getline(in, line)) fail(std::string("missing line '") + name + "'");
        std::istringstream is(line);
        std::string tag;
        size_t n = 0;
        if (!(is >> tag) || tag != name) fail(std::string("expected '") + name + "'");
        count(is, n);
        if (n > 100'000'000) fail("series too long");
        v.resize(n);
        for (auto& x : v) number(is, x);
    };
    while (true)
    {
        ++line_no;
        if (!std::getline(in, line)) break;
        if (line.empty()) continue;
        std::istringstream is(line);
        std::string tag;
        ExperimentRow r;
        auto& e = r.ev;
        if (!(is >> tag >> r.seed >> r.moved >> r.policy) || tag != "row") fail("expected a row");
        count(is, r.frames);
        number(is, r.runtime_s);
        count(is, e.matched_steps);
        number(is, e.robot_error_mean_m);
        number(is, e.robot_error_max_m);
        number(is, e.ate_rmse_m);
        number(is, e.rpe_trans_m);
        number(is, e.nees_mean);
        count(is, e.nees_steps);
        number(is, e.landmark_error_mean_m);
        count(is, e.landmarks_evaluated);
        number(is, e.landmark_error_unmoved_mean_m);
        count(is, e.moved_landmarks);
        count(is, e.dynamic_evaluated);
        number(is, e.dynamic_error_mean_m);
        number(is, e.dynamic_nees_sum);
        number(is, e.dynamic_nees_mean);
        for (auto* d : {&e.ingoing, &e.outgoing})
        {
            count(is, d->correct);
            count(is, d->wrong);
            count(is, d->expected);
            count(is, d->found);
        }
        count(is, r.static_landmarks);
        count(is, r.dynamic_landmarks);
        series("robot_error_per_step", e.robot_error_per_step);
        series("t", r.t);
        series("robot_std_m", r.robot_std_m);
        std::vector<double> le;
        series("landmark_error_t", le);
        if (le.size() % 2) fail("landmark_error_t has an odd count");
        for (size_t i = 0; i + 1 < le.size(); i += 2)
            r.landmark_error_t.emplace_back(le[i], le[i + 1]);
        rows.push_back(std::move(r));
    }
    return rows;
}

std::string blockFile(const std::string& out_dir, int block)
{
    char b[32];
    std::snprintf(b, sizeof(b), "block_%04d.rows", block);
    return out_dir + "/blocks/" + b;
}

/// What decides a block's rows: the parameters in effect (FNV-1a 64, 16 hex digits) but
/// [experiment] threads, which changes only the speed.
std::string studyKey(const std::string& effective, int block_seeds)
{
    std::istringstream in(effective);
    std::string line, section, text;
    while (std::getline(in, line))
    {
        if (!line.empty() && line[0] == '[') section = line;
        if (section == "[experiment]" && line.rfind("threads", 0) == 0) continue;
        text += line + "\n";
    }
    text += "block_seeds " + std::to_string(block_seeds);
    return core::fnv1aHex(text);
}
}  // namespace

int ExperimentApp::blockCount(int seeds, int block_seeds)
{
    return (seeds + block_seeds - 1) / block_seeds;
}

void ExperimentApp::runBlock(const std::string& config_path, const std::string& out_dir,
                             const std::vector<std::string>& overrides, int block, int block_seeds,
                             bool quiet)
{
    const StudySetup st = loadStudy(config_path, overrides);
    if (block_seeds < 1) throw std::runtime_error("--block-seeds must be >= 1");
    const int blocks = blockCount(st.ep.seeds, block_seeds);
    if (block < 0 || block >= blocks)
        throw std::runtime_error("--seed-block " + std::to_string(block) + ": the study's " +
                                 std::to_string(st.ep.seeds) + " seeds in blocks of " +
                                 std::to_string(block_seeds) + " make blocks 0.." +
                                 std::to_string(blocks - 1));
    ensureWritableDir(out_dir + "/blocks");
    const std::string file = blockFile(out_dir, block);
    std::error_code ec;
    std::filesystem::remove(file, ec);  // an old block would describe rows about to be redone
    const int first = st.ep.first_seed + block * block_seeds;
    const int n = std::min(block_seeds, st.ep.first_seed + st.ep.seeds - first);
    const auto wall0 = std::chrono::steady_clock::now();
    const auto rows = computeRows(config_path, overrides, first, n, quiet);
    const double wall =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - wall0).count();
    if (!interrupted_by_.empty())
    {
        // A block is whole or absent: the merge job names it missing and a rerun redoes it.
        std::cerr << "dekf-experiment: block " << block << " interrupted by " << interrupted_by_
                  << ": no " << file << " written\n";
        return;
    }
    core::writeFileAtomic(file, "dekf-experiment block " + std::to_string(block) + " key " +
                                    studyKey(st.effective, block_seeds) + " wall_s " +
                                    exactNumber(wall) + "\n" + rowsText(rows));
    if (!quiet)
        std::printf("dekf-experiment: block %d (seeds %d..%d): %zu runs in %.1f s; %s\n", block,
                    first, first + n - 1, rows.size(), wall, file.c_str());
}

std::vector<ExperimentRow> ExperimentApp::mergeBlocks(const std::string& config_path,
                                                      const std::string& out_dir,
                                                      const std::vector<std::string>& overrides,
                                                      int block_seeds, bool quiet)
{
    const StudySetup st = loadStudy(config_path, overrides);
    if (block_seeds < 1) throw std::runtime_error("--block-seeds must be >= 1");
    const int blocks = blockCount(st.ep.seeds, block_seeds);
    const std::string key = studyKey(st.effective, block_seeds);
    std::vector<ExperimentRow> rows;
    std::vector<std::string> missing;
    double wall = 0;
    for (int b = 0; b < blocks; ++b)
    {
        const std::string file = blockFile(out_dir, b);
        std::ifstream in(file);
        std::string header;
        if (!in || !std::getline(in, header))
        {
            missing.push_back(std::to_string(b) + " (no " + file + ")");
            continue;
        }
        std::istringstream hs(header);
        std::string w1, w2, w3, k, w4, ws;
        int bb = -1;
        if (!(hs >> w1 >> w2 >> bb >> w3 >> k >> w4 >> ws) || bb != b || k != key)
        {
            missing.push_back(std::to_string(b) + " (" + file + " is of other parameters)");
            continue;
        }
        wall += std::strtod(ws.c_str(), nullptr);
        auto part = parseRows(in, file, 1);
        for (auto& r : part) rows.push_back(std::move(r));
    }
    if (!missing.empty())
    {
        std::string list;
        for (const auto& m : missing) list += (list.empty() ? "" : ", ") + m;
        throw std::runtime_error(std::to_string(missing.size()) + " of " + std::to_string(blocks) +
                                 " seed blocks have no rows (task failed, killed, cancelled or "
                                 "not run; its log says why): " +
                                 list);
    }
    ensureWritableDir(out_dir);
    removeStaleTemporaries(out_dir);
    core::writeFileAtomic(out_dir + "/config_effective.ini", st.effective);
    const std::string timing = std::to_string(rows.size()) + " runs in " + fmt(wall, 1) +
                               " s of task wall time, summed over " + std::to_string(blocks) +
                               " seed blocks of " + std::to_string(block_seeds) +
                               " seeds (cluster tasks)";
    writeStudy(rows, config_path, overrides, out_dir, timing, quiet);
    if (!quiet)
        std::printf(
            "dekf-experiment: merged %d seed blocks, %zu runs; %s/results.csv, "
            "%s/report.md\n",
            blocks, rows.size(), out_dir.c_str(), out_dir.c_str());
    return rows;
}

int ExperimentApp::submit(const core::CommandLine& cl)
{
    const StudySetup st = loadStudy(cl.get("config"), cl.getAll("set"));
    const int block_seeds = static_cast<int>(cl.getInt("block-seeds", 5));
    if (block_seeds < 1)
        throw core::CommandLineError("option --block-seeds " + cl.get("block-seeds") +
                                     ": must be >= 1");
    SlurmOptions opt = SlurmOptions::fromCommandLine(cl);
    if (!cl.has("slurm-cpus")) opt.cpus = st.ep.threads;  // the study's threads per task
    ensureWritableDir(cl.get("out"));
    std::vector<std::string> args = {selfExecutable()};
    for (auto& a : cl.argumentsOf({"config", "out", "set", "quiet"})) args.push_back(a);
    args.push_back("--block-seeds");
    args.push_back(std::to_string(block_seeds));
    auto task = args, merge = args;
    task.push_back("--seed-block");
    task.push_back("{TASK}");
    merge.push_back("--merge-blocks");
    const int blocks = blockCount(st.ep.seeds, block_seeds);
    const SlurmSubmission sub = submitToSlurm(opt, "dekf-experiment", static_cast<size_t>(blocks),
                                              task, merge, cl.get("out") + "/slurm");
    if (!cl.has("quiet") || opt.wait)
        std::printf(
            "dekf-experiment: submitted job array %s (%d tasks of %d seeds) and merge job "
            "%s after it; scripts and logs in %s; study in %s/results.csv\n",
            sub.array_job.c_str(), blocks, block_seeds, sub.merge_job.c_str(), sub.folder.c_str(),
            cl.get("out").c_str());
    return slurmExitStatus("dekf-experiment", sub, opt.wait);
}

int ExperimentApp::main(int argc, const char* const* argv)
{
    try
    {
        core::CommandLine cl(
            "dekf-experiment",
            "Monte Carlo study: the 2-D paper study over seeds, policies and moved landmarks, or "
            "with [experiment] kind = rgbd the RGB-D study over random scenes and policies.");
        cl.addOption("config", "FILE.ini", "study configuration", true);
        cl.addOption("out", "DIR",
                     "output folder (created; required for the 2-D study; RGB-D study default: "
                     "results/<config stem>)");
        cl.addOption("set", "section.key=value", "override an INI key", false, true);
        cl.addFlag("quiet", "print nothing but errors");
        cl.addFlag("resume",
                   "RGB-D study: do not run again the runs an earlier study into the same --out "
                   "finished with the same parameters (runs/seed_N/POLICY/study_row)");
        cl.addFlag("slurm",
                   "2-D study: submit it to Slurm as a job array of seed blocks (each into "
                   "DIR/blocks/) and a merge job that writes results.csv and report.md after "
                   "them; job scripts and logs in DIR/slurm/");
        cl.addOption("block-seeds", "N", "seeds per block of --slurm (default 5)");
        cl.addOption("seed-block", "B",
                     "run only seed block B (0-based) into DIR/blocks/ (what a Slurm task runs)");
        cl.addFlag("merge-blocks",
                   "run nothing; write the study from DIR/blocks/ (what the merge job runs)");
        SlurmOptions::addOptions(cl);
        if (!cl.parse(argc, argv)) return 0;
        const int modes = (cl.has("slurm") ? 1 : 0) + (cl.has("seed-block") ? 1 : 0) +
                          (cl.has("merge-blocks") ? 1 : 0);
        if (modes > 1)
            throw core::CommandLineError(
                "options --slurm, --seed-block and --merge-blocks exclude each other");
        core::installInterruptHandlers();  // SIGINT/SIGTERM: the finished runs are written
        const auto peek = core::Config::fromFile(cl.get("config"), cl.getAll("set"));
        if (RgbdStudy::selected(peek))
        {
            if (modes > 0)
                throw core::CommandLineError(
                    "options --slurm, --seed-block and --merge-blocks are for the 2-D study; the "
                    "RGB-D study ([experiment] kind = rgbd) runs on one machine");
            const std::string out =
                cl.has("out")
                    ? cl.get("out")
                    : "results/" + std::filesystem::path(cl.get("config")).stem().string();
            const auto rows = RgbdStudy().run(cl.get("config"), out, cl.getAll("set"),
                                              cl.has("quiet"), cl.has("resume"));
            size_t failed = 0;
            for (const auto& r : rows)
                if (!r.ok && !r.not_run)
                {
                    if (failed == 0)
                        std::cerr << "dekf-experiment: error: seed " << r.seed << ", " << r.policy
                                  << ": " << r.error << "\n";
                    ++failed;
                }
            size_t partial = 0;
            for (const auto& r : rows)
                if (r.ok && !r.fig.input_complete)
                {
                    if (partial++ == 0)
                        std::cerr << "dekf-experiment: warning: seed " << r.seed << ", " << r.policy
                                  << ": partial input: " << r.error << "\n";
                }
            if (partial)
                std::cerr << "dekf-experiment: " << partial << " of " << rows.size()
                          << " runs read only part of their rawlog (status \"partial\" in " << out
                          << "/results.csv)\n";
            if (failed)
            {
                std::cerr << "dekf-experiment: " << failed << " of " << rows.size()
                          << " runs failed (see " << out << "/results.csv)\n";
                return 1;
            }
            if (core::interruptRequested()) return 128 + core::interruptSignal();
            return partial ? kExitPartialInput : 0;
        }
        if (cl.has("resume"))
            throw core::CommandLineError(
                "option --resume is for the RGB-D study ([experiment] kind = rgbd); a 2-D study "
                "is run again whole (its seed blocks, --seed-block, are the unit to redo)");
        if (!cl.has("out"))
            throw core::CommandLineError("missing required option --out\n" + cl.usage());
        const int block_seeds = static_cast<int>(cl.getInt("block-seeds", 5));
        if (cl.has("slurm")) return submit(cl);
        if (cl.has("seed-block"))
            runBlock(cl.get("config"), cl.get("out"), cl.getAll("set"),
                     static_cast<int>(cl.getInt("seed-block", 0)), block_seeds, cl.has("quiet"));
        else if (cl.has("merge-blocks"))
            mergeBlocks(cl.get("config"), cl.get("out"), cl.getAll("set"), block_seeds,
                        cl.has("quiet"));
        else
            run(cl.get("config"), cl.get("out"), cl.getAll("set"), cl.has("quiet"));
        return interrupted_by_.empty() ? 0 : 128 + core::interruptSignal();
    }
    catch (const std::exception& e)
    {
        std::cerr << "dekf-experiment: error: " << errorText(e) << "\n";
        return 1;
    }
}
}  // namespace dekf::app
