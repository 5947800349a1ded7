#pragma once
/// \file RgbdSimulator.h
/// Synthetic RGB-D rawlogs of a semi-static room (issue 4): the entry point of
/// `dekf-simulate` in mode `rgbd`, and the simulator class that tests and benchmarks drive.

#include <dekf/core/Config.h>
#include <dekf/simulation/rgbd/DiffDriveRobot.h>
#include <dekf/simulation/rgbd/RgbdCamera.h>
#include <dekf/simulation/rgbd/RgbdScenario.h>
#include <dekf/simulation/rgbd/RgbdScene.h>
#include <mrpt/system/COutputLogger.h>

#include <cstdint>
#include <memory>
#include <string>

namespace dekf::sim
{
/// Reads the scenario from `cfg` (all keys except [simulation] mode), checks it, and writes the
/// rawlog and its ground truth beside it (see RgbdOutputPaths). Throws core::ConfigError naming
/// the key for a bad scenario, std::runtime_error naming the path for IO errors.
/// `verbosity`: the simulator's log level (LVL_WARN keeps the progress lines off the terminal).
void simulateRgbd(const dekf::core::Config& cfg, const std::string& out_rawlog_path, uint64_t seed,
                  mrpt::system::VerbosityLevel verbosity = mrpt::system::LVL_INFO);

/// The files written for a rawlog `DIR/<stem>.rawlog` (docs/simulation_rgbd.md).
struct RgbdOutputPaths
{
    std::string rawlog;
    std::string stem;              ///< DIR/<stem>
    std::string gt_tum;            ///< <stem>.gt.tum: robot base, one line per frame
    std::string gt_camera_tum;     ///< <stem>.gt_camera.tum: camera optical frame
    std::string gt_objects_csv;    ///< <stem>.gt_objects.csv: object boxes over time
    std::string gt_moves_csv;      ///< <stem>.gt_moves.csv: one line per event
    std::string gt_frames_csv;     ///< <stem>.gt_frames.csv: frame index, time, label file
    std::string gt_label_ids_csv;  ///< <stem>.gt_label_ids.csv: label id -> surface name
    /// <stem>.gt_scene.ini: the scenario in effect (every key with its value), so that an
    /// evaluation can rebuild the scene (RgbdScenario::load) and ray-cast it.
    std::string gt_scene_ini;
    std::string labels_dir;  ///< <stem>_gt_labels/: 16-bit PNG object-id image per frame
    std::string images_dir;  ///< <stem>_Images/: colour PNGs (external image storage only)
    static RgbdOutputPaths fromRawlog(const std::string& rawlog_path);
};

/// Timing of a run, for the benchmark and the log.
struct RgbdRunStats
{
    size_t frames = 0;
    double render_s = 0;  ///< ray casting
    double sensor_s = 0;  ///< noise model and MRPT observation
    double write_s = 0;   ///< serialisation, gzip, PNG (in the background, overlaps rendering)
    double total_s = 0;
};

class RgbdSimulator : public mrpt::system::COutputLogger
{
   public:
    /// Builds the scene and the robot path (noise from `seed`).
    RgbdSimulator(RgbdScenario scenario, uint64_t seed);

    /// Checks what needs the path: events inside the path's time, never in view when they
    /// happen, and the robot never inside an object. Throws core::ConfigError naming the key.
    void validate(const core::Config& cfg);

    /// Writes the rawlog and the ground truth.
    RgbdRunStats run(const std::string& out_rawlog_path);

    const RgbdScenario& scenario() const { return sc_; }
    const RobotPath& path() const { return path_; }
    const RgbdScene& scene() const { return *scene_; }
    /// Absolute timestamp of frame k.
    mrpt::Clock::time_point stamp(size_t k) const;
    /// Frame index at which event `e` (index in scenario().events) takes effect.
    size_t eventFrame(size_t e) const;

    /// Renders frame k of the path with the scene as it is (for tests and the benchmark).
    void renderFrame(size_t k, RenderBuffers& out, bool labels_only = false) const;
    /// Puts the objects as they are at frame k (all events of frames <= k applied).
    void setSceneAtFrame(size_t k);

   private:
    int threads() const;

    RgbdScenario sc_;
    uint64_t seed_;
    std::unique_ptr<RgbdScene> scene_;
    RobotPath path_;
    std::vector<ObjectPose> initial_poses_;
};

}  // namespace dekf::sim
