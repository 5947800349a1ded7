// Mapping time by quarter of a long run (does the per-frame cost of the static map grow with
// the run?): replays a rawlog through the configured frontend and backend, like dekf-slam, and
// times Mapping::update per frame; prints ms/frame per quarter of the run, with the mapping's
// sub-stages (Mapping::stageSeconds, sampled every 128 frames) per quarter.
//   build-map/bin/mapping_long_run CONFIG RAWLOG [--frames N] [--out DIR] [section.key=value ...]
// docs/mapping.md "Cost per keyframe" has the figures and the command that makes the rawlog.
#include <dekf/core/Config.h>
#include <dekf/core/Stages.h>

#include <chrono>
#include <cstdio>
#include <exception>
#include <limits>
#include <string>
#include <vector>

using namespace dekf;

namespace
{
using Clock = std::chrono::steady_clock;
constexpr size_t kSampleEvery = 128;

int run(int argc, char** argv)
{
    if (argc < 3)
    {
        std::fprintf(stderr,
                     "usage: %s CONFIG RAWLOG [--frames N] [--out DIR] [section.key=value ...]\n",
                     argv[0]);
        return 2;
    }
    size_t max_frames = std::numeric_limits<size_t>::max();
    std::vector<std::string> overrides;
    std::string out_dir;  // the map is written there (to compare runs)
    for (int i = 3; i < argc; ++i)
    {
        const std::string a = argv[i];
        if (a == "--frames" && i + 1 < argc)
            max_frames = std::stoul(argv[++i]);
        else if (a == "--out" && i + 1 < argc)
            out_dir = argv[++i];
        else
            overrides.push_back(a);
    }
    const auto cfg = core::Config::fromFile(argv[1], overrides);
    const std::string where = cfg.origin() + ": [pipeline]";
    auto frontend = core::frontendRegistry().create(cfg.getString("pipeline", "frontend", "rgbd"),
                                                    where + " frontend");
    auto backend =
        core::backendRegistry().create(cfg.getString("pipeline", "backend", "ekf"), where);
    auto mapping = core::mappingRegistry().create(
        cfg.getString("pipeline", "mapping", "static_map"), where + " mapping");
    frontend->configure(cfg, "frontend");
    backend->configure(cfg, "backend");
    mapping->configure(cfg, "mapping");
    frontend->open(argv[2]);

    std::vector<double> update_s;           // per frame
    std::vector<core::StageSeconds> stage;  // at frames 0, kSampleEvery, 2 kSampleEvery, ...
    stage.push_back(mapping->stageSeconds());
    core::Step step;
    const auto t_run = Clock::now();
    while (update_s.size() < max_frames && frontend->next(step))
    {
        backend->process(step);
        const auto t0 = Clock::now();
        mapping->update(step, *backend);
        update_s.push_back(std::chrono::duration<double>(Clock::now() - t0).count());
        if (update_s.size() % kSampleEvery == 0) stage.push_back(mapping->stageSeconds());
    }
    const auto t_end = Clock::now();
    stage.push_back(mapping->stageSeconds());  // after the drain of an asynchronous mapping
    const double drain_s = std::chrono::duration<double>(Clock::now() - t_end).count();
    const double run_s = std::chrono::duration<double>(t_end - t_run).count();
    const size_t n = update_s.size();
    if (n < 4 * kSampleEvery)
    {
        std::fprintf(stderr, "%s: %zu frames, need at least %zu\n", argv[2], n, 4 * kSampleEvery);
        return 1;
    }
    std::printf("%s: %zu frames in %.1f s (%.1f frames/s; drain at the end %.2f s)\n", argv[2], n,
                run_s, static_cast<double>(n) / run_s, drain_s);
    // Quarters on the sample grid (the last one ends with the run).
    const size_t samples = n / kSampleEvery;
    std::printf("%-8s %8s %14s", "quarter", "frames", "update_ms/fr");
    for (const auto& kv : stage.back()) std::printf(" %12s", kv.first.c_str());
    std::printf("   (sub-stages in ms/frame)\n");
    for (int q = 0; q < 4; ++q)
    {
        const size_t s0 = samples * q / 4, s1 = q == 3 ? stage.size() - 1 : samples * (q + 1) / 4;
        const size_t f0 = s0 * kSampleEvery, f1 = q == 3 ? n : s1 * kSampleEvery;
        double u = 0;
        for (size_t i = f0; i < f1; ++i) u += update_s[i];
        const double nf = static_cast<double>(f1 - f0);
        std::printf("%-8d %8zu %14.2f", q + 1, f1 - f0, 1e3 * u / nf);
        for (const auto& kv : stage.back())
        {
            const auto a = stage[s0].find(kv.first), b = stage[s1].find(kv.first);
            const double d =
                (b == stage[s1].end() ? 0.0 : b->second) - (a == stage[s0].end() ? 0.0 : a->second);
            std::printf(" %12.2f", 1e3 * d / nf);
        }
        std::printf("\n");
    }
    if (!out_dir.empty())
    {
        const auto t_w = Clock::now();
        mapping->write(out_dir);
        std::printf("write: %.2f s, %zu points\n",
                    std::chrono::duration<double>(Clock::now() - t_w).count(),
                    mapping->staticPoints().xyz.size());
    }
    return 0;
}
}  // namespace

int main(int argc, char** argv)
{
    try
    {
        return run(argc, argv);
    }
    catch (const std::exception& e)
    {
        std::fprintf(stderr, "mapping_long_run: %s\n", e.what());
        return 1;
    }
}
