// Issue 2: time per step of the main filter against the number of landmarks, for the
// `dynamic` and `naive` policies on the same data (a robot circling in a ring of landmarks,
// about 10 in view per step). The map is built in a first lap (not timed); the second lap is
// timed. Run: build/bin/bench_ekf [--benchmark_filter=...]
#include <benchmark/benchmark.h>
#include <dekf/backend/DynamicEkfBackend.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <memory>
#include <random>

using namespace dekf;

namespace
{
struct Data
{
    std::vector<core::Step> lap1, lap2;
};

Data makeData(int n_landmarks)
{
    // Landmarks uniform in an annulus of radius 50 m around the circular path, 1.6 sensor ranges
    // wide (so every landmark is seen in the first lap); the sensor range shrinks with N so that
    // about 10 landmarks are in view at any N (same path, drift and loop closure for every N).
    const double R = 50.0;
    const double range = std::clamp(3200.0 / n_landmarks, 1.5, 25.0);
    const double width = 1.6 * range;
    const int steps_per_lap = static_cast<int>(2 * M_PI * R / 0.5);
    std::mt19937 rng(1);
    std::uniform_real_distribution<double> u(0, 1);
    std::normal_distribution<double> nz(0, 1);
    std::vector<Eigen::Vector2d> lm;
    for (int i = 0; i < n_landmarks; ++i)
    {
        const double a = 2 * M_PI * u(rng), r = R + (u(rng) - 0.5) * width;
        lm.emplace_back(r * std::cos(a), r * std::sin(a));
    }
    Data d;
    Eigen::Vector3d x(R, 0, M_PI / 2);
    const double dth = 2 * M_PI / steps_per_lap;
    const Eigen::Vector3d u_step(2 * R * std::sin(dth / 2), 0, dth);
    for (int k = 0; k < 2 * steps_per_lap; ++k)
    {
        core::Step s;
        s.index = static_cast<size_t>(k);
        s.stamp = mrpt::Clock::fromDouble(0.1 * k);
        s.model = core::ObservationModel::RangeBearing2D;
        s.fov.max_range_m = range;
        s.fov.fov_h_rad = M_PI;
        if (k > 0)
        {
            core::Motion m;
            const Eigen::Vector3d sd(0.01, 0.01, 0.002);
            m.delta = u_step + Eigen::Vector3d(sd[0] * nz(rng), sd[1] * nz(rng), sd[2] * nz(rng));
            m.cov = sd.cwiseProduct(sd).asDiagonal();
            s.motions.push_back(m);
            x = backend::composePose(x, u_step);
        }
        for (int i = 0; i < n_landmarks; ++i)
        {
            Eigen::Vector2d z =
                backend::rangeBearing(x, lm[static_cast<size_t>(i)], Eigen::Vector3d::Zero());
            if (z[0] > range || std::abs(z[1]) > M_PI / 2) continue;
            core::LandmarkObservation o;
            o.id = i + 1;
            o.z = z + Eigen::Vector2d(0.05 * nz(rng), 0.005 * nz(rng));
            o.R = Eigen::Vector2d(0.0025, 0.000025).asDiagonal();
            s.observations.push_back(o);
        }
        (k < steps_per_lap ? d.lap1 : d.lap2).push_back(std::move(s));
    }
    return d;
}

const Data& data(int n)
{
    static std::map<int, Data> cache;
    auto it = cache.find(n);
    if (it == cache.end()) it = cache.emplace(n, makeData(n)).first;
    return it->second;
}

void BM_StepMainFilter(benchmark::State& state, const char* policy)
{
    const int n = static_cast<int>(state.range(0));
    const Data& d = data(n);
    backend::BackendParams p;
    p.policy = policy;
    backend::DynamicEkfBackend be;
    be.setParams(p);
    for (const auto& s : d.lap1) be.process(s);
    size_t k = 0, obs = 0;
    for (auto _ : state)
    {
        // Lap 2 revisits the mapped landmarks; the map does not grow any more.
        core::Step s = d.lap2[k % d.lap2.size()];
        s.index = d.lap1.size() + k;
        obs += s.observations.size();
        be.process(s);
        ++k;
    }
    const auto st = be.stats();
    state.counters["landmarks"] = static_cast<double>(st.static_landmarks + st.dynamic_landmarks);
    state.counters["main_cov_side"] = static_cast<double>(st.main_covariance_side);
    state.counters["obs_per_step"] = static_cast<double>(obs) / std::max<size_t>(1, k);
}
}  // namespace

/// The map sizes of the issue, for both policies.
void mapSizes(benchmark::internal::Benchmark* b)
{
    for (int n : {50, 100, 200, 500, 1000, 2000}) b->Arg(n);
    b->Unit(benchmark::kMillisecond);
}

BENCHMARK_CAPTURE(BM_StepMainFilter, dynamic, "dynamic")->Apply(mapSizes);
BENCHMARK_CAPTURE(BM_StepMainFilter, naive, "naive")->Apply(mapSizes);
BENCHMARK_MAIN();
