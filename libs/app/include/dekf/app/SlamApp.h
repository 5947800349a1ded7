#pragma once
/// \file SlamApp.h
/// `dekf-slam --config FILE.ini --rawlog FILE.rawlog --out DIR [--set section.key=value]...`
///
/// Runs the pipeline chosen in [pipeline] (frontend, backend, mapping, plugins) over a rawlog
/// and writes DIR/trajectory.tum, DIR/landmarks.csv, DIR/events.csv, DIR/summary.json and
/// DIR/config_effective.ini (and the mapping stage's products, the renders
/// render_topdown.png / render_3d.png, and with ground truth plot_error.png / plot_states.png).
///
/// Several rawlogs (`--rawlog` repeated, a quoted glob `--rawlog 'dir/*.rawlog'`, or
/// `--rawlog-list FILE`) run as a batch, `--jobs N` at a time, each into DIR/<stem>/, with
/// DIR/batch_summary.csv and DIR/batch_summary.md (see BatchRunner.h and docs/apps.md).

#include <dekf/app/Evaluation.h>
#include <dekf/core/CommandLine.h>
#include <dekf/core/Config.h>
#include <dekf/core/Json.h>
#include <dekf/core/Stages.h>
#include <dekf/core/Trajectory.h>

#include <atomic>
#include <limits>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace dekf::app
{
/// Output of a pipeline run held in memory (also used by dekf-experiment).
/// Where the run's motion came from (summary.json `motion_source`, `frames_without_motion`,
/// `motion`), from the frontend's per-step MotionReport.
struct MotionTally
{
    bool reported = false;  ///< the frontend reports its motion (the RGB-D frontend)
    /// Steps after the first by source.
    size_t odometry = 0, visual = 0, fused = 0, none = 0;
    size_t visual_tried = 0, visual_failed = 0, disagreements = 0;
    double visual_inliers_sum = 0;
    /// The first step without motion and why.
    size_t first_none_step = 0;
    std::string first_none_source, first_none_reason;
    /// Planar check from the visual odometry chain: largest |roll|, |pitch|, |height change|.
    bool has_chain = false;
    double max_roll_deg = 0, max_pitch_deg = 0, max_height_m = 0;
    /// Online odometry calibration at the end.
    double odometry_scale_xy = 1, odometry_scale_phi = 1, odometry_phi_per_m = 0;

    void add(const core::Step& step);
    size_t framesWithoutMotion() const { return none; }
    /// The source of most steps ("none" when no step had motion; "" when not reported).
    std::string dominantSource() const;
    /// Beyond these the sensor does not move in a plane: 5 deg of tilt puts a point 3 m away
    /// 26 cm off its planar prediction, 10 cm of height change is more than a floor's unevenness.
    static constexpr double kPlanarMaxTiltDeg = 5.0;
    static constexpr double kPlanarMaxHeightM = 0.10;
    bool planarViolated() const
    {
        return has_chain && (max_roll_deg > kPlanarMaxTiltDeg ||
                             max_pitch_deg > kPlanarMaxTiltDeg || max_height_m > kPlanarMaxHeightM);
    }
};

/// Per-frame time budgets of the stages ([budget], milliseconds; issue 16). The defaults split
/// 30 fps on two cores: the main thread's stages share one frame period (33.3 ms), the static
/// map's worker has the other core (at most one keyframe per frame). summary.json
/// `stage_budgets` reports each measured time against its budget; nothing fails on it.
struct StageBudget
{
    double frame_ms = 33.3;
    double ingest_ms = 1.0;
    double features_ms = 12.0;
    double visual_odometry_ms = 3.0;
    double association_ms = 5.0;
    double filter_ms = 10.0;
    double mapping_ms = 2.0;
    double mapping_worker_ms_per_keyframe = 15.0;
    void load(const core::Config& cfg, const std::string& section = "budget");
};

struct RunResult;
/// One entry per budget: {"budget_ms", "measured_ms", "within"}; measured per frame (the worker:
/// per keyframe, absent without a "keyframes" mapping counter or with none).
core::JsonObject budgetJson(const StageBudget& b, const RunResult& r);
/// One line per stage over its budget ("features 15.3 ms per frame, budget 12"); empty: none.
std::vector<std::string> overBudget(const StageBudget& b, const RunResult& r);

struct RunResult
{
    MotionTally motion;
    std::vector<StepRecord> steps;
    std::vector<core::LandmarkEstimate> landmarks;
    std::vector<core::StateEvent> events;
    core::BackendStats stats;
    std::string policy;
    double runtime_s = 0;
    double frontend_s = 0, backend_s = 0, mapping_s = 0;
    /// Per-stage times (summary.json stage_times): ingest + features = frontend_s,
    /// association + filter = backend_s, mapping_s = the mapping stage's update(), export_s =
    /// writing every output (run files, map products, renders, plots).
    double ingest_s = 0, features_s = 0, association_s = 0, filter_s = 0, export_s = 0;
    /// The frontend's motion estimation (visual odometry, fusion): part of frontend_s, not of
    /// ingest_s or features_s.
    double visual_odometry_s = 0;
    double evaluation_s = 0;  ///< ground-truth evaluation (not part of runtime_s)
    /// CPU time of the mapping stage's own worker thread, when it has one (static_map with
    /// async = true: mapping_s is then only the hand-over in the main loop).
    double mapping_worker_s = 0;
    double peak_rss_mb = 0;              ///< process peak resident set size (getrusage ru_maxrss)
    size_t map_points = 0;               ///< points of the mapping stage's static map
    std::vector<size_t> landmark_count;  ///< landmarks with a filter after each step
    /// Backend statistics after each step (steps.csv); may be empty.
    std::vector<core::BackendStats> step_stats;
    /// What the frontend could not read (empty: the whole input was read).
    std::vector<core::InputDamage> input_damage;
    /// The signal that stopped the run before the end of its input ("SIGINT"; empty: none).
    std::string interrupted;
    /// The frontend's counts of input dropped without failing (Frontend::counters()).
    std::map<std::string, size_t> frontend_counters;
    /// The mapping stage's counts (Mapping::counters(), e.g. keyframes) and sub-stage times.
    std::map<std::string, size_t> mapping_counters;
    /// Each stage's own sub-stage times (stageSeconds(); summary.json frontend_stage_times,
    /// backend_stage_times, mapping_stage_times).
    core::StageSeconds frontend_stage_seconds, backend_stage_seconds, mapping_stage_seconds;
};

/// Removes the temporaries a killed run leaves in `dir` (*.tmp, *.tmp.png, *.gp.run).
void removeStaleTemporaries(const std::string& dir);

/// Writes trajectory.tum, landmarks.csv, events.csv, (with step_stats) steps.csv and (RGB-D
/// runs) trajectory_camera.tum into `dir`.
void writeRunFiles(const RunResult& r, const std::string& dir);
/// The sensor's frame in the world per step: the planar robot pose (as trajectory.tum) composed
/// with the step's T_robot_sensor (RGB-D: the colour camera's optical frame).
core::Trajectory sensorTrajectory(const RunResult& r);
/// True when some step observed 3-D points (RGB-D): trajectory_camera.tum is written.
bool hasCameraSteps(const RunResult& r);
/// Adds camera_ate_rmse_m, camera_rpe_trans_m_per_s, camera_rpe_rot_deg_per_s, camera_pairs,
/// camera_rpe_windows and ground_truth_camera to `j` when `<rawlog stem>.gt_camera.tum` exists
/// and the run has camera steps (TUM definitions, core::evaluateCameraTrajectory). Returns
/// whether it did.
bool addCameraMetrics(const RunResult& r, const std::string& rawlog_path, double max_dt_s,
                      core::JsonObject& j);
/// Summary fields common to dekf-slam and dekf-experiment.
core::JsonObject summaryJson(const RunResult& r, const std::optional<Evaluation>& ev,
                             const std::string& gt_origin);

/// Headline figures of one run (batch_summary rows); NaN where not evaluated.
struct RunFigures
{
    size_t frames = 0;
    double fps = 0;
    std::string policy;
    double ate_rmse_m = std::numeric_limits<double>::quiet_NaN();
    double landmark_error_mean_m = std::numeric_limits<double>::quiet_NaN();
    double map_contamination = std::numeric_limits<double>::quiet_NaN();
    double ingoing_precision = std::numeric_limits<double>::quiet_NaN();
    double ingoing_recall = std::numeric_limits<double>::quiet_NaN();
    double outgoing_precision = std::numeric_limits<double>::quiet_NaN();
    double outgoing_recall = std::numeric_limits<double>::quiet_NaN();
    /// Mean robot NEES over the steps (pose dimension) and the dynamic landmarks' mean NEES at
    /// the end with their count (summary.json nees_mean, dynamic_landmark_nees_mean).
    double nees_mean = std::numeric_limits<double>::quiet_NaN();
    /// The position part and the rotation part alone (summary.json nees_position_mean,
    /// nees_rotation_mean), and the static landmarks' NEES at the end (RGB-D evaluation with
    /// the scene: rgbd_evaluation.landmark_nees_mean).
    double nees_position_mean = std::numeric_limits<double>::quiet_NaN();
    double nees_rotation_mean = std::numeric_limits<double>::quiet_NaN();
    double landmark_nees_mean = std::numeric_limits<double>::quiet_NaN();
    /// RGB-D evaluation with the scene: the dynamic landmarks' NEES right after each update,
    /// summed, and the number of updates (rgbd_evaluation.dynamic_landmark_nees_per_update).
    double dynamic_update_nees_sum = 0;
    size_t dynamic_updates = 0;
    /// The same over the updates whose observation hit an object that really changed
    /// (rgbd_evaluation.dynamic_landmark_nees_per_update.*_on_changed_objects).
    double dynamic_update_nees_on_changed_sum = 0;
    size_t dynamic_updates_on_changed = 0;
    double dynamic_nees_sum = 0;
    size_t dynamic_evaluated = 0;
    int pose_dim = 3;
    double runtime_s = 0;  ///< pipeline time (summary.json runtime_s)
    /// Per-event counts (zero without ground truth).
    DetectionCounts ingoing, outgoing;
    /// RGB-D evaluation only (has_objects): per-object change detection and the surfaces that
    /// never change but were declared (summary.json keys of the same names).
    bool has_objects = false;
    ObjectDetectionCounts ingoing_objects, outgoing_objects;
    size_t false_dynamic_objects = 0;
    /// False when part of the input could not be read (summary.json input_complete); the
    /// outputs are those of the frames read. `input_error` names the first bad record.
    bool input_complete = true;
    std::string input_error;
    /// Stopped by SIGINT/SIGTERM (core/Interrupt.h); input_complete is then false.
    bool interrupted = false;
};

/// Progress of a run read by another thread (batch progress line).
struct RunMonitor
{
    std::atomic<size_t> frames{0};
    std::atomic<double> fraction{0.0};  ///< of the input read, 0..1
};

/// Exit status of dekf-slam and dekf-experiment when part of an input could not be read: the
/// outputs are valid and cover the frames read (README, "Exit status").
constexpr int kExitPartialInput = 3;

/// One line for the terminal and tables: "FILE record N (byte X): what; ...".
std::string damageText(const core::InputDamage& d);

struct SlurmOptions;

class SlamApp
{
   public:
    /// Returns the process exit code (kExitPartialInput when part of an input could not be
    /// read but the outputs are valid); prints errors to stderr.
    int main(int argc, const char* const* argv);
    /// Runs with parsed arguments; throws on any error. With `monitor`, progress goes there
    /// instead of the terminal. Thread-safe: each call owns its stages.
    /// `verbose` prints the parameters in effect (they are always in config_effective.ini).
    /// Not `strict`, a corrupt or truncated record does not stop the run: the frontend goes on
    /// at the next readable record or ends the input there, the outputs are those of the
    /// frames read, and the figures say input_complete = false (exit status 3 of main()).
    /// `strict` throws instead, naming the record.
    RunFigures run(const std::string& config_path, const std::string& rawlog_path,
                   const std::string& out_dir, const std::vector<std::string>& overrides,
                   bool quiet, RunMonitor* monitor = nullptr, bool verbose = false,
                   bool strict = false);
    /// Loads the config and configures the stages without running (checks every key).
    static void checkConfig(const std::string& config_path,
                            const std::vector<std::string>& overrides);
    /// As checkConfig, and returns the parameters in effect (config_effective.ini's text).
    static std::string effectiveConfig(const std::string& config_path,
                                       const std::vector<std::string>& overrides);

   private:
    /// --batch-slurm: submits the batch of `runs` rawlogs (Slurm.h); returns the exit status.
    static int submitBatch(const core::CommandLine& cl, size_t runs, const SlurmOptions& opt);
};

/// Pipeline stage names from the [pipeline] section, with plugins loaded.
struct PipelineSpec
{
    std::string frontend = "range_bearing";
    std::string backend = "ekf";
    std::string mapping = "none";
    std::vector<std::string> plugins;
    void load(const core::Config& cfg);
};

/// Creates the out folder (and parents); throws naming it when it cannot be written.
void ensureWritableDir(const std::string& dir);

/// Turns an exception into one clear line for the user (core::errorText).
using core::errorText;

}  // namespace dekf::app
