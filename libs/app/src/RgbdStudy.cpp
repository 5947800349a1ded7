#include <dekf/app/RgbdStudy.h>
#include <dekf/core/GroundTruth.h>
#include <dekf/core/Interrupt.h>
#include <dekf/core/Json.h>
#include <dekf/core/Progress.h>
#include <dekf/core/Trajectory.h>
#include "TableText.h"
#ifdef DEKF_HAVE_RGBD_SIM
#include <dekf/simulation/rgbd/RgbdSimulator.h>
#endif

#include <algorithm>
#include <array>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>
#include <mutex>
#include <set>
#include <shared_mutex>
#include <sstream>
#include <stdexcept>
#include <streambuf>
#include <thread>

namespace fs = std::filesystem;

namespace dekf::app
{
namespace
{
constexpr const char* kSection = "experiment";
/// Scene-config overrides in the study ini: `section.key = value` lines.
constexpr const char* kSceneSection = "scene_overrides";
const std::vector<std::string> kPolicies = {"dynamic", "gated", "as_new", "ignore", "naive"};

std::string resolve(const std::string& base_dir, const std::string& p)
{
    if (p.empty() || fs::path(p).is_absolute() || base_dir.empty()) return p;
    return (fs::path(base_dir) / p).lexically_normal().string();
}

std::string num(double v, int decimals = 6)
{
    return detail::fixedNumber(v, decimals, "");
}
std::string fmt(double v, int decimals = 4)
{
    return detail::fixedNumber(v, decimals, "n/a");
}

using detail::csvQuote;
using detail::exactNumber;
using detail::mdCell;

double ratio(size_t a, size_t b)
{
    return b ? static_cast<double>(a) / static_cast<double>(b)
             : std::numeric_limits<double>::quiet_NaN();
}

/// Counts of one policy summed over its successful runs (pooled ratios: sum, then divide).
struct Pooled
{
    DetectionCounts in, out;
    ObjectDetectionCounts in_obj, out_obj;
    size_t false_dynamic = 0, runs = 0, failed = 0, not_run = 0, ate_over_limit = 0;
    double ate_max = std::numeric_limits<double>::quiet_NaN();
    std::vector<double> ate, lm, cont, fdo, nees;
    std::vector<double> nees_pos, nees_rot, lm_nees;  ///< robot position, rotation; landmarks
    double dyn_nees_sum = 0;
    size_t dyn_n = 0;
    double dyn_upd_sum = 0;  ///< dynamic landmarks after each update (RGB-D with the scene)
    size_t dyn_upd = 0;
    std::vector<double> dyn_upd_runs;  ///< each run's mean NEES per update (runs with updates)
    /// The same over the updates on objects that really changed, and over the others (the
    /// landmarks declared dynamic on surfaces that never changed).
    std::vector<double> dyn_upd_runs_changed, dyn_upd_runs_unchanged;
    int pose_dim = 3;
    void add(const RgbdStudyRow& r, double ate_limit)
    {
        if (r.not_run)
        {
            ++not_run;
            return;
        }
        if (!r.ok)
        {
            ++failed;
            return;
        }
        const auto& f = r.fig;
        ++runs;
        auto sum = [](DetectionCounts& a, const DetectionCounts& b)
        {
            a.correct += b.correct;
            a.wrong += b.wrong;
            a.expected += b.expected;
            a.found += b.found;
        };
        auto sumo = [](ObjectDetectionCounts& a, const ObjectDetectionCounts& b)
        {
            a.expected += b.expected;
            a.found += b.found;
            a.declared += b.declared;
            a.declared_wrong += b.declared_wrong;
        };
        sum(in, f.ingoing);
        sum(out, f.outgoing);
        sumo(in_obj, f.ingoing_objects);
        sumo(out_obj, f.outgoing_objects);
        false_dynamic += f.false_dynamic_objects;
        fdo.push_back(static_cast<double>(f.false_dynamic_objects));
        if (std::isfinite(f.ate_rmse_m))
        {
            ate.push_back(f.ate_rmse_m);
            if (!(ate_max >= f.ate_rmse_m)) ate_max = f.ate_rmse_m;
            if (f.ate_rmse_m > ate_limit) ++ate_over_limit;
        }
        if (std::isfinite(f.landmark_error_mean_m)) lm.push_back(f.landmark_error_mean_m);
        if (std::isfinite(f.map_contamination)) cont.push_back(f.map_contamination);
        if (std::isfinite(f.nees_mean)) nees.push_back(f.nees_mean);
        if (std::isfinite(f.nees_position_mean)) nees_pos.push_back(f.nees_position_mean);
        if (std::isfinite(f.nees_rotation_mean)) nees_rot.push_back(f.nees_rotation_mean);
        if (std::isfinite(f.landmark_nees_mean)) lm_nees.push_back(f.landmark_nees_mean);
        dyn_nees_sum += f.dynamic_nees_sum;
        dyn_upd_sum += f.dynamic_update_nees_sum;
        dyn_upd += f.dynamic_updates;
        if (f.dynamic_updates)
            dyn_upd_runs.push_back(f.dynamic_update_nees_sum /
                                   static_cast<double>(f.dynamic_updates));
        if (f.dynamic_updates_on_changed)
            dyn_upd_runs_changed.push_back(f.dynamic_update_nees_on_changed_sum /
                                           static_cast<double>(f.dynamic_updates_on_changed));
        if (f.dynamic_updates > f.dynamic_updates_on_changed)
            dyn_upd_runs_unchanged.push_back(
                (f.dynamic_update_nees_sum - f.dynamic_update_nees_on_changed_sum) /
                static_cast<double>(f.dynamic_updates - f.dynamic_updates_on_changed));
        dyn_n += f.dynamic_evaluated;
        pose_dim = f.pose_dim;
    }
};

/// The finished run's mark (RgbdStudy::run, resume): "key K", then its figures, one per line
/// as "name value" (doubles in hexadecimal: read back bit for bit), and the error line last.
constexpr const char* kRowFile = "study_row";

/// The figures of a study_row, each once for writing and reading.
struct DoubleField
{
    const char* name;
    double RunFigures::*member;
};
const DoubleField kDoubleFields[] = {
    {"fps", &RunFigures::fps},
    {"ate_rmse_m", &RunFigures::ate_rmse_m},
    {"landmark_error_mean_m", &RunFigures::landmark_error_mean_m},
    {"map_contamination", &RunFigures::map_contamination},
    {"ingoing_precision", &RunFigures::ingoing_precision},
    {"ingoing_recall", &RunFigures::ingoing_recall},
    {"outgoing_precision", &RunFigures::outgoing_precision},
    {"outgoing_recall", &RunFigures::outgoing_recall},
    {"nees_mean", &RunFigures::nees_mean},
    {"nees_position_mean", &RunFigures::nees_position_mean},
    {"nees_rotation_mean", &RunFigures::nees_rotation_mean},
    {"landmark_nees_mean", &RunFigures::landmark_nees_mean},
    {"dynamic_update_nees_sum", &RunFigures::dynamic_update_nees_sum},
    {"dynamic_update_nees_on_changed_sum", &RunFigures::dynamic_update_nees_on_changed_sum},
    {"dynamic_nees_sum", &RunFigures::dynamic_nees_sum},
    {"runtime_s", &RunFigures::runtime_s}};
struct CountField
{
    const char* name;
    size_t RunFigures::*member;
};
const CountField kCountFields[] = {
    {"frames", &RunFigures::frames},
    {"dynamic_evaluated", &RunFigures::dynamic_evaluated},
    {"dynamic_updates", &RunFigures::dynamic_updates},
    {"dynamic_updates_on_changed", &RunFigures::dynamic_updates_on_changed},
    {"false_dynamic_objects", &RunFigures::false_dynamic_objects}};
/// The four counts of a detection count line, in file order.
std::array<size_t*, 4> countsOf(DetectionCounts& c)
{
    return {&c.correct, &c.wrong, &c.expected, &c.found};
}
std::array<size_t*, 4> countsOf(ObjectDetectionCounts& c)
{
    return {&c.expected, &c.found, &c.declared, &c.declared_wrong};
}

std::string rowText(const RgbdStudyRow& r, const std::string& key)
{
    RunFigures f = r.fig;
    std::ostringstream o;
    o << "key " << key << "\n";
    for (const auto& d : kDoubleFields) o << d.name << " " << exactNumber(f.*d.member) << "\n";
    for (const auto& c : kCountFields) o << c.name << " " << f.*c.member << "\n";
    o << "pose_dim " << f.pose_dim << "\nhas_objects " << (f.has_objects ? 1 : 0)
      << "\ninput_complete " << (f.input_complete ? 1 : 0) << "\n";
    auto line = [&](const char* name, const std::array<size_t*, 4>& c)
    { o << name << " " << *c[0] << " " << *c[1] << " " << *c[2] << " " << *c[3] << "\n"; };
    line("ingoing", countsOf(f.ingoing));
    line("outgoing", countsOf(f.outgoing));
    line("ingoing_objects", countsOf(f.ingoing_objects));
    line("outgoing_objects", countsOf(f.outgoing_objects));
    o << "wall_s " << exactNumber(r.wall_s) << "\ninput_error " << f.input_error << "\nerror "
      << r.error << "\n";
    return o.str();
}

/// Reads `dir`/study_row into `r` when it is whole and has `key`.
bool loadRow(const std::string& dir, const std::string& key, RgbdStudyRow& r)
{
    std::ifstream in(dir + "/" + kRowFile);
    std::string line;
    if (!std::getline(in, line) || line != "key " + key) return false;
    std::map<std::string, std::string> v;
    while (std::getline(in, line))
    {
        const auto sp = line.find(' ');
        v[line.substr(0, sp)] = sp == std::string::npos ? "" : line.substr(sp + 1);
    }
    if (!v.count("error")) return false;  // cut short: the error line is written last
    try
    {
        RunFigures f;
        auto count = [&](const char* name) { return static_cast<size_t>(std::stoull(v.at(name))); };
        for (const auto& d : kDoubleFields)
            f.*d.member = std::strtod(v.at(d.name).c_str(), nullptr);
        for (const auto& c : kCountFields) f.*c.member = count(c.name);
        f.pose_dim = static_cast<int>(count("pose_dim"));
        f.has_objects = count("has_objects") != 0;
        f.input_complete = count("input_complete") != 0;
        auto read = [&](const char* name, const std::array<size_t*, 4>& c)
        {
            std::istringstream is(v.at(name));
            return static_cast<bool>(is >> *c[0] >> *c[1] >> *c[2] >> *c[3]);
        };
        if (!read("ingoing", countsOf(f.ingoing)) || !read("outgoing", countsOf(f.outgoing)) ||
            !read("ingoing_objects", countsOf(f.ingoing_objects)) ||
            !read("outgoing_objects", countsOf(f.outgoing_objects)))
            return false;
        f.input_error = v.at("input_error");
        f.policy = r.policy;
        r.wall_s = std::strtod(v.at("wall_s").c_str(), nullptr);
        r.error = v.at("error");
        r.fig = f;
    }
    catch (const std::exception&)
    {
        return false;  // a line missing or not a number: run it again
    }
    r.ok = true;
    r.resumed = true;
    return true;
}

core::JsonObject statsJson(const core::SampleStats& s)
{
    core::JsonObject j;
    j.set("n", s.n);
    if (s.n)
        j.set("mean", s.mean).set("ci95", s.ci95).set("stddev", s.stddev);
    else
        j.setNull("mean").setNull("ci95").setNull("stddev");
    return j;
}

core::JsonObject countsJson(const DetectionCounts& c)
{
    core::JsonObject j;
    j.set("correct", c.correct)
        .set("wrong", c.wrong)
        .set("expected", c.expected)
        .set("found", c.found)
        .set("precision", c.precision())
        .set("recall", c.recall());
    return j;
}

core::JsonObject objectsJson(const ObjectDetectionCounts& c)
{
    core::JsonObject j;
    j.set("expected", c.expected)
        .set("found", c.found)
        .set("declared", c.declared)
        .set("declared_wrong", c.declared_wrong)
        .set("precision", c.precision())
        .set("recall", c.recall());
    return j;
}

/// "0.0040 ± 0.0012" (mean and 95 % half-width), "n/a" without values.
std::string meanCi(const core::SampleStats& s, int prec = 4)
{
    if (s.n == 0) return "n/a";
    return fmt(s.mean, prec) + " ± " + fmt(s.ci95, prec);
}

std::string pr(size_t a, size_t b)
{
    return fmt(ratio(a, b), 3) + " (" + std::to_string(a) + "/" + std::to_string(b) + ")";
}
}  // namespace

void RgbdStudyParams::load(const core::Config& cfg, const std::string& s,
                           const std::string& base_dir)
{
    DEKF_LOAD(cfg, s, *this, scene);
    DEKF_LOAD(cfg, s, *this, slam_config);
    DEKF_LOAD(cfg, s, *this, seeds);
    DEKF_LOAD(cfg, s, *this, first_seed);
    policies = cfg.getList(s, "policies", policies);
    DEKF_LOAD(cfg, s, *this, jobs);
    DEKF_LOAD(cfg, s, *this, keep_rawlogs);
    DEKF_LOAD(cfg, s, *this, ate_limit_m);
    if (seeds < 1) cfg.fail(s, "seeds", "violates seeds >= 1");
    if (first_seed < 0) cfg.fail(s, "first_seed", "violates first_seed >= 0");
    if (jobs < 1 || jobs > 64) cfg.fail(s, "jobs", "violates 1 <= jobs <= 64");
    if (!(ate_limit_m > 0)) cfg.fail(s, "ate_limit_m", "violates ate_limit_m > 0");
    if (policies.empty()) cfg.fail(s, "policies", "needs at least one policy");
    std::set<std::string> seen;
    for (const auto& p : policies)
    {
        if (std::find(kPolicies.begin(), kPolicies.end(), p) == kPolicies.end())
            cfg.fail(s, "policies",
                     "'" + p + "' is not one of: dynamic, gated, as_new, ignore, naive");
        if (!seen.insert(p).second) cfg.fail(s, "policies", "'" + p + "' is given twice");
    }
    scene = resolve(base_dir, scene);
    slam_config = resolve(base_dir, slam_config);
    if (!fs::is_regular_file(scene))
        cfg.fail(s, "scene", "file '" + scene + "' not found (relative to the study's folder)");
    if (!fs::is_regular_file(slam_config))
        cfg.fail(s, "slam_config",
                 "file '" + slam_config + "' not found (relative to the study's folder)");
}

bool RgbdStudy::selected(const core::Config& cfg)
{
    return cfg.hasKey(kSection, "kind") &&
           cfg.getChoice(kSection, "kind", "paper2d", {"paper2d", "rgbd"}) == "rgbd";
}

std::vector<RgbdStudyRow> RgbdStudy::run(const std::string& config_path, const std::string& out_dir,
                                         const std::vector<std::string>& overrides, bool quiet,
                                         bool resume)
{
#ifndef DEKF_HAVE_RGBD_SIM
    (void)out_dir;
    (void)quiet;
    (void)resume;
    const core::Config c = core::Config::fromFile(config_path, overrides);
    c.fail(kSection, "kind", "the RGB-D simulator is not part of this build");
#else
    const core::Config cfg = core::Config::fromFile(config_path, overrides);
    cfg.getChoice(kSection, "kind", "paper2d", {"paper2d", "rgbd"});
    RgbdStudyParams sp;
    sp.load(cfg, kSection, fs::path(config_path).parent_path().string());

    // Scene overrides ([scene_overrides] section.key = value) and SLAM overrides (every other
    // section of the study ini, e.g. [backend], reaches every run like --set backend.x=y).
    std::vector<std::string> scene_set, slam_set;
    for (const auto& sec : cfg.sections())
    {
        if (sec == kSection) continue;
        for (const auto& k : cfg.keys(sec))
        {
            const std::string v = cfg.getString(sec, k, "");
            if (sec == kSceneSection)
                scene_set.push_back(k + "=" + v);
            else
            {
                if (sec == "backend" && k == "policy")
                    cfg.fail(sec, k,
                             "the study sets the policy of each run: use [experiment] "
                             "policies");
                slam_set.push_back(sec + "." + k + "=" + v);
            }
        }
    }
    cfg.checkAllUsed();

    // Problems common to every run fail once, before any scene is simulated.
    {
        const core::Config scene = core::Config::fromFile(sp.scene, scene_set);
        const std::string mode = scene.getString("simulation", "mode", "landmarks2d");
        if (mode != "rgbd")
            scene.fail("simulation", "mode",
                       "the RGB-D study needs an RGB-D scene (mode = rgbd; study config " +
                           config_path + ", [experiment] scene)");
    }
    for (const auto& p : sp.policies)
    {
        auto o = slam_set;
        o.push_back("backend.policy=" + p);
        try
        {
            SlamApp::checkConfig(sp.slam_config, o);
        }
        catch (const std::exception& e)
        {
            throw std::runtime_error("study config " + config_path + ": the SLAM config " +
                                     sp.slam_config +
                                     " with the study's overrides: " + errorText(e));
        }
    }
    ensureWritableDir(out_dir);
    core::writeFileAtomic(out_dir + "/config_effective.ini", cfg.effective());

    const size_t S = static_cast<size_t>(sp.seeds), P = sp.policies.size();
    std::vector<RgbdStudyRow> rows(S * P);
    for (size_t i = 0; i < S; ++i)
        for (size_t p = 0; p < P; ++p)
        {
            auto& r = rows[i * P + p];
            r.seed = sp.first_seed + static_cast<int>(i);
            r.policy = sp.policies[p];
            r.out_dir = out_dir + "/runs/seed_" + std::to_string(r.seed) + "/" + sp.policies[p];
        }
    // A run's key: the study's parameters, the scene's and the SLAM config's in effect (with
    // the study's overrides and the run's policy), the seed.
    const std::string scene_effective = core::Config::fromFile(sp.scene, scene_set).effective();
    std::vector<std::string> keys(rows.size());
    size_t resumed = 0;
    for (size_t i = 0; i < rows.size(); ++i)
    {
        auto& r = rows[i];
        auto o = slam_set;
        o.push_back("backend.policy=" + r.policy);
        keys[i] =
            core::fnv1aHex(cfg.effective() + "\nseed " + std::to_string(r.seed) + "\n" +
                           scene_effective + "\n" + SlamApp::effectiveConfig(sp.slam_config, o));
        if (resume && loadRow(r.out_dir, keys[i], r)) ++resumed;
    }
    std::atomic<size_t> next{0}, scenes_done{0}, runs_done{0};
    // MRPT resolves external images through one process-wide folder (BatchRunner.cpp): runs on
    // scenes with a <stem>_Images folder hold this exclusively, the others share it.
    std::shared_mutex images_path;

    auto worker = [&]()
    {
        for (size_t i = next++; i < S; i = next++)
        {
            const int seed = sp.first_seed + static_cast<int>(i);
            const std::string scene_dir = out_dir + "/scenes/seed_" + std::to_string(seed);
            const std::string rawlog = scene_dir + "/scene.rawlog";
            std::string scene_error;
            bool all_resumed = true;
            for (size_t p = 0; p < P; ++p) all_resumed = all_resumed && rows[i * P + p].resumed;
            if (all_resumed)
            {
                ++scenes_done;
                runs_done += P;
                continue;
            }
            // After SIGINT/SIGTERM no scene is simulated; its runs are marked not_run below.
            if (!core::interruptRequested())
            {
                try
                {
                    ensureWritableDir(scene_dir);
                    // As dekf-simulate --config SCENE --seed N (SimulateApp::run).
                    const core::Config scene = core::Config::fromFile(sp.scene, scene_set);
                    scene.getChoice("simulation", "mode", "landmarks2d", {"landmarks2d", "rgbd"});
                    scene.getInt("simulation", "seed", 1);  // the study's seed replaces it
                    // The study's progress line replaces the simulator's own messages.
                    sim::simulateRgbd(scene, rawlog, static_cast<uint64_t>(seed),
                                      mrpt::system::LVL_WARN);
                    scene.checkAllUsed();
                }
                catch (const std::exception& e)
                {
                    scene_error = "scene of seed " + std::to_string(seed) + ": " + errorText(e);
                }
                ++scenes_done;
            }
            const bool external =
                scene_error.empty() && fs::is_directory(core::stripExtension(rawlog) + "_Images");
            for (size_t p = 0; p < P; ++p)
            {
                auto& r = rows[i * P + p];
                if (r.resumed)
                {
                    ++runs_done;
                    continue;
                }
                const auto t0 = std::chrono::steady_clock::now();
                std::error_code rm_ec;  // an old mark would describe outputs about to be replaced
                fs::remove(r.out_dir + "/" + kRowFile, rm_ec);
                if (core::interruptRequested())
                {
                    r.not_run = true;
                    r.error = std::string("not run: ") + core::interruptSignalName();
                }
                else if (!scene_error.empty())
                    r.error = scene_error;
                else
                    try
                    {
                        auto o = slam_set;
                        o.push_back("backend.policy=" + r.policy);
                        RunMonitor mon;
                        std::shared_lock<std::shared_mutex> shared(images_path, std::defer_lock);
                        std::unique_lock<std::shared_mutex> unique(images_path, std::defer_lock);
                        if (external)
                            unique.lock();
                        else
                            shared.lock();
                        r.fig = SlamApp().run(sp.slam_config, rawlog, r.out_dir, o, true, &mon);
                        r.ok = !r.fig.interrupted;
                        r.not_run = r.fig.interrupted;
                        // Partial input: the first bad record; interrupted: after how many frames.
                        r.error = r.fig.interrupted ? "not run to its end: " + r.fig.input_error
                                                    : r.fig.input_error;
                    }
                    catch (const std::exception& e)
                    {
                        r.error = errorText(e);
                    }
                std::replace(r.error.begin(), r.error.end(), '\n', ' ');
                r.wall_s =
                    std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
                if (r.ok)
                {
                    try
                    {
                        core::writeFileAtomic(r.out_dir + "/" + kRowFile,
                                              rowText(r, keys[i * P + p]));
                    }
                    catch (const std::exception& e)
                    {
                        r.ok = false;
                        r.error = "cannot write its study_row: " + errorText(e);
                    }
                }
                ++runs_done;
            }
            if (!sp.keep_rawlogs)
            {
                // The rawlog, its external images and the label images go; the ground-truth
                // CSV/TUM files and gt_scene.ini stay (small).
                std::error_code ec;
                const auto paths = sim::RgbdOutputPaths::fromRawlog(rawlog);
                fs::remove(paths.rawlog, ec);
                fs::remove_all(paths.images_dir, ec);
                fs::remove_all(paths.labels_dir, ec);
            }
        }
    };

    const auto wall0 = std::chrono::steady_clock::now();
    const size_t nthreads = std::min(S, static_cast<size_t>(sp.jobs));
    std::vector<std::thread> pool;
    for (size_t k = 0; k < nthreads; ++k) pool.emplace_back(worker);
    {
        // Silent without a terminal, under CI and with --quiet.
        std::unique_ptr<core::Progress> progress;
        if (!quiet)
            progress = std::make_unique<core::Progress>("dekf-experiment rgbd", S * P, "runs");
        while (runs_done < S * P)
        {
            if (progress)
            {
                progress->setWhat("dekf-experiment rgbd: " + std::to_string(scenes_done.load()) +
                                  "/" + std::to_string(S) + " scenes");
                progress->update(runs_done);
            }
            std::this_thread::sleep_for(std::chrono::milliseconds(200));
        }
        for (auto& t : pool) t.join();
        if (progress)
        {
            progress->setWhat("dekf-experiment rgbd: " + std::to_string(S) + "/" +
                              std::to_string(S) + " scenes");
            progress->update(runs_done);
            progress->finish();
        }
    }
    const double wall =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - wall0).count();

