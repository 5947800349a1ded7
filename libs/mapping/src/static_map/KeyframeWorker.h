#pragma once
/// \file KeyframeWorker.h
/// The keyframe queue of the static map (docs/mapping.md "Worker thread"): one worker thread
/// processes the queued keyframes in order, or the caller does (not async). The first failure
/// is kept (sticky until clearError()) and thrown by the next call; later keyframes are
/// dropped. Internal to dekf_static_map.

#include <dekf/core/Stages.h>

#include <Eigen/Core>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <utility>
#include <vector>

namespace dekf::mapping::detail
{
/// Wall seconds since `t0` (the static map's stage and sub-stage times).
double secondsSince(std::chrono::steady_clock::time_point t0);

/// What the processing of a keyframe needs, taken in update() (a snapshot: the worker never
/// touches the backend or the step).
struct KeyframeJob
{
    std::shared_ptr<const core::RgbdFrame> frame;
    mrpt::poses::CPose3D T_world_camera;
    size_t step_index = 0;  ///< seeds the plane RANSAC
    std::string source;     ///< names the step in errors
    /// The dynamic landmarks of the estimate, in the backend's order.
    std::vector<core::LandmarkEstimate> dynamic;
    /// Pixels (u, v) of the step's observations associated with a dynamic landmark, in order.
    std::vector<std::pair<double, double>> dynamic_px;
    /// Up and the floor at this keyframe (core::RobotEstimate): height = up . p + floor_offset.
    Eigen::Vector3d up = Eigen::Vector3d::UnitZ();
    double floor_offset = 0;
    bool has_floor = true;
};

class KeyframeWorker
{
   public:
    /// Processes one keyframe; throws on failure (the message names no step: runJob adds it).
    using Process = std::function<void(const KeyframeJob&)>;

    explicit KeyframeWorker(Process process) : process_(std::move(process)) {}
    ~KeyframeWorker() { stop(); }
    KeyframeWorker(const KeyframeWorker&) = delete;
    KeyframeWorker& operator=(const KeyframeWorker&) = delete;

    /// async: queues the job (the worker thread starts on the first one), waiting while
    /// `max_queued` jobs are queued; not async: processes it here. Throws the first failure
    /// (of this job when not async, of an earlier one when async).
    void submit(KeyframeJob&& job, bool async, size_t max_queued);
    /// Waits until the queue is empty and the worker idle.
    void drain() const;
    /// drain(), the wait counted as queue wait, then throwIfFailed().
    void finish();
    /// Throws std::runtime_error("static_map: keyframe of <source>: <what>") of the first
    /// failure.
    void throwIfFailed() const;
    /// Ends the worker (the keyframe in progress is finished, queued ones are dropped); the
    /// next async submit starts a new one.
    void stop();
    /// Forgets the failure (the worker must be stopped).
    void clearError();

    /// CPU seconds of the keyframe processing (worker thread, or caller when not async).
    double cpuSeconds() const;
    /// Seconds the caller waited for the worker (full queue in submit(), finish()).
    double queueWaitSeconds() const;
    /// Jobs waiting in the queue (not the one in progress).
    size_t queued() const;

   private:
    void workerLoop();
    /// Processes one job, records its CPU time and its failure (which clears the queue).
    void runJob(const KeyframeJob& job);

    Process process_;
    std::thread worker_;
    mutable std::mutex mtx_;
    mutable std::condition_variable cv_job_, cv_done_;
    std::deque<KeyframeJob> queue_;
    bool busy_ = false, stop_ = false;
    std::string error_;
    double t_worker_cpu_ = 0;
    double t_queue_wait_ = 0;
};
}  // namespace dekf::mapping::detail
