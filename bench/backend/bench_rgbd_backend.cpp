// Issue 5: time per frame of the RGB-D backend (descriptor association, gate, occlusion-aware
// outgoing, capped update, landmark management) on the synthetic 3-D world of the tests
// (test/backend/rgbd_world.h): a camera circling in a room with N point landmarks on the walls
// and random 64-d unit descriptors, 70 % detection, 20 clutter features per frame, the [backend]
// settings of config/rgbd.ini (max_updates_per_step from the arguments). Steps 0..299 build the
// map (not timed); 300..599 are timed (object A moves at step 434). CPU time per iteration / 300
// = CPU ms per frame.
// Run: build/bin/bench_rgbd_backend
#include "rgbd_world.h"

#include <benchmark/benchmark.h>
#include <dekf/backend/DynamicEkfBackend.h>
#include <dekf/core/Config.h>

#include <map>
#include <memory>

using namespace dekf;

namespace
{
constexpr size_t kWarm = 300, kTimed = 300;

const std::vector<core::Step>& steps(int n_world)
{
    static std::map<int, std::vector<core::Step>> cache;
    auto& v = cache[n_world];
    if (v.empty())
    {
        rgbdsim::WorldConfig wc;
        wc.wall_landmarks = n_world;
        wc.clutter_per_step = 20;
        wc.steps = static_cast<int>(kWarm + kTimed);
        rgbdsim::RgbdWorld w(wc, 1);
        for (size_t k = 0; k < kWarm + kTimed; ++k)
        {
            if (k == 434) w.change();
            v.push_back(w.next(k));
        }
    }
    return v;
}

/// The shipped [backend] section of config/rgbd.ini, with the benchmark's overrides.
backend::BackendParams params(int max_updates)
{
    static const auto cfg =
        core::Config::fromFile(std::string(DEKF_SOURCE_DIR) + "/config/rgbd.ini");
    backend::BackendParams p;
    p.load(cfg, "backend");
    // The world's start pose (rgbd_world.h: on the circle of radius 2.5 m, heading +y).
    p.initial_x_m = 2.5;
    p.initial_theta_deg = 90;
    // The benchmark's second argument (the shipped value is 40).
    p.max_updates_per_step = max_updates;
    return p;
}

void BM_RgbdBackendFrame(benchmark::State& state)
{
    const auto& s = steps(static_cast<int>(state.range(0)));
    double obs = 0, assoc_s = 0, filter_s = 0, map_size = 0;
    for (size_t k = kWarm; k < s.size(); ++k) obs += static_cast<double>(s[k].observations.size());
    for (auto _ : state)
    {
        state.PauseTiming();
        backend::DynamicEkfBackend be;
        be.setParams(params(static_cast<int>(state.range(1))));
        for (size_t k = 0; k < kWarm; ++k) be.process(s[k]);
        const auto st0 = be.stageSeconds();
        state.ResumeTiming();
        for (size_t k = kWarm; k < s.size(); ++k) be.process(s[k]);
        state.PauseTiming();
        const auto st1 = be.stageSeconds();
        assoc_s += st1.at("association") - st0.at("association");
        filter_s += st1.at("filter") - st0.at("filter");
        map_size = static_cast<double>(be.mainFilter().numLandmarks());
        state.ResumeTiming();
    }
    const double frames = static_cast<double>(kTimed) * static_cast<double>(state.iterations());
    state.counters["obs_per_frame"] = obs / kTimed;
    state.counters["ms_per_frame_assoc"] = 1e3 * assoc_s / frames;
    state.counters["ms_per_frame_filter"] = 1e3 * filter_s / frames;
    state.counters["map_landmarks"] = map_size;
    state.SetItemsProcessed(static_cast<int64_t>(frames));
}
// Args: wall landmarks in the world, max_updates_per_step.
BENCHMARK(BM_RgbdBackendFrame)
    ->Args({400, 40})
    ->Args({400, 20})
    ->Args({1000, 40})
    ->Args({2000, 40})
    ->Args({2000, 20})
    ->Unit(benchmark::kMillisecond)
    ->Iterations(2);

}  // namespace

BENCHMARK_MAIN();