    // results.csv: one row per seed and policy (sorted: seed, then the order of `policies`).
    std::ostringstream csv;
    csv << "seed,policy,frames,ate_rmse_m,landmark_error_mean_m,map_contamination,"
           "ingoing_correct,ingoing_wrong,ingoing_expected,ingoing_found,ingoing_precision,"
           "ingoing_recall,outgoing_correct,outgoing_wrong,outgoing_expected,outgoing_found,"
           "outgoing_precision,outgoing_recall,ingoing_objects_expected,ingoing_objects_found,"
           "ingoing_objects_declared,ingoing_objects_declared_wrong,ingoing_object_precision,"
           "ingoing_object_recall,outgoing_objects_expected,outgoing_objects_found,"
           "outgoing_objects_declared,outgoing_objects_declared_wrong,outgoing_object_precision,"
           "outgoing_object_recall,false_dynamic_objects,runtime_s,fps,status,error,nees_mean,"
           "dynamic_evaluated,dynamic_nees_mean,nees_position_mean,nees_rotation_mean,"
           "landmark_nees_mean,dynamic_updates,dynamic_update_nees_mean,"
           "dynamic_updates_on_changed,dynamic_update_nees_on_changed_mean\n";
    for (const auto& r : rows)
    {
        const auto& f = r.fig;
        csv << r.seed << "," << r.policy << ",";
        if (r.ok)
        {
            csv << f.frames << "," << num(f.ate_rmse_m) << "," << num(f.landmark_error_mean_m)
                << "," << num(f.map_contamination);
            for (const auto* c : {&f.ingoing, &f.outgoing})
                csv << "," << c->correct << "," << c->wrong << "," << c->expected << "," << c->found
                    << "," << num(c->precision(), 4) << "," << num(c->recall(), 4);
            for (const auto* c : {&f.ingoing_objects, &f.outgoing_objects})
                csv << "," << c->expected << "," << c->found << "," << c->declared << ","
                    << c->declared_wrong << "," << num(c->precision(), 4) << ","
                    << num(c->recall(), 4);
            csv << "," << f.false_dynamic_objects << "," << num(f.runtime_s, 3) << ","
                << num(f.fps, 2) << "," << (f.input_complete ? "ok" : "partial") << ","
                << csvQuote(r.error) << "," << num(f.nees_mean) << "," << f.dynamic_evaluated << ","
                << num(f.dynamic_evaluated ? f.dynamic_nees_sum / double(f.dynamic_evaluated)
                                           : std::numeric_limits<double>::quiet_NaN())
                << "," << num(f.nees_position_mean) << "," << num(f.nees_rotation_mean) << ","
                << num(f.landmark_nees_mean) << "," << f.dynamic_updates << ","
                << num(f.dynamic_updates ? f.dynamic_update_nees_sum / double(f.dynamic_updates)
                                         : std::numeric_limits<double>::quiet_NaN())
                << "," << f.dynamic_updates_on_changed << ","
                << num(f.dynamic_updates_on_changed ? f.dynamic_update_nees_on_changed_sum /
                                                          double(f.dynamic_updates_on_changed)
                                                    : std::numeric_limits<double>::quiet_NaN())
                << "\n";
        }
        else
            csv << std::string(31, ',') << (r.not_run ? "not_run," : "error,") << csvQuote(r.error)
                << ",,,,,,,,,,\n";
    }
    core::writeFileAtomic(out_dir + "/results.csv", csv.str());

