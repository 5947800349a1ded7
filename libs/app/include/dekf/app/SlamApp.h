#pragma once
/// \file SlamApp.h
/// `dekf-slam --config FILE.ini --rawlog FILE.rawlog --out DIR [--set section.key=value]...`
///
/// Runs the pipeline chosen in [pipeline] (frontend, backend, mapping, plugins) over a rawlog
/// and writes DIR/trajectory.tum, DIR/landmarks.csv, DIR/events.csv, DIR/summary.json and
/// DIR/config_effective.ini (and the mapping stage's products).

#include <dekf/app/Evaluation.h>
#include <dekf/core/Config.h>
#include <dekf/core/Json.h>
#include <dekf/core/Stages.h>

#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace dekf::app
{
/// Output of a pipeline run held in memory (also used by dekf-experiment).
struct RunResult
{
    std::vector<StepRecord> steps;
    std::vector<core::LandmarkEstimate> landmarks;
    std::vector<core::StateEvent> events;
    core::BackendStats stats;
    std::string policy;
    double runtime_s = 0;
    double frontend_s = 0, backend_s = 0, mapping_s = 0;
};

/// Writes trajectory.tum, landmarks.csv and events.csv into `dir`.
void writeRunFiles(const RunResult& r, const std::string& dir);
/// Summary fields common to dekf-slam and dekf-experiment.
core::JsonObject summaryJson(const RunResult& r, const std::optional<Evaluation>& ev,
                             const std::string& gt_origin);

class SlamApp
{
   public:
    /// Returns the process exit code; prints errors to stderr.
    int main(int argc, const char* const* argv);
    /// Runs with parsed arguments; throws on any error.
    void run(const std::string& config_path, const std::string& rawlog_path,
             const std::string& out_dir, const std::vector<std::string>& overrides, bool quiet);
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

/// Turns an exception into one clear line for the user.
std::string errorText(const std::exception& e);

}  // namespace dekf::app
