#include <dekf/app/BatchRunner.h>
#include <dekf/app/SlamApp.h>
#include <dekf/app/Slurm.h>
#include <dekf/core/CommandLine.h>
#include <dekf/core/Gnuplot.h>
#include <dekf/core/GroundTruth.h>
#include <dekf/core/Interrupt.h>
#include <dekf/core/Progress.h>
#include <dekf/core/Trajectory.h>
#include <mrpt/system/filesystem.h>
#include <sys/resource.h>
#ifdef DEKF_HAVE_RGBD_SIM
#include <dekf/app/RgbdEvaluation.h>
#endif
#ifdef DEKF_HAVE_RENDER
#include <dekf/mapping/Render.h>
#endif

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <mutex>
#include <sstream>
#include <tuple>

namespace dekf::app
{
void PipelineSpec::load(const core::Config& cfg)
{
    frontend = cfg.getString("pipeline", "frontend", frontend);
    backend = cfg.getString("pipeline", "backend", backend);
    mapping = cfg.getString("pipeline", "mapping", mapping);
    plugins = cfg.getList("pipeline", "plugins", {});
}

namespace
{
/// The per-frame budgets: key, the budget's member, the measured stage time's member.
struct FrameBudget
{
    const char* key;
    double StageBudget::*budget;
    double RunResult::*seconds;
};
constexpr FrameBudget kFrameBudgets[] = {
    {"frame_ms", &StageBudget::frame_ms, &RunResult::runtime_s},
    {"ingest_ms", &StageBudget::ingest_ms, &RunResult::ingest_s},
    {"features_ms", &StageBudget::features_ms, &RunResult::features_s},
    {"visual_odometry_ms", &StageBudget::visual_odometry_ms, &RunResult::visual_odometry_s},
    {"association_ms", &StageBudget::association_ms, &RunResult::association_s},
    {"filter_ms", &StageBudget::filter_ms, &RunResult::filter_s},
    {"mapping_ms", &StageBudget::mapping_ms, &RunResult::mapping_s}};
constexpr const char* kWorkerBudget = "mapping_worker_ms_per_keyframe";

/// (name, budget ms, measured ms) of every budget that has a measurement.
std::vector<std::tuple<std::string, double, double>> budgetRows(const StageBudget& b,
                                                                const RunResult& r)
{
    std::vector<std::tuple<std::string, double, double>> rows;
    if (r.steps.empty()) return rows;
    const double per_frame = 1e3 / static_cast<double>(r.steps.size());
    for (const auto& f : kFrameBudgets)
        rows.emplace_back(f.key, b.*f.budget, r.*f.seconds * per_frame);
    const auto kf = r.mapping_counters.find("keyframes");
    if (kf != r.mapping_counters.end() && kf->second > 0 && r.mapping_worker_s > 0)
        rows.emplace_back(kWorkerBudget, b.mapping_worker_ms_per_keyframe,
                          1e3 * r.mapping_worker_s / static_cast<double>(kf->second));
    return rows;
}
}  // namespace

void StageBudget::load(const core::Config& cfg, const std::string& s)
{
    for (const auto& f : kFrameBudgets)
    {
        cfg.read(s, f.key, this->*f.budget);
        core::checkPositive(cfg, s, f.key, this->*f.budget);
    }
    cfg.read(s, kWorkerBudget, mapping_worker_ms_per_keyframe);
    core::checkPositive(cfg, s, kWorkerBudget, mapping_worker_ms_per_keyframe);
}

core::JsonObject budgetJson(const StageBudget& b, const RunResult& r)
{
    core::JsonObject j;
    for (const auto& [name, budget, measured] : budgetRows(b, r))
    {
        core::JsonObject e;
        e.set("budget_ms", budget).set("measured_ms", measured).set("within", measured <= budget);
        j.set(name, e);
    }
    return j;
}

std::vector<std::string> overBudget(const StageBudget& b, const RunResult& r)
{
    std::vector<std::string> lines;
    for (const auto& [name, budget, measured] : budgetRows(b, r))
    {
        if (measured <= budget) continue;
        const bool worker = name == kWorkerBudget;
        const std::string stage = name.substr(0, name.find("_ms"));
        char line[160];
        std::snprintf(line, sizeof(line), "%s %.1f ms per %s, budget %.1f ms", stage.c_str(),
                      measured, worker ? "keyframe" : "frame", budget);
        lines.emplace_back(line);
    }
    return lines;
}

void MotionTally::add(const core::Step& step)
{
    const core::MotionReport& m = step.motion;
    if (!m.reported) return;
    reported = true;
    if (m.has_chain)
    {
        has_chain = true;
        max_roll_deg = std::max(max_roll_deg, std::abs(m.chain_roll_rad) * 180.0 / M_PI);
        max_pitch_deg = std::max(max_pitch_deg, std::abs(m.chain_pitch_rad) * 180.0 / M_PI);
        max_height_m = std::max(max_height_m, std::abs(m.chain_z_m));
    }
    odometry_scale_xy = m.odometry_scale_xy;
    odometry_scale_phi = m.odometry_scale_phi;
    odometry_phi_per_m = m.odometry_phi_per_m;
    if (step.index == 0) return;  // the first frame has nothing to move from
    if (m.visual_tried)
    {
        ++visual_tried;
        if (!m.visual_ok) ++visual_failed;
        visual_inliers_sum += static_cast<double>(m.visual_inliers);
    }
    if (m.disagreed) ++disagreements;
    switch (m.source)
    {
        case core::MotionSource::Odometry:
            ++odometry;
            break;
        case core::MotionSource::Visual:
            ++visual;
            break;
        case core::MotionSource::Fused:
            ++fused;
            break;
        case core::MotionSource::None:
            if (none++ == 0)
            {
                first_none_step = step.index;
                first_none_source = step.source;
                first_none_reason = m.why_none;
            }
            break;
    }
}

std::string MotionTally::dominantSource() const
{
    if (!reported) return "";
    const std::pair<size_t, const char*> c[] = {
        {fused, "fused"}, {visual, "visual"}, {odometry, "odometry"}};
    size_t best = 0;
    const char* name = "none";
    for (const auto& [n, s] : c)
        if (n > best)
        {
            best = n;
            name = s;
        }
    return name;
}

std::string damageText(const core::InputDamage& d)
{
    std::string t = d.file + " record " + std::to_string(d.record) + " (byte " +
                    std::to_string(d.byte_offset) + "): " + d.what;
    if (d.resynchronised)
        t += "; reading went on at byte " + std::to_string(d.byte_offset + d.bytes_skipped) + " (" +
             std::to_string(d.bytes_skipped) +
             (d.bytes_skipped == 1 ? " byte skipped)" : " bytes skipped)");
    else
        t += "; the input ends there";
    return t;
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

void removeStaleTemporaries(const std::string& dir)
{
    // Left by a run killed while it wrote an output (every output goes through one of these
    // and a rename): *.tmp, *.tmp.png (renders), *.gp.run (plot scripts).
    auto endsWith = [](const std::string& s, const std::string& e)
    { return s.size() >= e.size() && s.compare(s.size() - e.size(), e.size(), e) == 0; };
    std::error_code ec;
    for (const auto& f : std::filesystem::directory_iterator(dir, ec))
    {
        const std::string name = f.path().filename().string();
        if (f.is_regular_file(ec) &&
            (endsWith(name, ".tmp") || endsWith(name, ".tmp.png") || endsWith(name, ".gp.run")))
            std::filesystem::remove(f.path(), ec);
    }
}

void writeRunFiles(const RunResult& r, const std::string& dir)
{
    core::Trajectory traj;
    for (const auto& s : r.steps)
    {
        if (!s.robot.full)
        {
            traj.push_back(core::planarPose(s.t, s.robot.x[0], s.robot.x[1], s.robot.x[2]));
            continue;
        }
        traj.push_back(core::stampedPose(s.t, s.robot.T));
    }
    std::ostringstream tum;
    tum << "# timestamp tx ty tz qx qy qz qw\n";
    for (const auto& p : traj) tum << core::formatTumLine(p) << "\n";
    core::writeFileAtomic(dir + "/trajectory.tum", tum.str());
    if (hasCameraSteps(r))
    {
        std::ostringstream cam;
        cam << "# timestamp tx ty tz qx qy qz qw (colour camera optical frame in the world)\n";
        for (const auto& p : sensorTrajectory(r)) cam << core::formatTumLine(p) << "\n";
        core::writeFileAtomic(dir + "/trajectory_camera.tum", cam.str());
    }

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

    // Per-step diagnostics: what the backend did with each frame's observations.
    if (!r.step_stats.empty() && r.step_stats.size() == r.steps.size())
    {
        std::ostringstream st;
        st << "step,time,x,y,theta_deg,std_xy_m,std_theta_deg,observations,matched,used,gated,"
              "created,static_landmarks,dynamic_landmarks,held\n";
        core::BackendStats prev;
        for (size_t k = 0; k < r.steps.size(); ++k)
        {
            const auto& s = r.steps[k];
            const auto& c = r.step_stats[k];
            const auto& P = s.robot.P;
            const double sxy = P.rows() >= 2 ? std::sqrt(std::max(0.0, P(0, 0) + P(1, 1))) : 0.0;
            const double sth = P.rows() >= 3 ? std::sqrt(std::max(0.0, P(2, 2))) : 0.0;
            std::snprintf(b, sizeof(b),
                          "%zu,%.6f,%.6f,%.6f,%.4f,%.6f,%.4f,%zu,%zu,%zu,%zu,%zu,%zu,%zu,%zu\n",
                          s.index, s.t, s.robot.x[0], s.robot.x[1], s.robot.x[2] * 180.0 / M_PI,
                          sxy, sth * 180.0 / M_PI, c.observations_seen - prev.observations_seen,
                          c.observations_matched - prev.observations_matched,
                          c.observations_used - prev.observations_used,
                          c.observations_gated - prev.observations_gated,
                          c.landmarks_created - prev.landmarks_created, c.static_landmarks,
                          c.dynamic_landmarks, c.observations_held - prev.observations_held);
            st << b;
            prev = c;
        }
        core::writeFileAtomic(dir + "/steps.csv", st.str());
    }
}

bool hasCameraSteps(const RunResult& r)
{
    for (const auto& s : r.steps)
        if (s.model == core::ObservationModel::Point3D) return true;
    return false;
}

core::Trajectory sensorTrajectory(const RunResult& r)
{
    core::Trajectory out;
    out.reserve(r.steps.size());
    for (const auto& s : r.steps)
    {
        const mrpt::poses::CPose3D T_world_robot = core::worldRobotPose(s.robot);
        const mrpt::poses::CPose3D T_world_sensor = T_world_robot + s.T_robot_sensor;
        core::StampedPose p;
        p.t = s.t;
        p.p = Eigen::Vector3d(T_world_sensor.x(), T_world_sensor.y(), T_world_sensor.z());
        p.q = Eigen::Quaterniond(T_world_sensor.getRotationMatrix().asEigen()).normalized();
        out.push_back(p);
    }
    return out;
}

bool addCameraMetrics(const RunResult& r, const std::string& rawlog_path, double max_dt_s,
                      core::JsonObject& j)
{
    const std::string path = core::stripExtension(rawlog_path) + ".gt_camera.tum";
    if (!hasCameraSteps(r) || !mrpt::system::fileExists(path)) return false;
    const core::Trajectory gt = core::readTum(path);
    const auto e = core::evaluateCameraTrajectory(sensorTrajectory(r), gt, max_dt_s, 1.0);
    j.set("ground_truth_camera", path);
    j.set("camera_pairs", e.pairs);
    j.set("camera_ate_rmse_m", e.ate_rmse_m);
    j.set("camera_rpe_trans_m_per_s", e.rpe_trans_m_per_s);
    j.set("camera_rpe_rot_deg_per_s", e.rpe_rot_deg_per_s);
    j.set("camera_rpe_windows", e.rpe_windows);
    return true;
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
        .set("mapping_s", r.mapping_s)
        .set("ingest_s", r.ingest_s)
        .set("features_s", r.features_s)
        .set("visual_odometry_s", r.visual_odometry_s)
        .set("association_s", r.association_s)
        .set("filter_s", r.filter_s)
        .set("export_s", r.export_s)
        .set("evaluation_s", r.evaluation_s)
        .set("mapping_worker_s", r.mapping_worker_s);
    j.set("stage_times", stages);
    j.set("peak_rss_mb", r.peak_rss_mb);
    j.set("map_points", r.map_points);
    j.set("landmarks_created", r.stats.landmarks_created);
    j.set("landmarks_pruned", r.stats.landmarks_pruned);
    j.set("landmarks_evicted", r.stats.landmarks_evicted);
    core::JsonObject cov;
    cov.set("static_landmarks", r.stats.static_landmarks)
        .set("dynamic_landmarks", r.stats.dynamic_landmarks)
        .set("main_covariance_side", r.stats.main_covariance_side)
        .set("individual_covariance_side", r.stats.individual_covariance_side)
        .set("individual_filters", r.stats.individual_filters)
        .set("traditional_covariance_side", r.stats.traditional_covariance_side)
        .set("held_covariance_side", r.stats.held_covariance_side);
    j.set("covariance_sizes", cov);
    j.set("observations_used", r.stats.observations_used);
    j.set("observations_gated", r.stats.observations_gated);
    j.set("observations_held", r.stats.observations_held);
    j.set("linearisation_resets", r.stats.linearisation_resets);
    j.set("pose", r.stats.full_pose ? "se3" : "planar");
    if (r.stats.full_pose)
    {
        // Steps the 6-DoF pose was predicted without a 6-DoF motion (Prediction.h).
        j.set("motion_prior_steps", r.stats.motion_prior_steps);
        j.set("motion_planar_steps", r.stats.motion_planar_steps);
    }
    size_t n_static = 0, n_dyn = 0;
    for (const auto& l : r.landmarks) (l.cls == core::LandmarkClass::Static ? n_static : n_dyn)++;
    j.set("landmarks_static", n_static);
    j.set("landmarks_dynamic", n_dyn);
    j.set("events", r.events.size());
    j.set("input_complete", r.input_damage.empty() && r.interrupted.empty());
    j.set("interrupted", !r.interrupted.empty());
    // The stages' own counts and sub-stage times, each as reported (empty: not written).
    for (const auto& [key, counts] : {std::pair<const char*, const std::map<std::string, size_t>*>{
                                          "frontend_counters", &r.frontend_counters},
                                      {"mapping_counters", &r.mapping_counters}})
    {
        if (counts->empty()) continue;
        core::JsonObject c;
        for (const auto& [k, n] : *counts) c.set(k, n);
        j.set(key, c);
    }
    for (const auto& [key, st] : {std::pair<const char*, const core::StageSeconds*>{
                                      "frontend_stage_times", &r.frontend_stage_seconds},
                                  {"backend_stage_times", &r.backend_stage_seconds},
                                  {"mapping_stage_times", &r.mapping_stage_seconds}})
    {
        if (st->empty()) continue;
        core::JsonObject t;
        for (const auto& [k, s] : *st) t.set(k + "_s", s);
        j.set(key, t);
    }
    if (!r.interrupted.empty()) j.set("interrupted_by", r.interrupted);
    if (!r.input_damage.empty())
    {
        const core::InputDamage& d0 = r.input_damage.front();
        j.set("first_bad_record", d0.record);
        j.set("first_bad_byte_offset", static_cast<int64_t>(d0.byte_offset));
        j.set("input_error", damageText(d0));
        std::vector<core::JsonObject> all;
        for (const auto& d : r.input_damage)
        {
            core::JsonObject o;
            o.set("file", d.file)
                .set("record", d.record)
                .set("byte_offset", static_cast<int64_t>(d.byte_offset))
                .set("what", d.what)
                .set("resynchronised", d.resynchronised)
                .set("bytes_skipped", static_cast<int64_t>(d.bytes_skipped));
            all.push_back(o);
        }
        j.set("input_damage", all);
    }
    if (r.motion.reported)
    {
        const MotionTally& m = r.motion;
        j.set("motion_source", m.dominantSource());
        j.set("frames_without_motion", m.framesWithoutMotion());
        core::JsonObject mo;
        mo.set("odometry", m.odometry)
            .set("visual", m.visual)
            .set("fused", m.fused)
            .set("none", m.none)
            .set("visual_tried", m.visual_tried)
            .set("visual_failed", m.visual_failed)
            .set("visual_inliers_mean",
                 m.visual_tried ? m.visual_inliers_sum / static_cast<double>(m.visual_tried) : 0.0)
            .set("disagreements", m.disagreements)
            .set("odometry_scale_xy", m.odometry_scale_xy)
            .set("odometry_scale_phi", m.odometry_scale_phi)
            .set("odometry_phi_deg_per_m", m.odometry_phi_per_m * 180.0 / M_PI);
        if (m.none > 0)
        {
            mo.set("first_without_motion", m.first_none_source);
            mo.set("first_without_motion_reason", m.first_none_reason);
        }
        if (m.has_chain)
        {
            core::JsonObject pc;
            pc.set("max_roll_deg", m.max_roll_deg)
                .set("max_pitch_deg", m.max_pitch_deg)
                .set("max_height_change_m", m.max_height_m)
                .set("max_tilt_threshold_deg", MotionTally::kPlanarMaxTiltDeg)
                .set("max_height_threshold_m", MotionTally::kPlanarMaxHeightM)
                .set("violated", m.planarViolated());
            mo.set("planar_check", pc);
        }
        j.set("motion", mo);
    }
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
        j.set("nees_position_mean", ev->nees_position_mean);
        j.set("nees_rotation_mean", ev->nees_rotation_mean);
        if (ev->dynamic_evaluated)
        {
            j.set("dynamic_landmarks_evaluated", ev->dynamic_evaluated);
            j.set("dynamic_landmark_error_mean_m", ev->dynamic_error_mean_m);
            j.set("dynamic_landmark_nees_mean", ev->dynamic_nees_mean);
        }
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

namespace
{
using Clock = std::chrono::steady_clock;
double since(Clock::time_point t0)
{
    return std::chrono::duration<double>(Clock::now() - t0).count();
}

/// Plugin loading touches process-wide state: one thread at a time (batch runs).
std::mutex& pluginMutex()
{
    static std::mutex m;
    return m;
}

/// A configured pipeline: the config and the three stages, before any input is read.
struct Pipeline
{
    core::Config cfg;
    PipelineSpec spec;
    std::unique_ptr<core::Frontend> frontend;
    std::unique_ptr<core::Backend> backend;
    std::unique_ptr<core::Mapping> mapping;
    EvaluationParams eval_params;
    StageBudget budget;
#ifdef DEKF_HAVE_RENDER
    mapping::RenderParams render_params;
#endif
    bool render_section_ignored = false;
};

Pipeline buildPipeline(const std::string& config_path, const std::vector<std::string>& overrides)
{
    Pipeline p;
    p.cfg = core::Config::fromFile(config_path, overrides);
    const core::Config& cfg = p.cfg;
    p.spec.load(cfg);
    {
        std::lock_guard<std::mutex> lock(pluginMutex());
        core::loadPlugins(p.spec.plugins);
    }
    const std::string where = cfg.origin() + ": [pipeline]";
    p.frontend = core::frontendRegistry().create(p.spec.frontend, where + " frontend");
    p.backend = core::backendRegistry().create(p.spec.backend, where + " backend");
    p.mapping = core::mappingRegistry().create(p.spec.mapping, where + " mapping");
    p.frontend->configure(cfg, "frontend");
    p.backend->configure(cfg, "backend");
    p.mapping->configure(cfg, "mapping");
    p.eval_params.load(cfg, "evaluation");
    p.budget.load(cfg, "budget");
#ifdef DEKF_HAVE_RENDER
    p.render_params.load(cfg, "render");
#else
    // Built without the OSMesa renderer: [render] has nobody to read it.
    p.render_section_ignored = cfg.hasSection("render");
    cfg.markSectionUsed("render");
#endif
    // A study config (config/paper.ini) also holds the simulator's and the study's sections:
    // those are checked by dekf-simulate and dekf-experiment.
    for (const char* s :
         {"simulation", "world", "vehicle", "sensor", "moves", "output", "experiment"})
        cfg.markSectionUsed(s);
    cfg.checkAllUsed();
    return p;
}

double sumMatching(const core::StageSeconds& st, const std::vector<std::string>& names)
{
    double s = 0;
    for (const auto& [k, v] : st)
        for (const auto& n : names)
            if (k.find(n) != std::string::npos)
            {
                s += v;
                break;
            }
    return s;
}

/// plot_error.png (robot position error and landmark count over time) and plot_states.png
/// (cumulative state-change events by new state); gnuplot, small PNGs.
std::vector<std::string> writePlots(const std::string& dir, const RunResult& r,
                                    const Evaluation& ev)
{
    std::vector<std::string> written;
    if (!core::gnuplotAvailable() || r.steps.empty()) return written;
    const double t0 = r.steps.front().t;
    {
        std::ostringstream d;
        d << "# time_s robot_position_error_m landmarks robot_nees robot_nees_position "
             "robot_nees_rotation\n";
        char b[192];
        for (size_t i = 0; i < r.steps.size(); ++i)
        {
            const double e =
                i < ev.robot_error_per_step.size() ? ev.robot_error_per_step[i] : std::nan("");
            const auto at = [i](const std::vector<double>& v)
            { return i < v.size() ? v[i] : std::nan(""); };
            std::snprintf(b, sizeof(b), "%.6f %.6g %zu %.6g %.6g %.6g\n", r.steps[i].t - t0, e,
                          i < r.landmark_count.size() ? r.landmark_count[i] : size_t{0},
                          at(ev.nees_per_step), at(ev.nees_position_per_step),
                          at(ev.nees_rotation_per_step));
            d << b;
        }
        core::writeFileAtomic(dir + "/plot_error.dat", d.str());
        std::ostringstream gp;
        gp << "set terminal pngcairo noenhanced size 800,560 font ',9'\nset output '" << dir
           << "/plot_error.png'\nset datafile missing 'nan'\nset multiplot layout 2,1\n"
           << "set grid\nset xlabel 'time since the first step [s]'\n"
           << "set title 'robot position error vs ground truth (not aligned; RGB-D: first pose "
              "anchored)'\n"
           << "set ylabel 'error [m]'\nplot '" << dir
           << "/plot_error.dat' using 1:2 with lines lw 1.5 notitle\n"
           << "set title 'landmarks with a filter'\nset ylabel 'landmarks'\nplot '" << dir
           << "/plot_error.dat' using 1:3 with steps lw 1.5 notitle\nunset multiplot\n";
        core::runGnuplot(gp.str(), dir + "/plot_error.gp", dir + "/plot_error.png");
        written.push_back("plot_error.png");
    }
    {
        std::ostringstream d;
        d << "# time_s new existing ingoing outgoing (cumulative events by new state)\n";
        size_t c[4] = {0, 0, 0, 0};
        char b[160];
        auto row = [&](double t)
        {
            std::snprintf(b, sizeof(b), "%.6f %zu %zu %zu %zu\n", t, c[0], c[1], c[2], c[3]);
            d << b;
        };
        row(0.0);
        for (const auto& e : r.events)
        {
            ++c[static_cast<int>(e.to)];
            row(core::toSeconds(e.stamp) - t0);
        }
        row(r.steps.back().t - t0);
        core::writeFileAtomic(dir + "/plot_states.dat", d.str());
        std::ostringstream gp;
        // Ingoing/outgoing on the left axis, new/existing (usually many more) on the right;
        // explicit ranges so that runs without events still plot.
        const double y1 = 1.05 * static_cast<double>(std::max<size_t>(1, std::max(c[2], c[3])));
        const double y2 = 1.05 * static_cast<double>(std::max<size_t>(1, std::max(c[0], c[1])));
        gp << "set terminal pngcairo noenhanced size 800,420 font ',9'\nset output '" << dir
           << "/plot_states.png'\nset grid\nset key top left\n"
           << "set title 'landmark state changes (cumulative, by new state)'\n"
           << "set xlabel 'time since the first step [s]'\n"
           << "set ylabel 'ingoing, outgoing events'\nset y2label 'new, existing events'\n"
           << "set yrange [0:" << y1 << "]\nset y2range [0:" << y2 << "]\nset ytics nomirror\n"
           << "set y2tics\n"
           << "plot '" << dir << "/plot_states.dat' using 1:4 with steps lw 2 title 'ingoing', "
           << "'' using 1:5 with steps lw 2 title 'outgoing', '' using 1:2 axes x1y2 with steps "
              "lw 1 dt 2 title 'new (right axis)', '' using 1:3 axes x1y2 with steps lw 1 dt 3 "
              "title 'existing (right axis)'\n";
        core::runGnuplot(gp.str(), dir + "/plot_states.gp", dir + "/plot_states.png");
        written.push_back("plot_states.png");
    }
    return written;
}

#ifdef DEKF_HAVE_RGBD_SIM
/// Per distance band, e.g. "2.5-3.5m": samples, NEES mean, error and model sigma RMS.
core::JsonObject consistencyJson(const std::vector<ConsistencyBin>& bins)
{
    core::JsonObject o;
    for (const auto& b : bins)
    {
        char name[48];
        if (std::isfinite(b.to_m))
            std::snprintf(name, sizeof(name), "%.1f-%.1fm", b.from_m, b.to_m);
        else
            std::snprintf(name, sizeof(name), "beyond_%.1fm", b.from_m);
        core::JsonObject e;
        e.set("samples", b.samples)
            .set("nees_mean", b.neesMean())
            .set("share_over_99", b.overShare())
            .set("error_rms_m", b.errorRms())
            .set("sigma_rms_m", b.sigmaRms());
        o.set(name, e);
    }
    return o;
}
#endif
}  // namespace

void SlamApp::checkConfig(const std::string& config_path, const std::vector<std::string>& overrides)
{
    (void)buildPipeline(config_path, overrides);
}

std::string SlamApp::effectiveConfig(const std::string& config_path,
                                     const std::vector<std::string>& overrides)
{
    return buildPipeline(config_path, overrides).cfg.effective();
}

RunFigures SlamApp::run(const std::string& config_path, const std::string& rawlog_path,
                        const std::string& out_dir, const std::vector<std::string>& overrides,
                        bool quiet, RunMonitor* monitor, bool verbose, bool strict)
{
    Pipeline pl = buildPipeline(config_path, overrides);
    const core::Config& cfg = pl.cfg;
    auto& frontend = pl.frontend;
    auto& backend = pl.backend;
    auto& mapping = pl.mapping;
    if (quiet)
    {
        // --quiet: the stages' routine messages (MRPT_LOG_INFO, e.g. the static map's summary)
        // stay off the terminal; warnings and errors still show.
        for (mrpt::system::COutputLogger* l :
             {static_cast<mrpt::system::COutputLogger*>(frontend.get()),
              static_cast<mrpt::system::COutputLogger*>(backend.get()),
              static_cast<mrpt::system::COutputLogger*>(mapping.get())})
            l->setMinLoggingLevel(mrpt::system::LVL_WARN);
    }
    if (verbose && !quiet) std::cout << "# dekf-slam parameters in effect\n" << cfg.effective();
    if (!quiet && pl.render_section_ignored)
        std::cout << "dekf-slam: note: built without the OSMesa renderer; [render] is ignored\n";

    ensureWritableDir(out_dir);
    removeStaleTemporaries(out_dir);
    core::writeFileAtomic(out_dir + "/config_effective.ini", cfg.effective());

    // Ground truth: the RGB-D simulator's set (<stem>.gt_objects.csv and friends), else the
    // 2-D files (core::GroundTruth::loadBeside).
    std::optional<core::GroundTruth> gt;
#ifdef DEKF_HAVE_RGBD_SIM
    std::unique_ptr<RgbdEvaluator> rgbd;
    if (RgbdEvaluator::present(rawlog_path))
    {
        rgbd = std::make_unique<RgbdEvaluator>(rawlog_path, pl.eval_params);
        core::GroundTruth g;
        g.robot = rgbd->truth().robot;
        g.origin = core::stripExtension(rawlog_path) + ".gt_*" +
                   (rgbd->hasScene() ? " (with scene)" : " (no gt_scene.ini)");
        gt = std::move(g);
    }
    else
#endif
        gt = core::GroundTruth::loadBeside(rawlog_path);

    frontend->setStrictInput(strict);
    frontend->open(rawlog_path);
    RunResult res;
    res.policy = backend->policy();
    core::Progress progress("dekf-slam", 0, "frames");
    const auto t0 = Clock::now();
    core::Step step;
    while (true)
    {
        if (core::interruptRequested())
        {
            res.interrupted = core::interruptSignalName();
            break;
        }
        const auto a = Clock::now();
        double eval_before_s = 0;
        if (!frontend->next(step)) break;
#ifdef DEKF_HAVE_RGBD_SIM
        if (rgbd)
        {
            // The map just before a change (per-object detection; a few steps per run).
            const auto e0 = Clock::now();
            if (rgbd->wantsAlive(step)) rgbd->noteAlive(step, backend->landmarks());
            eval_before_s = since(e0);
            res.evaluation_s += eval_before_s;
        }
#endif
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
        res.frontend_s += std::chrono::duration<double>(b - a).count() - eval_before_s;
        res.backend_s += std::chrono::duration<double>(c - b).count();
        res.mapping_s += std::chrono::duration<double>(d - c).count();
        res.steps.push_back(makeStepRecord(step, backend->robot()));
        res.motion.add(step);
        for (auto& e : backend->takeEvents()) res.events.push_back(e);
        const auto st = backend->stats();
        if (step.motion.reported && step.index > 0 &&
            step.motion.source == core::MotionSource::None && res.motion.none == 1 && !quiet)
            std::cerr << "dekf-slam: warning: " << step.source << ": no motion for this frame ("
                      << step.motion.why_none << "); "
                      << (st.full_pose ? "the pose is predicted by the constant-velocity prior"
                                       : "the pose is carried over unchanged")
                      << ". Frames without motion are counted in summary.json "
                         "(frames_without_motion)\n";
        res.landmark_count.push_back(st.static_landmarks + st.dynamic_landmarks);
        res.step_stats.push_back(st);
#ifdef DEKF_HAVE_RGBD_SIM
        if (rgbd)
        {
            const auto e0 = Clock::now();
            rgbd->observe(step, backend->associations());
            // The individual filters right after their updates (the dynamic landmarks only),
            // and every 256 steps the tracks to keep (all landmarks).
            if (st.dynamic_landmarks > 0 && rgbd->hasScene())
                rgbd->observeDynamic(step, backend->landmarksOfClass(core::LandmarkClass::Dynamic));
            if (res.steps.size() % 256 == 0) rgbd->retain(backend->landmarks(), res.events);
            res.evaluation_s += since(e0);
        }
#endif
        if (monitor)
        {
            monitor->frames = res.steps.size();
            monitor->fraction = frontend->fractionRead();
        }
        else
            progress.update(res.steps.size(), frontend->fractionRead());
    }
    progress.finish();
    res.input_damage = frontend->inputDamage();
    res.frontend_counters = frontend->counters();
    // Said even under --quiet; a batch (monitor) says it in its own summary instead.
    for (const auto& d : res.input_damage)
        if (!monitor) std::cerr << "dekf-slam: warning: " << damageText(d) << "\n";
    if (!res.input_damage.empty() && !monitor)
        std::cerr << "dekf-slam: warning: the input was not read whole; the outputs in " << out_dir
                  << " are those of the " << res.steps.size()
                  << " frames read (summary.json input_complete: false)\n";
    if (!res.interrupted.empty() && !monitor)
        std::cerr << "dekf-slam: " << res.interrupted << ": stopped after " << res.steps.size()
                  << " frames; writing their outputs into " << out_dir
                  << " (summary.json interrupted: true)\n";
    res.runtime_s = since(t0) - res.evaluation_s;
    res.landmarks = backend->landmarks();
    res.stats = backend->stats();
    // Sub-stage split of the measured stage times (names reported by the stages).
    res.frontend_stage_seconds = frontend->stageSeconds();
    res.backend_stage_seconds = backend->stageSeconds();
    res.features_s = std::min(res.frontend_s, sumMatching(res.frontend_stage_seconds,
                                                          {"feature", "depth", "descriptor"}));
    res.visual_odometry_s = std::min(res.frontend_s - res.features_s,
                                     sumMatching(res.frontend_stage_seconds, {"visual_odometry"}));
    res.ingest_s = res.frontend_s - res.features_s - res.visual_odometry_s;
    res.association_s =
        std::min(res.backend_s, sumMatching(res.backend_stage_seconds, {"assoc", "match"}));
    res.filter_s = res.backend_s - res.association_s;

    // Outputs. Errors of the renders and plots come after everything else is written.
    const auto tx = Clock::now();
    writeRunFiles(res, out_dir);
    mapping->write(out_dir);
    const core::MapPoints map = mapping->staticPoints();
    res.map_points = map.xyz.size();
    res.mapping_stage_seconds = mapping->stageSeconds();
    res.mapping_worker_s = sumMatching(res.mapping_stage_seconds, {"map_worker_cpu"});
    res.mapping_counters = mapping->counters();
    res.export_s += since(tx);

    const auto te = Clock::now();
    std::optional<Evaluation> ev;
    // Ground truth drawn in the estimate's frame (renders).
    std::vector<Eigen::Vector3d> gt_in_map;
    if (gt)
        for (const auto& g : gt->robot) gt_in_map.push_back(g.p);
    // No frame (an interrupt before the first one): no error figures, rather than zeros.
    const bool evaluable = gt && !res.steps.empty();
    if (gt && !evaluable)
        std::fprintf(stderr,
                     "dekf-slam: no frame was processed: no figures against the ground "
                     "truth in summary.json\n");
#ifdef DEKF_HAVE_RGBD_SIM
    if (rgbd && evaluable)
    {
        // The RGB-D map starts at the origin, the simulated world elsewhere: robot errors over
        // time are taken after anchoring the first pose (ATE and RPE do not depend on it).
        const auto anchor =
            firstPoseAnchor(res.steps, gt->robot, pl.eval_params.max_time_difference_s);
        ev = evaluate(anchoredSteps(res.steps, anchor), res.landmarks, res.events, *gt,
                      pl.eval_params);
        for (auto& p : gt_in_map) p = anchor.inverse(p);
    }
    else
#endif
        if (evaluable)
        ev = evaluate(res.steps, res.landmarks, res.events, *gt, pl.eval_params);
    core::JsonObject extra;
    bool have_extra = false;
    RunFigures fig;
#ifdef DEKF_HAVE_RGBD_SIM
    if (rgbd && ev)
    {
        const RgbdEvaluation rv = rgbd->finish(res.steps, res.landmarks, res.events, map);
        rgbd->writeTracks(out_dir + "/evaluation_landmarks.csv");
        ev->landmark_error_mean_m = rv.landmark_error_mean_m;
        ev->landmark_error_unmoved_mean_m = rv.landmark_error_unmoved_mean_m;
        ev->landmarks_evaluated = rv.landmarks_evaluated;
        ev->moved_landmarks = rv.detection.moved_landmarks;
        ev->ingoing = rv.detection.ingoing;
        ev->outgoing = rv.detection.outgoing;
        extra.set("evaluation", "rgbd")
            .set("ground_truth_scene", rv.has_scene)
            .set("map_contamination_points", rv.contamination.inside)
            .set("map_contamination_by_place",
                 [&]
                 {
                     core::JsonObject o;
                     for (const auto& [name, n] : rv.contamination_by_place) o.set(name, n);
                     return o;
                 }())
            .set("landmark_error_median_m", rv.landmark_error_median_m)
            .set("landmarks_few_observations", rv.landmarks_few_observations)
            .set("landmarks_on_removed_objects", rv.landmarks_on_removed)
            .set("observations_off_surface_share", rv.observations_off_label_share)
            .set("landmark_truth_spread_median_m", rv.truth_spread_median_m)
            .set("landmarks_truth_spread_over_5cm", rv.landmarks_spread_over_5cm)
            .set("landmark_nees_mean", rv.landmark_nees.neesMean())
            .set("landmark_nees_landmarks", rv.landmark_nees.samples)
            .set("landmark_nees_share_over_99", rv.landmark_nees.overShare())
            .set("landmark_nees_by_distance", consistencyJson(rv.landmark_nees_by_distance))
            .set("observation_depth_by_distance", consistencyJson(rv.observation_depth_by_distance))
            .set("dynamic_landmark_nees_per_update",
                 [&]
                 {
                     core::JsonObject o;
                     o.set("landmarks", rv.dynamic_landmarks)
                         .set("updates", rv.dynamic_nees.samples)
                         .set("nees_mean", rv.dynamic_nees.neesMean())
                         .set("nees_median", rv.dynamic_nees_median)
                         .set("share_over_99", rv.dynamic_nees.overShare())
                         .set("error_rms_m", rv.dynamic_nees.errorRms())
                         .set("sigma_rms_m", rv.dynamic_nees.sigmaRms())
                         .set("updates_on_changed_objects", rv.dynamic_nees_on_changed.samples)
                         .set("nees_mean_on_changed_objects",
                              rv.dynamic_nees_on_changed.neesMean());
                     return o;
                 }())
            .set("moved_objects", rv.detection.moved_objects)
            .set("moved_landmarks_outgoing", rv.detection.moved_landmarks_outgoing)
            .set("moved_landmarks_ingoing", rv.detection.moved_landmarks_ingoing)
            .set("ingoing_not_reobservable", rv.detection.ingoing_not_reobservable)
            .set("ingoing_found", rv.detection.ingoing.found)
            .set("outgoing_found", rv.detection.outgoing.found)
            .set("anchor_offset_m", rv.anchor_offset_m)
            .set("changes",
                 [&]
                 {
                     // Per change: the landmarks the per-object rule looks at (eligible) and
                     // those of them with a correct event in the change's window.
                     core::JsonObject o;
                     const auto& moves = rgbd->truth().moves;
                     for (size_t k = 0; k < moves.size() && k < rv.detection.changes.size(); ++k)
                     {
                         const auto& c = rv.detection.changes[k];
                         core::JsonObject e;
                         e.set("object", moves[k].name)
                             .set("action", moves[k].action)
                             .set("frame", moves[k].frame)
                             .set("outgoing_eligible", c.outgoing_eligible)
                             .set("outgoing_with_event", c.outgoing_with_event)
                             .set("ingoing_eligible", c.ingoing_eligible)
                             .set("ingoing_with_event", c.ingoing_with_event);
                         o.set(moves[k].event, e);
                     }
                     return o;
                 }());
        have_extra = true;
        fig.map_contamination = rv.contamination.fraction();
        fig.landmark_nees_mean = rv.landmark_nees.neesMean();
        fig.dynamic_update_nees_sum = rv.dynamic_nees.nees_sum;
        fig.dynamic_updates = rv.dynamic_nees.samples;
        fig.dynamic_update_nees_on_changed_sum = rv.dynamic_nees_on_changed.nees_sum;
        fig.dynamic_updates_on_changed = rv.dynamic_nees_on_changed.samples;
        fig.has_objects = true;
        fig.ingoing_objects = rv.detection.ingoing_objects;
        fig.outgoing_objects = rv.detection.outgoing_objects;
        fig.false_dynamic_objects = rv.detection.false_dynamic_objects;
    }
#endif
    res.evaluation_s += since(te);

    std::vector<std::string> output_errors;
    const auto tp = Clock::now();
    if (ev)
    {
        try
        {
            writePlots(out_dir, res, *ev);
        }
        catch (const std::exception& e)
        {
            output_errors.push_back("plots: " + errorText(e));
        }
    }
#ifdef DEKF_HAVE_RENDER
    if (pl.render_params.enabled && (!map.xyz.empty() || !res.landmarks.empty()))
    {
        mapping::RenderScene scene;
        scene.points = map.xyz;
        scene.points_bgr = map.bgr;
        for (const auto& l : res.landmarks)
        {
            mapping::RenderScene::Landmark rl;
            rl.p = l.p_world;
            rl.dynamic = l.cls == core::LandmarkClass::Dynamic;
            rl.located = l.located;
            rl.has_old_place = l.has_old_place;
            rl.p_old = l.p_old;
            scene.landmarks.push_back(rl);
        }
        for (const auto& s : res.steps)
            scene.trajectory_est.emplace_back(s.robot.x[0], s.robot.x[1], 0.0);
        scene.trajectory_gt = gt_in_map;
        for (const bool topdown : {true, false})
        {
            const std::string name = topdown ? "render_topdown.png" : "render_3d.png";
            try
            {
                if (topdown)
                    mapping::renderTopdown(scene, pl.render_params, out_dir + "/" + name);
                else
                    mapping::renderPerspective(scene, pl.render_params, out_dir + "/" + name);
            }
            catch (const std::exception& e)
            {
                output_errors.push_back(name + ": " + errorText(e));
            }
        }
    }
#endif
    res.export_s += since(tp);
    struct rusage ru
    {
    };
    if (getrusage(RUSAGE_SELF, &ru) == 0)
        res.peak_rss_mb = static_cast<double>(ru.ru_maxrss) / 1024.0;

    core::JsonObject j = summaryJson(res, ev, gt ? gt->origin : "");
    if (have_extra) j.set("rgbd_evaluation", extra);
    j.set("stage_budgets", budgetJson(pl.budget, res));
    if (have_extra)
    {
        j.set("map_contamination", fig.map_contamination);
        // Per object (docs/apps.md, "Detections per object").
        for (const bool out : {false, true})
        {
            const ObjectDetectionCounts& c = out ? fig.outgoing_objects : fig.ingoing_objects;
            const std::string k = out ? "outgoing_objects_" : "ingoing_objects_";
            j.set(k + "expected", c.expected);
            j.set(k + "found", c.found);
            j.set(k + "declared", c.declared);
            j.set(k + "declared_wrong", c.declared_wrong);
            j.set((out ? "outgoing" : "ingoing") + std::string("_object_precision"), c.precision());
            j.set((out ? "outgoing" : "ingoing") + std::string("_object_recall"), c.recall());
        }
        j.set("false_dynamic_objects", fig.false_dynamic_objects);
    }
    addCameraMetrics(res, rawlog_path, pl.eval_params.max_time_difference_s, j);
    j.set("rawlog", rawlog_path);
    j.set("config", config_path);
    std::string all_errors;
    for (const auto& e : output_errors) all_errors += (all_errors.empty() ? "" : "; ") + e;
    if (!output_errors.empty()) j.set("output_errors", all_errors);
    core::writeFileAtomic(out_dir + "/summary.json", j.dump() + "\n");

    fig.frames = res.steps.size();
    fig.fps = res.runtime_s > 0 ? static_cast<double>(res.steps.size()) / res.runtime_s : 0.0;
    fig.policy = res.policy;
    if (ev)
    {
        fig.ate_rmse_m = ev->ate_rmse_m;
        fig.landmark_error_mean_m = ev->landmark_error_mean_m;
        fig.ingoing_precision = ev->ingoing.precision();
        fig.ingoing_recall = ev->ingoing.recall();
        fig.outgoing_precision = ev->outgoing.precision();
        fig.outgoing_recall = ev->outgoing.recall();
        fig.ingoing = ev->ingoing;
        fig.outgoing = ev->outgoing;
        fig.nees_mean = ev->nees_mean;
        fig.nees_position_mean = ev->nees_position_mean;
        fig.nees_rotation_mean = ev->nees_rotation_mean;
        fig.dynamic_nees_sum = ev->dynamic_nees_sum;
        fig.dynamic_evaluated = ev->dynamic_evaluated;
    }
    fig.pose_dim = !res.steps.empty() && res.steps.back().robot.full ? 6 : 3;
    fig.interrupted = !res.interrupted.empty();
    fig.input_complete = res.input_damage.empty() && !fig.interrupted;
    if (!res.input_damage.empty())
        fig.input_error = damageText(res.input_damage.front());
    else if (fig.interrupted)
        fig.input_error = "interrupted by " + res.interrupted + " after " +
                          std::to_string(res.steps.size()) + " frames";
    fig.runtime_s = res.runtime_s;
    if (!quiet)
    {
        std::printf("dekf-slam: %zu frames in %.3f s (%.1f fps, %s), outputs in %s\n",
                    res.steps.size(), res.runtime_s, fig.fps, res.policy.c_str(), out_dir.c_str());
        if (ev)
            std::printf("  robot error mean %.3f m, ATE %.3f m, landmark error %.3f m, NEES %.2f\n",
                        ev->robot_error_mean_m, ev->ate_rmse_m, ev->landmark_error_mean_m,
                        ev->nees_mean);
        const auto over = overBudget(pl.budget, res);
        if (!over.empty())
        {
            std::string text;
            for (const auto& l : over) text += (text.empty() ? "" : "; ") + l;
            std::printf("  over budget ([budget], summary.json stage_budgets): %s\n", text.c_str());
        }
        std::printf("  observations: %zu used, %zu gated", res.stats.observations_used,
                    res.stats.observations_gated);
        if (res.stats.observations_held)
            std::printf(", %zu held (lone anchors, backend anchor_quorum)",
                        res.stats.observations_held);
        std::printf("\n");
        if (res.stats.linearisation_resets)
            std::printf(
                "  linearisation: %zu resets (a robot correction outside its prior's 99.9 %% "
                "bound, backend jacobians = observability_constrained)\n",
                res.stats.linearisation_resets);
        const MotionTally& m = res.motion;
        if (m.reported)
        {
            std::printf("  motion: %zu fused, %zu visual, %zu odometry, %zu none", m.fused,
                        m.visual, m.odometry, m.none);
            if (m.visual_tried)
                std::printf("; visual odometry failed on %zu of %zu frames", m.visual_failed,
                            m.visual_tried);
            if (m.disagreements) std::printf(", disagreed with odometry on %zu", m.disagreements);
            std::printf("\n");
        }
        if (m.planarViolated() && !res.stats.full_pose)  // se3 models the tilt
            std::fprintf(stderr,
                         "dekf-slam: warning: the sensor does not move in a plane (visual "
                         "odometry: roll up to %.1f deg, pitch %.1f deg, height change %.2f m; "
                         "thresholds %.0f deg, %.2f m): the planar pose model does not hold\n",
                         m.max_roll_deg, m.max_pitch_deg, m.max_height_m,
                         MotionTally::kPlanarMaxTiltDeg, MotionTally::kPlanarMaxHeightM);
    }
    if (res.motion.none > 0)
        std::fprintf(stderr,
                     "dekf-slam: warning: %zu of %zu frames had no motion (first: %s: %s); their "
                     "pose was %s\n",
                     res.motion.none, res.steps.size() > 0 ? res.steps.size() - 1 : 0,
                     res.motion.first_none_source.c_str(), res.motion.first_none_reason.c_str(),
                     res.stats.full_pose ? "predicted by the constant-velocity prior (pose = se3)"
                                         : "carried over unchanged");
    if (!output_errors.empty())
        throw std::runtime_error("writing the renders/plots into '" + out_dir +
                                 "' failed (the other outputs are valid): " + all_errors);
    return fig;
}

int SlamApp::submitBatch(const core::CommandLine& cl, size_t runs, const SlurmOptions& opt)
{
    // The tasks and the merge job run this program on the same command line, with
    // --batch-task or --batch-merge in place of the Slurm options.
    std::vector<std::string> args = {selfExecutable()};
    for (auto& a : cl.argumentsOf(
             {"config", "rawlog", "rawlog-list", "out", "set", "strict", "quiet", "verbose"}))
        args.push_back(a);
    // Problems common to every run (config, parameters, out folder) fail here, not in a task.
    (void)effectiveConfig(cl.get("config"), cl.getAll("set"));
    ensureWritableDir(cl.get("out"));
    auto task = args, merge = args;
    task.push_back("--batch-task");
    task.push_back("{TASK}");
    merge.push_back("--batch-merge");
    const SlurmSubmission sub =
        submitToSlurm(opt, "dekf-slam", runs, task, merge, cl.get("out") + "/slurm");
    if (!cl.has("quiet") || opt.wait)
        std::printf(
            "dekf-slam: submitted job array %s (%zu tasks, a rawlog each) and merge job "
            "%s after it; scripts and logs in %s; table in %s/batch_summary.csv\n",
            sub.array_job.c_str(), runs, sub.merge_job.c_str(), sub.folder.c_str(),
            cl.get("out").c_str());
    return slurmExitStatus("dekf-slam", sub, opt.wait);
}

int SlamApp::main(int argc, const char* const* argv)
{
    try
    {
        core::CommandLine cl("dekf-slam",
                             "Runs the dekf pipeline over one or several MRPT rawlogs.");
        cl.addOption("config", "FILE.ini", "pipeline configuration", true);
        cl.addOption("rawlog", "FILE.rawlog",
                     "input rawlog; repeat it or give a quoted glob ('dir/*.rawlog') for a batch",
                     false, true);
        cl.addOption("rawlog-list", "FILE",
                     "batch: a file with one rawlog per line (# comments; relative paths are "
                     "relative to the list's folder)");
        cl.addOption("out", "DIR",
                     "output folder (created; required); a batch writes DIR/<stem>/ per rawlog "
                     "and DIR/batch_summary.{csv,md}");
        cl.addOption("jobs", "N", "batch: runs in parallel (default 1)");
        cl.addOption("set", "section.key=value", "override an INI key", false, true);
        cl.addFlag("quiet", "print nothing but errors");
        cl.addFlag("verbose",
                   "also print the parameters in effect (always in DIR/config_effective.ini)");
        cl.addFlag("resume",
                   "batch: do not redo a run whose folder holds a finished run of the same "
                   "parameters and rawlog (DIR/<stem>/batch_row); redo the others");
        cl.addFlag("strict",
                   "a corrupt or truncated record is an error (exit 1); without it the run keeps "
                   "the frames it can read, skips to the next readable record or stops there, "
                   "and exits with 3");
        cl.addFlag("batch-slurm",
                   "batch: submit it to Slurm as a job array (a rawlog per task, each into "
                   "DIR/<stem>/) and a merge job that writes DIR/batch_summary.{csv,md} after "
                   "them; job scripts and logs in DIR/slurm/");
        cl.addOption("batch-task", "I",
                     "batch: run only rawlog I (0-based) of the batch into its folder and leave "
                     "its row for --batch-merge (what a Slurm task runs)");
        cl.addFlag("batch-merge",
                   "batch: run nothing; write the table from the rows the runs left (what the "
                   "merge job runs); a run without a row is \"not_run\"");
        SlurmOptions::addOptions(cl);
        if (!cl.parse(argc, argv)) return 0;
        const auto rawlogs = BatchRunner::expandRawlogs(cl.getAll("rawlog"), cl.get("rawlog-list"));
        if (rawlogs.empty())
            throw core::CommandLineError("missing required option --rawlog (or --rawlog-list)\n" +
                                         cl.usage());
        if (!cl.has("out"))
            throw core::CommandLineError("missing required option --out\n" + cl.usage());
        const int64_t jobs = cl.getInt("jobs", 1);
        if (jobs < 1) throw core::CommandLineError("option --jobs must be >= 1");
        const bool strict = cl.has("strict");
        const int modes = (cl.has("batch-slurm") ? 1 : 0) + (cl.has("batch-task") ? 1 : 0) +
                          (cl.has("batch-merge") ? 1 : 0);
        if (modes > 1)
            throw core::CommandLineError(
                "options --batch-slurm, --batch-task and --batch-merge exclude each other");
        if (cl.has("batch-slurm"))
            return submitBatch(cl, rawlogs.size(), SlurmOptions::fromCommandLine(cl));
        core::installInterruptHandlers();
        if (cl.has("batch-task"))
        {
            const int64_t task = cl.getInt("batch-task", 0);
            if (task < 0)
                throw core::CommandLineError("option --batch-task " + cl.get("batch-task") +
                                             ": must be >= 0");
            const BatchRow row =
                BatchRunner().runOne(cl.get("config"), rawlogs, static_cast<size_t>(task),
                                     cl.get("out"), cl.getAll("set"), cl.has("quiet"), strict);
            if (!row.ok)
            {
                std::cerr << "dekf-slam: error: " << row.rawlog << ": " << row.error << "\n";
                return 1;
            }
            if (row.figures.interrupted) return 128 + core::interruptSignal();
            return row.figures.input_complete ? 0 : kExitPartialInput;
        }
        if (rawlogs.size() == 1 && !cl.has("batch-merge"))
        {
            const RunFigures f =
                run(cl.get("config"), rawlogs.front(), cl.get("out"), cl.getAll("set"),
                    cl.has("quiet"), nullptr, cl.has("verbose"), strict);
            if (f.interrupted) return 128 + core::interruptSignal();
            return f.input_complete ? 0 : kExitPartialInput;
        }
        BatchRunner batch;
        const auto rows =
            cl.has("batch-merge")
                ? batch.merge(cl.get("config"), rawlogs, cl.get("out"), cl.getAll("set"),
                              cl.has("quiet"), strict)
                : batch.run(cl.get("config"), rawlogs, cl.get("out"), cl.getAll("set"),
                            static_cast<int>(jobs), cl.has("quiet"), strict, cl.has("resume"));
        size_t failed = 0, partial = 0;
        for (const auto& r : rows)
        {
            failed += r.ok ? 0 : 1;
            partial += BatchRunner::statusOf(r) == "partial" ? 1 : 0;
        }
        if (partial)
        {
            for (const auto& r : rows)
                if (BatchRunner::statusOf(r) == "partial")
                    std::cerr << "dekf-slam: warning: partial input: "
                              << (r.resumed ? r.rawlog + ": " + r.error : r.figures.input_error)
                              << "\n";
            std::cerr << "dekf-slam: " << partial << " of " << rows.size()
                      << " runs read only part of their input (status \"partial\" in "
                      << cl.get("out") << "/batch_summary.csv)\n";
        }
        if (core::interruptRequested())
        {
            std::cerr << "dekf-slam: " << core::interruptSignalName()
                      << ": the batch stopped; runs not started are \"not_run\" in "
                      << cl.get("out") << "/batch_summary.csv\n";
            return 128 + core::interruptSignal();
        }
        if (failed)
        {
            for (const auto& r : rows)
                if (!r.ok) std::cerr << "dekf-slam: error: " << r.rawlog << ": " << r.error << "\n";
            std::cerr << "dekf-slam: " << failed << " of " << rows.size() << " runs failed (see "
                      << cl.get("out") << "/batch_summary.csv)\n";
            return 1;
        }
        return partial ? kExitPartialInput : 0;
    }
    catch (const std::exception& e)
    {
        std::cerr << "dekf-slam: error: " << errorText(e) << "\n";
        return 1;
    }
}

}  // namespace dekf::app
