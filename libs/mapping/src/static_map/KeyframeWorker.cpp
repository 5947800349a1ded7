#include "KeyframeWorker.h"

#include <chrono>
#include <ctime>
#include <stdexcept>

namespace dekf::mapping::detail
{
namespace
{
/// CPU seconds of the calling thread.
double threadCpuSeconds()
{
    timespec ts{};
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}
}  // namespace

double secondsSince(std::chrono::steady_clock::time_point t0)
{
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

void KeyframeWorker::drain() const
{
    std::unique_lock<std::mutex> lk(mtx_);
    cv_done_.wait(lk, [&] { return queue_.empty() && !busy_; });
}

void KeyframeWorker::finish()
{
    const auto t0 = std::chrono::steady_clock::now();
    drain();
    throwIfFailed();
    std::lock_guard<std::mutex> lk(mtx_);
    t_queue_wait_ += secondsSince(t0);
}

void KeyframeWorker::throwIfFailed() const
{
    std::lock_guard<std::mutex> lk(mtx_);
    if (!error_.empty()) throw std::runtime_error(error_);
}

void KeyframeWorker::stop()
{
    {
        std::lock_guard<std::mutex> lk(mtx_);
        stop_ = true;
        queue_.clear();
    }
    cv_job_.notify_all();
    if (worker_.joinable()) worker_.join();
    std::lock_guard<std::mutex> lk(mtx_);
    stop_ = false;
    busy_ = false;
}

void KeyframeWorker::clearError()
{
    std::lock_guard<std::mutex> lk(mtx_);
    error_.clear();
}

double KeyframeWorker::cpuSeconds() const
{
    std::lock_guard<std::mutex> lk(mtx_);
    return t_worker_cpu_;
}

double KeyframeWorker::queueWaitSeconds() const
{
    std::lock_guard<std::mutex> lk(mtx_);
    return t_queue_wait_;
}

size_t KeyframeWorker::queued() const
{
    std::lock_guard<std::mutex> lk(mtx_);
    return queue_.size();
}

void KeyframeWorker::runJob(const KeyframeJob& job)
{
    const double c0 = threadCpuSeconds();
    std::string what;
    try
    {
        process_(job);
    }
    catch (const std::exception& e)
    {
        what = e.what();
    }
    catch (...)
    {
        what = "unknown exception";
    }
    std::lock_guard<std::mutex> lk(mtx_);
    t_worker_cpu_ += threadCpuSeconds() - c0;
    if (!what.empty() && error_.empty())
    {
        error_ = "static_map: keyframe of " + job.source + ": " + what;
        queue_.clear();  // the map is incomplete: nothing more is integrated
    }
}

void KeyframeWorker::workerLoop()
{
    std::unique_lock<std::mutex> lk(mtx_);
    for (;;)
    {
        cv_job_.wait(lk, [&] { return stop_ || !queue_.empty(); });
        if (stop_) break;
        KeyframeJob job = std::move(queue_.front());
        queue_.pop_front();
        busy_ = true;
        lk.unlock();
        cv_done_.notify_all();  // room in the queue
        runJob(job);
        job = {};  // the frame is released outside the lock
        lk.lock();
        busy_ = false;
        cv_done_.notify_all();
    }
    busy_ = false;
    cv_done_.notify_all();
}

void KeyframeWorker::submit(KeyframeJob&& job, bool async, size_t max_queued)
{
    if (!async)
    {
        runJob(job);
        throwIfFailed();
        return;
    }
    if (!worker_.joinable()) worker_ = std::thread([this] { workerLoop(); });
    std::unique_lock<std::mutex> lk(mtx_);
    const auto t0 = std::chrono::steady_clock::now();
    cv_done_.wait(lk, [&] { return queue_.size() < max_queued || !error_.empty(); });
    t_queue_wait_ += secondsSince(t0);
    if (!error_.empty()) throw std::runtime_error(error_);
    queue_.push_back(std::move(job));
    lk.unlock();
    cv_job_.notify_one();
}
}  // namespace dekf::mapping::detail
