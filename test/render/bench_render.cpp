/// Render time for 1e5 and 1e6 map points (top-down and perspective, 1280x960, PNG included).
#include <dekf/mapping/Render.h>

#include <benchmark/benchmark.h>
#include <unistd.h>

#include <filesystem>
#include <random>

namespace
{
dekf::mapping::RenderScene scene(std::size_t n)
{
    dekf::mapping::RenderScene s;
    std::mt19937 rng(42);
    std::uniform_real_distribution<float> u(0.f, 1.f);
    s.points.reserve(n);
    s.points_bgr.reserve(n);
    for (std::size_t i = 0; i < n; ++i)
    {
        s.points.emplace_back(10 * u(rng), 8 * u(rng), 2.5f * u(rng));
        s.points_bgr.push_back(
            {uint8_t(255 * u(rng)), uint8_t(255 * u(rng)), uint8_t(255 * u(rng))});
    }
    for (int k = 0; k < 1000; ++k)
        s.trajectory_est.emplace_back(5 + 3 * std::cos(k * 0.01), 4 + 3 * std::sin(k * 0.01), 0.3);
    return s;
}

std::string outFile(const char* name)
{
    const auto d =
        std::filesystem::temp_directory_path() / ("dekf_bench_render_" + std::to_string(getpid()));
    std::filesystem::create_directories(d);
    return (d / name).string();
}

void BM_Topdown(benchmark::State& state)
{
    const auto s = scene(static_cast<std::size_t>(state.range(0)));
    const dekf::mapping::RenderParams p;
    const auto f = outFile("top.png");
    dekf::mapping::RenderStats st;
    double gl = 0, png = 0;
    for (auto _ : state)
    {
        dekf::mapping::renderTopdown(s, p, f, &st);
        gl += st.gl_seconds, png += st.png_seconds;
    }
    state.counters["gl_ms"] = 1e3 * gl / double(state.iterations());
    state.counters["png_ms"] = 1e3 * png / double(state.iterations());
    state.SetItemsProcessed(state.iterations() * state.range(0));
}
void BM_Perspective(benchmark::State& state)
{
    const auto s = scene(static_cast<std::size_t>(state.range(0)));
    const dekf::mapping::RenderParams p;
    const auto f = outFile("3d.png");
    dekf::mapping::RenderStats st;
    double gl = 0, png = 0;
    for (auto _ : state)
    {
        dekf::mapping::renderPerspective(s, p, f, &st);
        gl += st.gl_seconds, png += st.png_seconds;
    }
    state.counters["gl_ms"] = 1e3 * gl / double(state.iterations());
    state.counters["png_ms"] = 1e3 * png / double(state.iterations());
    state.SetItemsProcessed(state.iterations() * state.range(0));
}
}  // namespace

BENCHMARK(BM_Topdown)->Arg(100000)->Arg(1000000)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_Perspective)->Arg(100000)->Arg(1000000)->Unit(benchmark::kMillisecond);
int main(int argc, char** argv)
{
    benchmark::Initialize(&argc, argv);
    benchmark::RunSpecifiedBenchmarks();
    benchmark::Shutdown();
    std::error_code ec;
    std::filesystem::remove_all(std::filesystem::path(outFile("x.png")).parent_path(), ec);
    return 0;
}