    // Aggregates per policy.
    std::map<std::string, Pooled> pooled;
    for (const auto& r : rows) pooled[r.policy].add(r, sp.ate_limit_m);
    size_t failed = 0, not_run = 0;
    for (const auto& r : rows)
    {
        not_run += r.not_run ? 1 : 0;
        failed += r.ok || r.not_run ? 0 : 1;
    }

    core::JsonObject js;
    js.set("kind", "rgbd")
        .set("config", config_path)
        .set("scene", sp.scene)
        .set("slam_config", sp.slam_config)
        .set("seeds", sp.seeds)
        .set("first_seed", sp.first_seed)
        .set("runs", rows.size())
        .set("failed_runs", failed)
        .set("not_run_runs", not_run)
        .set("resumed_runs", resumed)
        .set("interrupted", not_run > 0)
        .set("wall_s", wall)
        .set("jobs", static_cast<int>(nthreads))
        .set("ate_limit_m", sp.ate_limit_m);
    core::JsonObject jp;
    std::ostringstream md;
    md << "# dekf-experiment report: RGB-D study\n\n"
       << "Scenes `" << sp.scene << "`, seeds " << sp.first_seed << ".."
       << sp.first_seed + sp.seeds - 1 << " (" << sp.seeds << "), SLAM config `" << sp.slam_config
       << "`, policies {";
    for (size_t i = 0; i < P; ++i) md << (i ? ", " : "") << sp.policies[i];
    md << "}.\n\n";
    if (not_run)
        md << "**Partial study: interrupted by " << core::interruptSignalName() << ", " << not_run
           << " of " << rows.size()
           << " runs not run to their end** (status `not_run` in results.csv). The tables hold "
              "the finished runs; the paired comparisons only the scenes where both policies "
              "finished.\n\n";
    md << rows.size() << " runs (" << failed << " failed"
       << (resumed ? ", " + std::to_string(resumed) + " resumed: done by an earlier run" : "")
       << ") in " << fmt(wall, 1) << " s wall time, " << nthreads
       << " seeds at a time (study config `" << config_path << "`).\n\n"
       << "Means over scenes with 95 % confidence half-widths (Student t). Change detection is "
          "pooled over scenes: counts summed, then the ratio. Per object: a change is found when "
          "most of its eligible landmarks got a correct event; a declared surface that does not "
          "change is a false dynamic object (docs/apps.md).\n\n"
       << "| policy | runs | ATE [m] | max ATE [m] | ATE > " << fmt(sp.ate_limit_m * 100, 1)
       << " cm | landmark error [m] | map contamination |\n"
       << "|---|---:|---|---:|---:|---|---|\n";
    for (const auto& pol : sp.policies)
    {
        const auto& q = pooled[pol];
        md << "| " << pol << " | " << q.runs
           << (q.failed ? " (" + std::to_string(q.failed) + " failed)" : std::string())
           << (q.not_run ? " (" + std::to_string(q.not_run) + " not run)" : std::string()) << " | "
           << meanCi(core::sampleStats(q.ate)) << " | " << fmt(q.ate_max) << " | "
           << q.ate_over_limit << " | " << meanCi(core::sampleStats(q.lm)) << " | "
           << meanCi(core::sampleStats(q.cont), 5) << " |\n";
    }
    md << "\n## Change detection per object\n\n"
       << "| policy | outgoing precision | outgoing recall | ingoing precision | ingoing recall "
          "| false dynamic objects per scene |\n|---|---|---|---|---|---|\n";
    for (const auto& pol : sp.policies)
    {
        const auto& q = pooled[pol];
        md << "| " << pol << " | "
           << pr(q.out_obj.declared - q.out_obj.declared_wrong, q.out_obj.declared) << " | "
           << pr(q.out_obj.found, q.out_obj.expected) << " | "
           << pr(q.in_obj.declared - q.in_obj.declared_wrong, q.in_obj.declared) << " | "
           << pr(q.in_obj.found, q.in_obj.expected) << " | " << meanCi(core::sampleStats(q.fdo), 2)
           << " (" << q.false_dynamic << " in " << q.runs << ") |\n";
    }
    md << "\n## Change detection per event\n\n"
       << "| policy | outgoing precision | outgoing recall (per move) | ingoing precision | "
          "ingoing recall (per move) |\n|---|---|---|---|---|\n";
    for (const auto& pol : sp.policies)
    {
        const auto& q = pooled[pol];
        md << "| " << pol << " | " << pr(q.out.correct, q.out.correct + q.out.wrong) << " | "
           << pr(q.out.found, q.out.expected) << " | "
           << pr(q.in.correct, q.in.correct + q.in.wrong) << " | " << pr(q.in.found, q.in.expected)
           << " |\n";
    }
    // Consistency: the robot's NEES (mean over the steps of each run, then over the runs) and
    // the dynamic landmarks' at the end, pooled, against the 95 % chi-square band of a mean of N
    // independent NEES (N runs, N landmarks). A run's mean over its steps varies less than one
    // NEES does, so the robot band is the wider, conservative one.
    md << "\n## Consistency\n\n"
       << "Robot NEES: mean over the steps of each run, then over the runs (pose dimension d); "
          "band: chi-square(N d) / N over the N runs. Dynamic landmarks: NEES (3 dof) at the "
          "end, pooled over the runs; band chi-square(3 N) / N over its N landmarks.\n\n"
       << "| policy | robot NEES | runs | band | dynamic landmarks | dynamic NEES | band |\n"
       << "|---|---|---:|---|---:|---|---|\n";
    auto band = [](size_t n, int d)
    {
        if (!n) return std::string("-");
        const double dof = static_cast<double>(n) * d, nn = static_cast<double>(n);
        return fmt(core::chi2Quantile(0.025, dof) / nn, 2) + " - " +
               fmt(core::chi2Quantile(0.975, dof) / nn, 2);
    };
    // The mean of each run's value (by run), "-" without any.
    auto runMean = [](const std::vector<double>& v)
    { return v.empty() ? std::string("-") : fmt(core::sampleStats(v).mean, 2); };
    for (const auto& pol : sp.policies)
    {
        const auto& q = pooled[pol];
        md << "| " << pol << " | " << meanCi(core::sampleStats(q.nees), 2) << " | " << q.nees.size()
           << " | " << band(q.nees.size(), q.pose_dim) << " | " << q.dyn_n << " | "
           << (q.dyn_n ? fmt(q.dyn_nees_sum / static_cast<double>(q.dyn_n), 2) : std::string("-"))
           << " | " << band(q.dyn_n, 3) << " |\n";
    }
    // The robot's two parts, each against its own marginal (3 dof each in 6 DoF; 2 and 1
    // planar), and the static landmarks at the end (3 dof, mean over each run's landmarks).
    md << "\nThe robot's position and rotation alone, each against its own marginal "
          "covariance, and the static landmarks' NEES (3 dof) at the end, mean over each run's "
          "evaluated landmarks on surfaces that never change, then over the runs; the "
          "dynamic landmarks' NEES (3 dof) right after each update of their individual "
          "filter, pooled over the runs (ground truth with its scene only), and by run: the "
          "mean over the runs with updates of each run's mean, against chi-square(3 R) / R "
          "over its R runs. A run's updates share the robot's error and follow one another, "
          "so the runs are the independent samples: the pooled band, which takes every "
          "update as independent, is too narrow, and the band by run is the valid test.\n\n"
       << "| policy | position NEES | band | rotation NEES | band | static landmark NEES | "
          "runs | dynamic landmark updates | NEES per update | runs with updates | NEES per "
          "update, by run | band |\n"
          "|---|---|---|---|---|---|---:|---:|---|---:|---|---|\n";
    for (const auto& pol : sp.policies)
    {
        const auto& q = pooled[pol];
        const int pos_dim = q.pose_dim == 6 ? 3 : 2, rot_dim = q.pose_dim == 6 ? 3 : 1;
        md << "| " << pol << " | " << meanCi(core::sampleStats(q.nees_pos), 2) << " | "
           << band(q.nees_pos.size(), pos_dim) << " | " << meanCi(core::sampleStats(q.nees_rot), 2)
           << " | " << band(q.nees_rot.size(), rot_dim) << " | "
           << meanCi(core::sampleStats(q.lm_nees), 2) << " | " << q.lm_nees.size() << " | "
           << q.dyn_upd << " | "
           << (q.dyn_upd ? fmt(q.dyn_upd_sum / static_cast<double>(q.dyn_upd), 2)
                         : std::string("-"))
           << " | " << q.dyn_upd_runs.size() << " | " << runMean(q.dyn_upd_runs) << " | "
           << band(q.dyn_upd_runs.size(), 3) << " |\n";
    }
    // The same by run, apart: the filters of landmarks on objects that really changed, and
    // those of landmarks declared dynamic on surfaces that never changed (a false detection
    // starts its filter where the robot's estimate disagreed with the map).
    md << "\nThe dynamic landmarks' NEES per update by run, apart: updates whose observation "
          "hit an object that changed, and the others (landmarks declared dynamic on surfaces "
          "that never changed), each against chi-square(3 R) / R over its R runs.\n\n"
       << "| policy | runs, on changed objects | NEES by run | band | runs, elsewhere | NEES by "
          "run | band |\n|---|---:|---|---|---:|---|---|\n";
    for (const auto& pol : sp.policies)
    {
        const auto& q = pooled[pol];
        md << "| " << pol << " | " << q.dyn_upd_runs_changed.size() << " | "
           << runMean(q.dyn_upd_runs_changed) << " | " << band(q.dyn_upd_runs_changed.size(), 3)
           << " | " << q.dyn_upd_runs_unchanged.size() << " | " << runMean(q.dyn_upd_runs_unchanged)
           << " | " << band(q.dyn_upd_runs_unchanged.size(), 3) << " |\n";
    }
    for (const auto& pol : sp.policies)
    {
        const auto& q = pooled[pol];
        core::JsonObject o;
        o.set("runs", q.runs)
            .set("failed", q.failed)
            .set("not_run", q.not_run)
            .set("ate_rmse_m", statsJson(core::sampleStats(q.ate)))
            .set("ate_rmse_max_m", q.ate_max)
            .set("scenes_ate_over_limit", q.ate_over_limit)
            .set("landmark_error_mean_m", statsJson(core::sampleStats(q.lm)))
            .set("map_contamination", statsJson(core::sampleStats(q.cont)))
            .set("ingoing", countsJson(q.in))
            .set("outgoing", countsJson(q.out))
            .set("ingoing_objects", objectsJson(q.in_obj))
            .set("outgoing_objects", objectsJson(q.out_obj))
            .set("false_dynamic_objects", q.false_dynamic)
            .set("false_dynamic_objects_per_scene", statsJson(core::sampleStats(q.fdo)))
            .set("robot_nees", statsJson(core::sampleStats(q.nees)))
            .set("robot_nees_position", statsJson(core::sampleStats(q.nees_pos)))
            .set("robot_nees_rotation", statsJson(core::sampleStats(q.nees_rot)))
            .set("static_landmark_nees", statsJson(core::sampleStats(q.lm_nees)))
            .set("dynamic_landmark_updates", q.dyn_upd)
            .set("dynamic_landmark_nees_per_update_by_run",
                 statsJson(core::sampleStats(q.dyn_upd_runs)))
            .set("dynamic_landmark_nees_per_update_by_run_on_changed_objects",
                 statsJson(core::sampleStats(q.dyn_upd_runs_changed)))
            .set("dynamic_landmark_nees_per_update_by_run_elsewhere",
                 statsJson(core::sampleStats(q.dyn_upd_runs_unchanged)))
            .set("dynamic_landmarks_evaluated", q.dyn_n);
        if (q.dyn_n)
            o.set("dynamic_landmark_nees_mean", q.dyn_nees_sum / static_cast<double>(q.dyn_n));
        else
            o.setNull("dynamic_landmark_nees_mean");
        if (q.dyn_upd)
            o.set("dynamic_landmark_nees_per_update",
                  q.dyn_upd_sum / static_cast<double>(q.dyn_upd));
        else
            o.setNull("dynamic_landmark_nees_per_update");
        jp.set(pol, o);
    }
    js.set("policies", jp);

