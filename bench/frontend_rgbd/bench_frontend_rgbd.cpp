/// Speed of the "rgbd" frontend (issue 5) on the synthetic test room at QVGA and VGA.
///   bench_frontend_rgbd [--benchmark_filter=VGA] [--benchmark_min_time=...]
/// Simulates one lap of config/sim/rgbd_test.ini (no events, no label images) at each size into
/// the temp dir first, then runs the frontend over it with config/rgbd.ini
/// (threads from DEKF_BENCH_THREADS, default 2;
/// DEKF_BENCH_PREFETCH=false switches the read-ahead thread off). Counters: ms per frame of each
/// stage.
#include <benchmark/benchmark.h>
#include <dekf/frontend/rgbd/RgbdFrontend.h>
#include <dekf/simulation/rgbd/RgbdSimulator.h>
#include <unistd.h>
#include <opencv2/imgproc.hpp>

#include <cstdlib>
#include <filesystem>
#include <map>
#include <string>

using namespace dekf;

namespace
{
std::string source(const std::string& rel)
{
    return std::string(DEKF_SOURCE_DIR) + "/" + rel;
}

/// The rawlog of the test room at `width` x 3/4 width (simulated once per size).
const std::string& rawlog(int width)
{
    struct Cache
    {
        std::map<int, std::string> paths;
        ~Cache()
        {
            std::error_code ec;
            for (const auto& kv : paths)
                std::filesystem::remove_all(std::filesystem::path(kv.second).parent_path(), ec);
        }
    };
    static Cache cache;
    auto& path = cache.paths[width];
    if (path.empty())
    {
        const int height = width * 3 / 4;
        const auto dir = std::filesystem::temp_directory_path() /
                         ("dekf_bench_frontend_rgbd_" + std::to_string(::getpid()) + "_" +
                          std::to_string(width));
        std::filesystem::create_directories(dir);
        path = (dir / "room.rawlog").string();
        const auto cfg =
            core::Config::fromFile(source("config/sim/rgbd_test.ini"),
                                   {"robot.laps=1", "events.names=", "output.write_labels=false",
                                    "camera.width_px=" + std::to_string(width),
                                    "camera.height_px=" + std::to_string(height)});
        for (const auto& sec : cfg.sections())  // the events are switched off
            if (sec.rfind("event_", 0) == 0) cfg.markSectionUsed(sec);
        sim::simulateRgbd(cfg, path, 1);
    }
    return path;
}

int threads()
{
    const char* t = std::getenv("DEKF_BENCH_THREADS");
    return t ? std::atoi(t) : 2;
}

std::string prefetch()
{
    const char* t = std::getenv("DEKF_BENCH_PREFETCH");
    return t ? t : "true";
}

void BM_RgbdFrontend(benchmark::State& st)
{
    const std::string& path = rawlog(static_cast<int>(st.range(0)));
    const auto cfg = core::Config::fromFile(
        source("config/rgbd.ini"),
        {"frontend.threads=" + std::to_string(threads()), "frontend.prefetch=" + prefetch()});
    frontend::RgbdFrontend fe;
    fe.configure(cfg, "frontend");
    fe.open(path);
    core::Step s;
    size_t frames = 0, observations = 0;
    std::map<std::string, double> total;  // stage seconds over all passes
    auto addPass = [&]
    {
        for (const auto& [k, v] : fe.stageSeconds()) total[k] += v;
    };
    for (auto _ : st)
    {
        if (!fe.next(s))
        {
            addPass();
            fe.open(path);  // reopening is counted, it is small against a frame
            fe.next(s);
        }
        observations += s.observations.size();
        ++frames;
    }
    addPass();
    const double n = static_cast<double>(frames);
    st.counters["ingest_ms"] = 1e3 * total["ingest"] / n;
    st.counters["features_ms"] = 1e3 * total["features"] / n;
    st.counters["depth_ms"] = 1e3 * total["depth"] / n;
    st.counters["obs_per_frame"] = static_cast<double>(observations) / frames;
    st.SetItemsProcessed(static_cast<int64_t>(frames));
}
BENCHMARK(BM_RgbdFrontend)->Arg(320)->Arg(640)->ArgName("width")->Unit(benchmark::kMillisecond);

/// The first RGB-D observation of the rawlog at `width`, loaded.
mrpt::obs::CObservation3DRangeScan::Ptr firstScan(int width)
{
    frontend::RawlogReader r(rawlog(width));
    while (auto o = r.next())
        if (auto s = std::dynamic_pointer_cast<mrpt::obs::CObservation3DRangeScan>(o))
        {
            s->load();
            return s;
        }
    throw std::runtime_error("no scan");
}

/// Parts of the depth stage on one frame (single-threaded code: CPU time is meaningful on a
/// loaded machine). 0 raw resampling, 1 smoothing + gating, 2 selectDistinct of the keypoints.
void BM_DepthPart(benchmark::State& st)
{
    const int width = static_cast<int>(st.range(0));
    const auto scan = firstScan(width);
    const auto cfg = core::Config::fromFile(source("config/rgbd.ini"));
    const auto dp = frontend::DepthParams::load(cfg, "depth");
    const auto sp = frontend::SelectionParams::load(cfg, "selection");
    const int h = width * 3 / 4;
    cv::Mat raw;
    frontend::rawDepthInIntensityFrame(*scan, width, h, raw);
    std::vector<cv::KeyPoint> kps;
    cv::Mat desc;
    auto det = frontend::createDetector("surf", cfg);
    cv::Mat grey;
    cv::cvtColor(scan->intensityImage.asCvMatRef(), grey, cv::COLOR_BGR2GRAY);
    det->detectAndCompute(grey, kps, desc);
    for (auto _ : st)
    {
        if (st.range(1) == 0)
            frontend::rawDepthInIntensityFrame(*scan, width, h, raw);
        else if (st.range(1) == 1)
            benchmark::DoNotOptimize(frontend::smoothAndGate(raw, dp).data);
        else
            benchmark::DoNotOptimize(
                frontend::selectDistinct(kps, desc, cv::NORM_L2, cv::Mat(), sp, nullptr));
    }
    st.counters["keypoints"] = static_cast<double>(kps.size());
}
BENCHMARK(BM_DepthPart)
    ->ArgsProduct({{320, 640}, {0, 1, 2}})
    ->ArgNames({"width", "part"})
    ->Unit(benchmark::kMillisecond);
}  // namespace

BENCHMARK_MAIN();
