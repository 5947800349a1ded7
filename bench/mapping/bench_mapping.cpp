// Time per keyframe of the static map (integration into voxel map and OctoMap, plane detection,
// segmentation around a dynamic landmark) on the synthetic room of test/mapping, VGA and QVGA.
//   build-map/bin/bench_mapping [--benchmark_filter=VGA]
#include <benchmark/benchmark.h>
#include <dekf/mapping/StaticMap.h>
#include <sys/resource.h>

#include "SyntheticScene.h"

using namespace dekf;
using namespace dekf::mapping;
using namespace dekf::mapping::test;

namespace
{
void keyframes(benchmark::State& state, int w, int h, bool dynamic)
{
    Scene sc;
    constexpr int kPoses = 16;
    std::vector<std::shared_ptr<core::RgbdFrame>> frames;
    std::vector<std::vector<uint8_t>> labels(kPoses);
    std::vector<Eigen::Vector3d> poses;
    for (int k = 0; k < kPoses; ++k)
    {
        const double s = static_cast<double>(k) / (kPoses - 1);
        poses.emplace_back(0.2 + 0.6 * s, -0.8 + 1.6 * s, mrpt::DEG2RAD(20.0 - 40.0 * s));
        frames.push_back(renderFrame(sc, poses.back(), w, h, 5u + k, &labels[k]));
    }
    StaticMap map;
    StaticMapParams p;
    p.keyframe_every_n_frames = 1;
    p.depth_stride_px = static_cast<int>(state.range(0));
    p.octomap_ray_stride = static_cast<int>(state.range(1));
    p.async = false;  // the time of the keyframe processing itself, in the timed loop
    map.setParams(p);
    FakeBackend be;
    if (dynamic)
    {
        core::LandmarkEstimate l;
        l.id = 7;
        l.cls = core::LandmarkClass::Dynamic;
        l.p_world = {2.6, 0.0, 0.3};
        be.lms = {l};
    }
    size_t k = 0;
    for (auto _ : state)
    {
        core::Step step;
        step.index = k;
        step.rgbd = frames[k % kPoses];
        be.robot_est.x = poses[k % kPoses];
        be.assoc.clear();
        if (dynamic)
        {
            const auto& lab = labels[k % kPoses];
            for (size_t i = 0; i < lab.size() && step.observations.size() < 6; i += 997)
                if (lab[i] == kBox)
                {
                    core::LandmarkObservation o;
                    o.u_px = static_cast<double>(i % w);
                    o.v_px = static_cast<double>(i / w);
                    step.observations.push_back(o);
                    be.assoc.push_back(7);
                }
        }
        map.update(step, be);
        ++k;
    }
    const auto sec = map.stageSeconds();
    const double n = static_cast<double>(map.stats().keyframes);
    state.counters["integration_ms"] = 1e3 * sec.at("integration") / n;
    state.counters["segmentation_ms"] = 1e3 * sec.at("segmentation") / n;
    state.counters["octomap_ms"] = 1e3 * map.stats().octomap_seconds / n;
    state.counters["voxels"] = static_cast<double>(map.stats().voxels);
    rusage ru{};
    getrusage(RUSAGE_SELF, &ru);
    state.counters["peak_rss_MB"] = static_cast<double>(ru.ru_maxrss) / 1024.0;
}
}  // namespace

// Args: depth_stride_px, octomap_ray_stride.
BENCHMARK_CAPTURE(keyframes, VGA_static, 640, 480, false)
    ->Args({2, 1})
    ->Args({2, 2})
    ->Args({4, 2})
    ->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(keyframes, VGA_dynamic, 640, 480, true)
    ->Args({2, 2})
    ->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(keyframes, QVGA_static, 320, 240, false)
    ->Args({2, 1})
    ->Args({2, 2})
    ->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(keyframes, QVGA_dynamic, 320, 240, true)
    ->Args({2, 2})
    ->Unit(benchmark::kMillisecond);
BENCHMARK_MAIN();
