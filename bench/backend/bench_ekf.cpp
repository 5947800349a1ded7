// Issue 2: time per step of the main filter against the number of landmarks, for the
// `dynamic`, `gated` (EKF SLAM as practitioners run it: the chi-square gate, no state analysis;
// the fair baseline) and `naive` policies on the same data (a robot circling in a ring of
// landmarks, about 10 in view per step). The map is built in a first lap (not timed); the second
// lap is timed. Run: build/bin/bench_ekf [--benchmark_filter=...]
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
    const auto st0 = be.stats();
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
    // Observations the update used and the gate rejected: a policy that gates everything out
    // has cheap steps that are no filter work (gated at 1000 landmarks, docs/backend.md).
    state.counters["used_per_step"] =
        static_cast<double>(st.observations_used - st0.observations_used) /
        static_cast<double>(std::max<size_t>(1, k));
    state.counters["gated_per_step"] =
        static_cast<double>(st.observations_gated - st0.observations_gated) /
        static_cast<double>(std::max<size_t>(1, k));
}
}  // namespace

/// The main filter's own operations at the RGB-D room's size (3-D points, max_landmarks 400,
/// 40 measurements per step): one joint update, and the per-step map changes (a batch of 20
/// landmarks added and 20 others removed, or a single one in and out), at constant size.
struct Main3D
{
    backend::EkfSlam f{3};
    mrpt::poses::CPose3D T_rs{0.1, 0.0, 0.5, -M_PI / 2, 0, -M_PI / 2};
    Eigen::Matrix3d R = Eigen::Vector3d(4e-4, 4e-4, 9e-4).asDiagonal();
    std::mt19937 rng{3};
    backend::EkfSlam::Key next = 0;

    explicit Main3D(int n_landmarks)
    {
        f.reset(Eigen::Vector3d(0, 0, 0), Eigen::Vector3d(1e-4, 1e-4, 1e-5).asDiagonal());
        f.addLandmarks(batch(n_landmarks), core::ObservationModel::Point3D, T_rs);
    }
    std::vector<backend::EkfSlam::NewLandmark> batch(int k)
    {
        std::uniform_real_distribution<double> u(0, 1);
        std::vector<backend::EkfSlam::NewLandmark> b;
        for (int a = 0; a < k; ++a)
            b.push_back(
                {next++,
                 Eigen::Vector3d(-0.8 + 1.6 * u(rng), -0.6 + 1.2 * u(rng), 0.8 + 2.5 * u(rng)), R});
        return b;
    }
    std::vector<backend::EkfSlam::Key> spread(size_t k) const
    {
        std::vector<backend::EkfSlam::Key> keys;
        const auto& all = f.keys();
        for (size_t i = 0; i < k; ++i) keys.push_back(all[(i * 37 + 5) % all.size()]);
        std::sort(keys.begin(), keys.end());
        keys.erase(std::unique(keys.begin(), keys.end()), keys.end());
        return keys;
    }
};

void BM_Main3DUpdate(benchmark::State& state)
{
    Main3D m(static_cast<int>(state.range(0)));
    std::normal_distribution<double> nz(0, 1);
    for (auto _ : state)
    {
        m.f.predictIncrement(Eigen::Vector3d(0.01, 0, 0.002),
                             Eigen::Vector3d(1e-6, 1e-6, 1e-7).asDiagonal());
        std::vector<backend::EkfSlam::Measurement> ms;
        for (auto k : m.spread(40))
        {
            auto p = m.f.predict(k, core::ObservationModel::Point3D, m.T_rs, m.R);
            ms.push_back(
                {p, Eigen::Vector3d(0.01 * nz(m.rng), 0.01 * nz(m.rng), 0.02 * nz(m.rng)), m.R});
        }
        m.f.update(ms);
    }
    state.counters["state"] = static_cast<double>(m.f.stateSize());
}

void BM_Main3DAddRemove(benchmark::State& state)
{
    Main3D m(static_cast<int>(state.range(0)));
    const int k = static_cast<int>(state.range(1));
    for (auto _ : state)
    {
        if (k == 1)
        {
            m.f.removeLandmark(m.f.keys()[m.f.numLandmarks() / 2]);
            const auto b = m.batch(1);
            m.f.addLandmark(b[0].key, core::ObservationModel::Point3D, b[0].z, b[0].R, m.T_rs);
        }
        else
        {
            m.f.removeLandmarks(m.spread(static_cast<size_t>(k)));
            m.f.addLandmarks(m.batch(k), core::ObservationModel::Point3D, m.T_rs);
        }
    }
    state.counters["state"] = static_cast<double>(m.f.stateSize());
}
BENCHMARK(BM_Main3DUpdate)->Arg(400)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_Main3DAddRemove)->Args({400, 1})->Args({400, 20})->Unit(benchmark::kMillisecond);

/// The map sizes of the issue, for both policies. A fixed number of timed steps (the first 60
/// of lap 2), so that both policies are timed on the same steps: with a time-based count the
/// policies ran different steps, and 10 steps at 2000 landmarks once read as "dynamic 3.8 times
/// slower" (docs/backend.md).
void mapSizes(benchmark::internal::Benchmark* b)
{
    for (int n : {50, 100, 200, 500, 1000, 2000}) b->Arg(n);
    b->Iterations(60)->Repetitions(3);
    b->Unit(benchmark::kMillisecond);
}

BENCHMARK_CAPTURE(BM_StepMainFilter, dynamic, "dynamic")->Apply(mapSizes);
BENCHMARK_CAPTURE(BM_StepMainFilter, gated, "gated")->Apply(mapSizes);
BENCHMARK_CAPTURE(BM_StepMainFilter, naive, "naive")->Apply(mapSizes);
BENCHMARK_MAIN();
