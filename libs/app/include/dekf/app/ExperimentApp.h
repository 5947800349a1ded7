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
#include <dekf/core/CommandLine.h>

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

    /// The rows of seeds first_seed .. first_seed + seeds - 1 (every K and policy of the
    /// config), in the order of run(). Throws naming the first run that failed. After SIGINT or
    /// SIGTERM (core/Interrupt.h, installed by main()) no run starts and the running ones stop:
    /// only the (seed, K) pairs whose runs all finished are returned, and interruptedBy() names
    /// the signal.
    std::vector<ExperimentRow> computeRows(const std::string& config_path,
                                           const std::vector<std::string>& overrides,
                                           int first_seed, int seeds, bool quiet);
    /// results.csv, report.md and the plots of `rows` (the whole study); `timing` is the
    /// report's sentence on runs and time.
    void writeStudy(const std::vector<ExperimentRow>& rows, const std::string& config_path,
                    const std::vector<std::string>& overrides, const std::string& out_dir,
                    const std::string& timing, bool quiet);

    /// Seed blocks (a cluster task each; Slurm.h): block b holds the study's seeds
    /// first_seed + b * block_seeds onwards, at most block_seeds of them.
    static int blockCount(int seeds, int block_seeds);
    /// Runs block `block` and writes its rows, exactly, to DIR/blocks/block_<b>.rows (with the
    /// parameters' key); writes no table. Interrupted (interruptedBy()), it writes no block
    /// file: a block is whole or absent.
    void runBlock(const std::string& config_path, const std::string& out_dir,
                  const std::vector<std::string>& overrides, int block, int block_seeds,
                  bool quiet);
    /// Reads every block's rows and writes the study's outputs as run() does (the same
    /// results.csv but for runtime_s). Throws naming the blocks that are missing or were made
    /// with other parameters.
    std::vector<ExperimentRow> mergeBlocks(const std::string& config_path,
                                           const std::string& out_dir,
                                           const std::vector<std::string>& overrides,
                                           int block_seeds, bool quiet);

    /// The signal that cut the last computeRows() short ("SIGINT", "SIGTERM"), or empty.
    const std::string& interruptedBy() const { return interrupted_by_; }

   private:
    /// --slurm: submits the study as seed blocks (Slurm.h); returns the exit status.
    int submit(const core::CommandLine& cl);

    std::string interrupted_by_;
};

}  // namespace dekf::app
