#include <dekf/app/SlamApp.h>
#include <dekf/core/CommandLine.h>
#include <dekf/core/GroundTruth.h>
#include <dekf/core/Progress.h>
#include <dekf/core/Trajectory.h>
#include <mrpt/system/filesystem.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <sstream>

namespace dekf::app
{
void PipelineSpec::load(const core::Config& cfg)
{
    frontend = cfg.getString("pipeline", "frontend", frontend);
    backend = cfg.getString("pipeline", "backend", backend);
    mapping = cfg.getString("pipeline", "mapping", mapping);
    plugins = cfg.getList("pipeline", "plugins", {});
}

void ensureWritableDir(const std::string& dir)
{
    if (dir.empty()) throw std::runtime_error("output folder name is empty");
    std::error_code ec;
    std::filesystem::create_directories(dir, ec);
    if (!std::filesystem::is_directory(dir))
        throw std::runtime_error("cannot create output folder '" + dir + "'" +
                                 (ec ? ": " + ec.message() : ""));
    const std::string probe = dir + "/.dekf_write_test";
    {
        std::ofstream f(probe);
        if (!f) throw std::runtime_error("output folder '" + dir + "' is not writable");
    }
    std::remove(probe.c_str());
}

std::string errorText(const std::exception& e)
{
    std::string m = e.what();
    // MRPT exceptions append a call stack; keep the message lines only.
    const auto p = m.find("\n\n");
    if (p != std::string::npos) m = m.substr(0, p);
    return m;
}

void writeRunFiles(const RunResult& r, const std::string& dir)
{
    core::Trajectory traj;
    for (const auto& s : r.steps)
        traj.push_back(core::planarPose(s.t, s.robot.x[0], s.robot.x[1], s.robot.x[2]));
    std::ostringstream tum;
    tum << "# timestamp tx ty tz qx qy qz qw\n";
    for (const auto& p : traj) tum << core::formatTumLine(p) << "\n";
    core::writeFileAtomic(dir + "/trajectory.tum", tum.str());

    std::ostringstream lm;
    lm << "id,x,y,z,class,state\n";
    char b[256];
    for (const auto& l : r.landmarks)
    {
        std::snprintf(b, sizeof(b), "%lld,%.6f,%.6f,%.6f,%s,%s\n", static_cast<long long>(l.id),
                      l.p_world.x(), l.p_world.y(), l.p_world.z(), core::toString(l.cls),
                      core::toString(l.state));
        lm << b;
    }
    core::writeFileAtomic(dir + "/landmarks.csv", lm.str());

    std::ostringstream ev;
    ev << "time,step,landmark,old_state,new_state\n";
    for (const auto& e : r.events)
    {
        std::snprintf(b, sizeof(b), "%.6f,%zu,%lld,%s,%s\n", core::toSeconds(e.stamp), e.step,
                      static_cast<long long>(e.id), core::toString(e.from), core::toString(e.to));
        ev << b;
    }
    core::writeFileAtomic(dir + "/events.csv", ev.str());
}

core::JsonObject summaryJson(const RunResult& r, const std::optional<Evaluation>& ev,
                             const std::string& gt_origin)
{
    core::JsonObject j;
    j.set("frames", r.steps.size());
    j.set("policy", r.policy);
    j.set("runtime_s", r.runtime_s);
    j.set("fps", r.runtime_s > 0 ? r.steps.size() / r.runtime_s : 0.0);
    j.set("time_per_step_ms", r.steps.empty() ? 0.0 : 1e3 * r.backend_s / r.steps.size());
    core::JsonObject stages;
    stages.set("frontend_s", r.frontend_s)
        .set("backend_s", r.backend_s)
        .set("mapping_s", r.mapping_s);
    j.set("stage_times", stages);
    core::JsonObject cov;
    cov.set("static_landmarks", r.stats.static_landmarks)
        .set("dynamic_landmarks", r.stats.dynamic_landmarks)
        .set("main_covariance_side", r.stats.main_covariance_side)
        .set("individual_covariance_side", r.stats.individual_covariance_side)
        .set("individual_filters", r.stats.dynamic_landmarks)
        .set("traditional_covariance_side", r.stats.traditional_covariance_side);
    j.set("covariance_sizes", cov);
    j.set("observations_used", r.stats.observations_used);
    j.set("observations_gated", r.stats.observations_gated);
    size_t n_static = 0, n_dyn = 0;
    for (const auto& l : r.landmarks) (l.cls == core::LandmarkClass::Static ? n_static : n_dyn)++;
    j.set("landmarks_static", n_static);
    j.set("landmarks_dynamic", n_dyn);
    j.set("events", r.events.size());
    if (ev)
    {
        j.set("ground_truth", gt_origin);
        j.set("robot_error_mean_m", ev->robot_error_mean_m);
        j.set("robot_error_max_m", ev->robot_error_max_m);
        j.set("landmark_error_mean_m", ev->landmark_error_mean_m);
        j.set("landmark_error_unmoved_mean_m", ev->landmark_error_unmoved_mean_m);
        j.set("landmarks_evaluated", ev->landmarks_evaluated);
        j.set("ate_rmse_m", ev->ate_rmse_m);
        j.set("rpe_trans_m", ev->rpe_trans_m);
        j.set("nees_mean", ev->nees_mean);
        j.set("moved_landmarks", ev->moved_landmarks);
        j.set("ingoing_correct", ev->ingoing.correct);
        j.set("ingoing_wrong", ev->ingoing.wrong);
        j.set("ingoing_expected", ev->ingoing.expected);
        j.set("outgoing_correct", ev->outgoing.correct);
        j.set("outgoing_wrong", ev->outgoing.wrong);
        j.set("outgoing_expected", ev->outgoing.expected);
        j.set("ingoing_precision", ev->ingoing.precision());
        j.set("ingoing_recall", ev->ingoing.recall());
        j.set("outgoing_precision", ev->outgoing.precision());
        j.set("outgoing_recall", ev->outgoing.recall());
    }
    return j;
}

void SlamApp::run(const std::string& config_path, const std::string& rawlog_path,
                  const std::string& out_dir, const std::vector<std::string>& overrides, bool quiet)
{
    using Clock = std::chrono::steady_clock;
    const core::Config cfg = core::Config::fromFile(config_path, overrides);
    PipelineSpec spec;
    spec.load(cfg);
    core::loadPlugins(spec.plugins);
    const std::string where = cfg.origin() + ": [pipeline]";
    auto frontend = core::frontendRegistry().create(spec.frontend, where + " frontend");
    auto backend = core::backendRegistry().create(spec.backend, where + " backend");
    auto mapping = core::mappingRegistry().create(spec.mapping, where + " mapping");
    frontend->configure(cfg, "frontend");
    backend->configure(cfg, "backend");
    mapping->configure(cfg, "mapping");
    EvaluationParams eval_params;
    eval_params.load(cfg, "evaluation");
    // A study config (config/paper.ini) also holds the simulator's and the study's sections:
    // those are checked by dekf-simulate and dekf-experiment.
    for (const char* s :
         {"simulation", "world", "vehicle", "sensor", "moves", "output", "experiment"})
        cfg.markSectionUsed(s);
    cfg.checkAllUsed();
    if (!quiet) std::cout << "# dekf-slam parameters in effect\n" << cfg.effective();

    ensureWritableDir(out_dir);
    core::writeFileAtomic(out_dir + "/config_effective.ini", cfg.effective());
    const auto gt = core::GroundTruth::loadBeside(rawlog_path);

    frontend->open(rawlog_path);
    RunResult res;
    res.policy = backend->policy();
    core::Progress progress("dekf-slam", 0, "frames");
    const auto t0 = Clock::now();
    core::Step step;
    while (true)
    {
        const auto a = Clock::now();
        if (!frontend->next(step)) break;
        const auto b = Clock::now();
        try
        {
            backend->process(step);
        }
        catch (const std::exception& e)
        {
            throw std::runtime_error(step.source + ": " + errorText(e));
        }
        const auto c = Clock::now();
        mapping->update(step, *backend);
        const auto d = Clock::now();
        res.frontend_s += std::chrono::duration<double>(b - a).count();
        res.backend_s += std::chrono::duration<double>(c - b).count();
        res.mapping_s += std::chrono::duration<double>(d - c).count();
        res.steps.push_back(makeStepRecord(step, backend->robot()));
        for (auto& e : backend->takeEvents()) res.events.push_back(e);
        progress.update(res.steps.size(), frontend->fractionRead());
    }
    progress.finish();
    res.runtime_s = std::chrono::duration<double>(Clock::now() - t0).count();
    res.landmarks = backend->landmarks();
    res.stats = backend->stats();

    writeRunFiles(res, out_dir);
    const auto tm = Clock::now();
    mapping->write(out_dir);
    res.mapping_s += std::chrono::duration<double>(Clock::now() - tm).count();
    std::optional<Evaluation> ev;
    if (gt) ev = evaluate(res.steps, res.landmarks, res.events, *gt, eval_params);
    core::JsonObject j = summaryJson(res, ev, gt ? gt->origin : "");
    j.set("rawlog", rawlog_path);
    j.set("config", config_path);
    core::writeFileAtomic(out_dir + "/summary.json", j.dump() + "\n");
    if (!quiet)
    {
        std::printf("dekf-slam: %zu frames in %.3f s (%s), outputs in %s\n", res.steps.size(),
                    res.runtime_s, res.policy.c_str(), out_dir.c_str());
        if (ev)
            std::printf("  robot error mean %.3f m, ATE %.3f m, landmark error %.3f m, NEES %.2f\n",
                        ev->robot_error_mean_m, ev->ate_rmse_m, ev->landmark_error_mean_m,
                        ev->nees_mean);
    }
}

int SlamApp::main(int argc, const char* const* argv)
{
    try
    {
        core::CommandLine cl("dekf-slam", "Runs the dekf pipeline over an MRPT rawlog.");
        cl.addOption("config", "FILE.ini", "pipeline configuration", true);
        cl.addOption("rawlog", "FILE.rawlog", "input rawlog", true);
        cl.addOption("out", "DIR", "output folder (created)", true);
        cl.addOption("set", "section.key=value", "override an INI key", false, true);
        cl.addFlag("quiet", "print nothing but errors");
        if (!cl.parse(argc, argv)) return 0;
        run(cl.get("config"), cl.get("rawlog"), cl.get("out"), cl.getAll("set"), cl.has("quiet"));
        return 0;
    }
    catch (const std::exception& e)
    {
        std::cerr << "dekf-slam: error: " << errorText(e) << "\n";
        return 1;
    }
}

}  // namespace dekf::app