    // dynamic against gated: paired per-seed differences (dynamic - gated).
    const bool both =
        std::find(sp.policies.begin(), sp.policies.end(), "dynamic") != sp.policies.end() &&
        std::find(sp.policies.begin(), sp.policies.end(), "gated") != sp.policies.end();
    if (both)
    {
        std::vector<double> d_ate, d_cont;
        for (size_t i = 0; i < S; ++i)
        {
            const RgbdStudyRow *a = nullptr, *b = nullptr;
            for (size_t p = 0; p < P; ++p)
            {
                const auto& r = rows[i * P + p];
                if (r.policy == "dynamic") a = &r;
                if (r.policy == "gated") b = &r;
            }
            if (!a || !b || !a->ok || !b->ok) continue;
            if (std::isfinite(a->fig.ate_rmse_m) && std::isfinite(b->fig.ate_rmse_m))
                d_ate.push_back(a->fig.ate_rmse_m - b->fig.ate_rmse_m);
            if (std::isfinite(a->fig.map_contamination) && std::isfinite(b->fig.map_contamination))
                d_cont.push_back(a->fig.map_contamination - b->fig.map_contamination);
        }
        const auto sa = core::sampleStats(d_ate), sc = core::sampleStats(d_cont);
        md << "\n## dynamic vs gated\n\n"
           << "Paired per-seed differences (dynamic - gated; negative: dynamic is better), mean "
              "± 95 % half-width over "
           << sa.n << " scenes: ATE " << meanCi(sa) << " m, map contamination " << meanCi(sc, 5)
           << ".\n";
        core::JsonObject dg;
        dg.set("ate_rmse_m", statsJson(sa)).set("map_contamination", statsJson(sc));
        js.set("dynamic_minus_gated", dg);
    }
    // Issue 14, item 5: dynamic against every other policy, paired per seed (other - dynamic).
    if (std::find(sp.policies.begin(), sp.policies.end(), "dynamic") != sp.policies.end() && P > 1)
    {
        md << "\n## `dynamic` against each policy\n\n"
           << "Mean of the per-seed paired difference other - dynamic (positive: `dynamic` has "
              "the lower value) with its 95 % interval (Student t); the verdict is `better` or "
              "`worse` when the interval excludes zero, else `same`.\n\n"
           << "| against | scenes | ATE diff [m] | verdict | landmark error diff [m] | verdict | "
              "map contamination diff | verdict |\n|---|---:|---|---|---|---|---|---|\n";
        core::JsonObject dj;
        for (size_t q = 0; q < P; ++q)
        {
            const std::string& pol = sp.policies[q];
            if (pol == "dynamic") continue;
            auto paired = [&](auto f, std::vector<double>& d)
            {
                for (size_t i = 0; i < S; ++i)
                {
                    const RgbdStudyRow *a = nullptr, *b = nullptr;
                    for (size_t k = 0; k < P; ++k)
                    {
                        const auto& r = rows[i * P + k];
                        if (r.policy == "dynamic") a = &r;
                        if (r.policy == pol) b = &r;
                    }
                    if (!a || !b || !a->ok || !b->ok) continue;
                    const double x = f(a->fig), y = f(b->fig);
                    if (std::isfinite(x) && std::isfinite(y)) d.push_back(y - x);
                }
                return core::sampleStats(d);
            };
            auto verdict = [](const core::SampleStats& d)
            {
                return d.n < 2               ? "n/a"
                       : d.mean - d.ci95 > 0 ? "better"
                       : d.mean + d.ci95 < 0 ? "worse"
                                             : "same";
            };
            std::vector<double> v1, v2, v3;
            const auto da = paired([](const RunFigures& f) { return f.ate_rmse_m; }, v1);
            const auto dl = paired([](const RunFigures& f) { return f.landmark_error_mean_m; }, v2);
            const auto dc = paired([](const RunFigures& f) { return f.map_contamination; }, v3);
            md << "| " << pol << " | " << da.n << " | " << meanCi(da) << " | " << verdict(da)
               << " | " << meanCi(dl) << " | " << verdict(dl) << " | " << meanCi(dc, 5) << " | "
               << verdict(dc) << " |\n";
            core::JsonObject o;
            o.set("ate_rmse_m", statsJson(da))
                .set("landmark_error_mean_m", statsJson(dl))
                .set("map_contamination", statsJson(dc));
            dj.set(pol, o);
        }
        js.set("other_minus_dynamic", dj);
    }
    if (failed)
    {
        md << "\n## Failed runs\n\n| seed | policy | error |\n|---:|---|---|\n";
        for (const auto& r : rows)
            if (!r.ok && !r.not_run)
                md << "| " << r.seed << " | " << r.policy << " | " << mdCell(r.error) << " |\n";
    }
    if (not_run)
        std::cerr << "dekf-experiment: " << core::interruptSignalName() << ": " << not_run << " of "
                  << rows.size() << " runs not run to their end (status \"not_run\" in " << out_dir
                  << "/results.csv); the report holds the finished runs\n";
    core::writeFileAtomic(out_dir + "/report.md", md.str());
    core::writeFileAtomic(out_dir + "/report.json", js.dump() + "\n");
    if (!quiet)
        std::printf(
            "dekf-experiment: RGB-D study, %zu runs (%zu failed) in %.1f s; "
            "%s/results.csv, %s/report.md\n",
            rows.size(), failed, wall, out_dir.c_str(), out_dir.c_str());
    return rows;
#endif
}

}  // namespace dekf::app
