#pragma once
/// \file RgbdStudy.h
/// `dekf-experiment --config STUDY.ini` with `[experiment] kind = rgbd` (docs/apps.md): for
/// every seed one RGB-D scene is simulated from the scene config (as `dekf-simulate --config
/// SCENE --seed N` does) into DIR/scenes/seed_<N>/, then the dekf-slam pipeline (SlamApp::run)
/// runs on it once per policy into DIR/runs/seed_<N>/<policy>/. Writes DIR/results.csv (one row
/// per seed and policy), DIR/report.md and DIR/report.json (per policy: means with 95 %
/// confidence intervals, pooled change detection per event and per object, the paired
/// difference of `dynamic` and `gated`).

#include <dekf/app/SlamApp.h>
#include <dekf/core/Config.h>

#include <string>
#include <vector>

namespace dekf::app
{
struct RgbdStudyParams
{
    /// Scene config of the simulator; relative paths are relative to the study ini's folder.
    std::string scene = "sim/random.ini";
    /// dekf-slam config of every run; relative like `scene`.
    std::string slam_config = "rgbd.ini";
    int seeds = 20;
    int first_seed = 1000;  ///< the reporting block (docs/backend.md: tuning uses 1-100)
    std::vector<std::string> policies = {"dynamic", "gated", "as_new", "ignore"};
    /// Seeds processed at the same time (each simulates its scene, then runs its policies).
    int jobs = 2;
    /// Keep each scene's rawlog and images (default: deleted once all its policies ran; the
    /// ground-truth CSV/TUM files and gt_scene.ini stay).
    bool keep_rawlogs = false;
    /// A scene whose ATE is above this counts in the report ("scenes with ATE > 3 cm").
    double ate_limit_m = 0.03;
    /// Resolves `scene` and `slam_config` against `base_dir` and checks they exist (errors name
    /// the key).
    void load(const core::Config& cfg, const std::string& section, const std::string& base_dir);
};

/// One run of the study (a seed and a policy).
struct RgbdStudyRow
{
    int seed = 0;
    std::string policy;
    bool ok = false;
    /// Not ok because SIGINT/SIGTERM came before the run finished (results.csv status
    /// `not_run`); not counted as failed.
    bool not_run = false;
    std::string error;  ///< one line: why it failed, or (ok, partial input) the first bad record
    std::string out_dir;
    double wall_s = 0;
    RunFigures fig;
    /// Taken from an earlier study's run folder (resume): not run again.
    bool resumed = false;
};

class RgbdStudy
{
   public:
    /// True when the study config selects this study (`[experiment] kind = rgbd`).
    static bool selected(const core::Config& cfg);

    /// Runs the study; returns the rows sorted by seed, then by the order of `policies`. A run
    /// that fails does not stop the others (its row says why). Throws for problems common to
    /// every run (study keys, scene or SLAM config, out folder). Each finished run leaves
    /// `runs/seed_N/POLICY/study_row` (its figures and a key of the parameters in effect, the
    /// scene's and the SLAM config's, written last). With `resume`, a run whose study_row has
    /// the same key is not run again: its row is read back, and a scene whose runs are all
    /// done is not simulated again. Failed and interrupted runs are redone.
    std::vector<RgbdStudyRow> run(const std::string& config_path, const std::string& out_dir,
                                  const std::vector<std::string>& overrides, bool quiet,
                                  bool resume = false);
};

}  // namespace dekf::app
