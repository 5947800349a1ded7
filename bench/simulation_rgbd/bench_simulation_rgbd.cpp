/// Speed of the RGB-D simulator (issue 4).
///   bench_simulation_rgbd                         all benchmarks (the configs take ~2 min)
///   bench_simulation_rgbd --benchmark_filter=Frame  per-frame figures only
/// Set DEKF_BENCH_OUT to choose where the config runs write (default: the temp dir).
#include <benchmark/benchmark.h>
#include <dekf/simulation/rgbd/RgbdSimulator.h>
#include <mrpt/io/CMemoryStream.h>
#include <mrpt/serialization/CArchive.h>
#include <mrpt/system/filesystem.h>

#include <cstdlib>
#include <map>
#include <memory>
#include <string>

using namespace dekf;
using namespace dekf::sim;

namespace
{
std::string configPath(const std::string& name)
{
    return std::string(DEKF_SOURCE_DIR) + "/config/sim/" + name;
}

/// The demo room at the given size (the scene and path of rgbd_room.ini).
RgbdSimulator& roomSimulator(int width, int height)
{
    static std::map<int, std::unique_ptr<RgbdSimulator>> cache;
    auto& s = cache[width];
    if (!s)
    {
        auto cfg = core::Config::fromFile(configPath("rgbd_room.ini"),
                                          {"camera.width_px=" + std::to_string(width),
                                           "camera.height_px=" + std::to_string(height),
                                           "camera.fx_px=" + std::to_string(525.0 * width / 640),
                                           "camera.fy_px=" + std::to_string(525.0 * width / 640),
                                           "camera.cx_px=" + std::to_string((width - 1) / 2.0),
                                           "camera.cy_px=" + std::to_string((height - 1) / 2.0)});
        s = std::make_unique<RgbdSimulator>(RgbdScenario::load(cfg), 1);
    }
    return *s;
}

/// Ray casting only (depth, labels, colour), frames spread along the path.
void BM_FrameRender(benchmark::State& st)
{
    auto& sim = roomSimulator(static_cast<int>(st.range(0)), static_cast<int>(st.range(1)));
    RenderBuffers buf;
    size_t k = 0;
    for (auto _ : st)
    {
        sim.renderFrame(k, buf);
        benchmark::DoNotOptimize(buf.depth.data());
        k = (k + 37) % sim.path().frames.size();
    }
    st.SetItemsProcessed(st.iterations());
}

/// Ray casting, sensor model, MRPT observation and its serialisation to memory (no gzip).
void BM_FrameRenderSensorSerialise(benchmark::State& st)
{
    auto& sim = roomSimulator(static_cast<int>(st.range(0)), static_cast<int>(st.range(1)));
    const auto& cam = sim.scenario().camera;
    RenderBuffers buf;
    SensorFrame f;
    size_t k = 0;
    for (auto _ : st)
    {
        sim.renderFrame(k, buf);
        applySensorModel(cam, buf, 1, k, f, 2);
        auto obs = makeRangeScan(cam, f, sim.stamp(k));
        mrpt::io::CMemoryStream mem;
        auto arch = mrpt::serialization::archiveFrom(mem);
        arch << *obs;
        benchmark::DoNotOptimize(mem.getTotalBytesCount());
        k = (k + 37) % sim.path().frames.size();
    }
    st.SetItemsProcessed(st.iterations());
}

/// The whole command: scene, path, validation, rendering and all files, for a shipped config.
void BM_MakeConfig(benchmark::State& st, const std::string& name)
{
    const char* env = std::getenv("DEKF_BENCH_OUT");
    const std::string dir =
        (env ? std::string(env) : mrpt::system::getTempFileName() + "_bench") + "/" + name;
    mrpt::system::createDirectory(dir);
    RgbdRunStats stats;
    for (auto _ : st)
    {
        auto cfg = core::Config::fromFile(configPath(name + ".ini"));
        cfg.getString("simulation", "mode", "");
        simulateRgbd(cfg, dir + "/" + name + ".rawlog", 1);
    }
    st.counters["frames"] = static_cast<double>(
        RgbdSimulator(RgbdScenario::load(core::Config::fromFile(configPath(name + ".ini"))), 1)
            .path()
            .frames.size());
    st.counters["fps"] = benchmark::Counter(
        st.counters["frames"] * static_cast<double>(st.iterations()), benchmark::Counter::kIsRate);
}
}  // namespace

BENCHMARK(BM_FrameRender)
    ->Args({640, 480})
    ->Args({320, 240})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK(BM_FrameRenderSensorSerialise)
    ->Args({640, 480})
    ->Args({320, 240})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK_CAPTURE(BM_MakeConfig, rgbd_test, std::string("rgbd_test"))
    ->Iterations(1)
    ->Unit(benchmark::kSecond)
    ->UseRealTime();
BENCHMARK_CAPTURE(BM_MakeConfig, rgbd_room, std::string("rgbd_room"))
    ->Iterations(1)
    ->Unit(benchmark::kSecond)
    ->UseRealTime();
BENCHMARK_CAPTURE(BM_MakeConfig, rgbd_hard, std::string("rgbd_hard"))
    ->Iterations(1)
    ->Unit(benchmark::kSecond)
    ->UseRealTime();

BENCHMARK_MAIN();
