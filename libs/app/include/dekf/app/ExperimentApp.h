#pragma once
/// \file ExperimentApp.h
/// `dekf-experiment --config FILE.ini --out DIR [--set section.key=value]...`
///
/// With `[experiment] kind = rgbd` main() runs the RGB-D study instead (RgbdStudy.h); the rest of
/// this file is the 2-D study (`kind = paper2d`, the default when the key is absent).
///
/// Monte Carlo study of the paper's section 3: for every seed and number K of moved landmarks
/// the 2D world is simulated once, then run with every policy. Writes DIR/results.csv (one row
/// per run), DIR/report.md (means, 95 % confidence intervals, the paper's comparison) and the
/// plots (gnuplot PNG): robot error and standard deviation over time, landmark error over time,
/// errors against K.
///
/// [experiment] keys: seeds, first_seed, moved_counts, policies, threads, plot_moved_count,
/// landmark_error_every_steps (and kind, when given, = paper2d).

#include <dekf/app/Evaluation.h>

#include <string>
#include <vector>

namespace dekf::app
{
struct ExperimentParams
{
    int seeds = 30;
    int first_seed = 1;
    std::vector<double> moved_counts = {0, 1, 2, 4, 6, 8};
    std::vector<std::string> policies = {"dynamic", "as_new", "ignore", "naive"};
    int threads = 2;
    int plot_moved_count = 4;
    int landmark_error_every_steps = 25;
    void load(const core::Config& cfg, const std::string& section);
};

/// One run of the study.
struct ExperimentRow
{
    int seed = 0;
    int moved = 0;
    std::string policy;
    size_t frames = 0;
    double runtime_s = 0;
    Evaluation ev;
    size_t static_landmarks = 0, dynamic_landmarks = 0;
    /// Time series (only for moved == plot_moved_count): per step t, robot error, robot
    /// position standard deviation; landmark error every few steps.
    std::vector<double> t, robot_std_m;
    std::vector<std::pair<double, double>> landmark_error_t;
};

class ExperimentApp
{
   public:
    int main(int argc, const char* const* argv);
    /// Runs the study; returns the rows in a fixed order (seed, K, policy).
    std::vector<ExperimentRow> run(const std::string& config_path, const std::string& out_dir,
                                   const std::vector<std::string>& overrides, bool quiet);
};

}  // namespace dekf::app
