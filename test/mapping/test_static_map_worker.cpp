// Static map unit "worker" (src/static_map/KeyframeWorker.h): jobs processed in order (worker
// thread and caller), the first failure reported and the later jobs dropped, stop with jobs
// queued, a new worker after stop.
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <future>
#include <mutex>
#include <set>
#include <thread>

#include "KeyframeWorker.h"

using namespace dekf::mapping::detail;

namespace
{
KeyframeJob job(const std::string& source)
{
    KeyframeJob j;
    j.source = source;
    return j;
}

/// The sources of the processed jobs, in order; jobs named in `fail` throw "bad <source>".
struct Recorder
{
    std::mutex mtx;
    std::vector<std::string> done;
    std::set<std::string> fail;
    void operator()(const KeyframeJob& j)
    {
        {
            std::lock_guard<std::mutex> lk(mtx);
            done.push_back(j.source);
        }
        if (fail.count(j.source)) throw std::runtime_error("bad " + j.source);
    }
    std::vector<std::string> sources()
    {
        std::lock_guard<std::mutex> lk(mtx);
        return done;
    }
};

std::vector<std::string> names(int n)
{
    std::vector<std::string> v;
    for (int i = 0; i < n; ++i) v.push_back("k" + std::to_string(i));
    return v;
}

std::string errorOf(const std::function<void()>& f)
{
    try
    {
        f();
    }
    catch (const std::runtime_error& e)
    {
        return e.what();
    }
    return "";
}
}  // namespace

TEST(StaticMapWorker, ProcessesTheJobsInOrder)
{
    for (const bool async : {true, false})
    {
        Recorder rec;
        KeyframeWorker w([&](const KeyframeJob& j) { rec(j); });
        for (const auto& s : names(30)) w.submit(job(s), async, 2);
        w.finish();
        EXPECT_EQ(rec.sources(), names(30)) << "async " << async;
        EXPECT_GE(w.cpuSeconds(), 0.0);
        EXPECT_NO_THROW(w.throwIfFailed());
    }
}

TEST(StaticMapWorker, ReportsTheFirstFailureAndDropsTheLaterJobs)
{
    Recorder rec;
    rec.fail = {"k3", "k5"};
    KeyframeWorker w([&](const KeyframeJob& j) { rec(j); });
    std::string first;
    for (const auto& s : names(10))
    {
        first = errorOf([&] { w.submit(job(s), true, 64); });
        if (!first.empty()) break;
    }
    if (first.empty()) first = errorOf([&] { w.finish(); });
    EXPECT_EQ(first, "static_map: keyframe of k3: bad k3");
    EXPECT_EQ(errorOf([&] { w.finish(); }), first);  // sticky
    EXPECT_EQ(errorOf([&] { w.submit(job("k10"), true, 64); }), first);
    // The queue was cleared at the failure: k4 and later were never processed.
    EXPECT_EQ(rec.sources(), (std::vector<std::string>{"k0", "k1", "k2", "k3"}));

    // After stop and clearError, jobs run again.
    w.stop();
    w.clearError();
    w.submit(job("k11"), true, 4);
    w.finish();
    EXPECT_EQ(rec.sources().back(), "k11");
}

TEST(StaticMapWorker, WithoutTheThreadTheFailureIsThrownBySubmitAndStaysTheFirst)
{
    Recorder rec;
    rec.fail = {"k1", "k2"};
    KeyframeWorker w([&](const KeyframeJob& j) { rec(j); });
    w.submit(job("k0"), false, 1);
    EXPECT_EQ(errorOf([&] { w.submit(job("k1"), false, 1); }),
              "static_map: keyframe of k1: bad k1");
    EXPECT_EQ(errorOf([&] { w.submit(job("k2"), false, 1); }),
              "static_map: keyframe of k1: bad k1");
    EXPECT_EQ(errorOf([&] { w.throwIfFailed(); }), "static_map: keyframe of k1: bad k1");
    w.clearError();
    EXPECT_NO_THROW(w.throwIfFailed());
}

TEST(StaticMapWorker, NonStandardExceptionsAreReported)
{
    KeyframeWorker w([](const KeyframeJob&) { throw 42; });
    w.submit(job("k0"), true, 1);
    EXPECT_EQ(errorOf([&] { w.finish(); }), "static_map: keyframe of k0: unknown exception");
}

TEST(StaticMapWorker, StopFinishesTheJobInProgressAndDropsTheQueuedOnes)
{
    Recorder rec;
    std::promise<void> started, release;
    auto release_f = release.get_future().share();
    std::atomic<bool> first{true};
    KeyframeWorker w(
        [&](const KeyframeJob& j)
        {
            if (first.exchange(false))
            {
                started.set_value();
                release_f.wait();
            }
            rec(j);
        });
    w.submit(job("k0"), true, 8);
    started.get_future().wait();  // k0 in progress
    w.submit(job("k1"), true, 8);
    w.submit(job("k2"), true, 8);
    EXPECT_EQ(w.queued(), 2u);
    std::thread stopper([&] { w.stop(); });
    // stop() clears the queue, then joins the worker, which is still in k0: release k0 only
    // once the queue is empty (no fixed sleep: a loaded machine may start the thread late).
    const auto t0 = std::chrono::steady_clock::now();
    while (w.queued() != 0 && std::chrono::steady_clock::now() - t0 < std::chrono::seconds(60))
        std::this_thread::sleep_for(std::chrono::milliseconds(1));
    EXPECT_EQ(w.queued(), 0u);
    release.set_value();
    stopper.join();
    EXPECT_EQ(rec.sources(), (std::vector<std::string>{"k0"}));
    // The next submit starts a new worker.
    w.submit(job("k3"), true, 8);
    w.finish();
    EXPECT_EQ(rec.sources(), (std::vector<std::string>{"k0", "k3"}));
}
