/// \file bench_features.cpp
/// Detect and describe times on a 640x480 image with about 800 keypoints (issue 3): our SURF
/// (regular and upright) against OpenCV's ORB, AKAZE and SIFT, on 1 and 2 threads.
///
/// The image is graf/img1 of the shared Oxford data resized to 640x480 (a fixed-seed synthetic
/// texture when the data is absent). Each detector's threshold is set once, before timing, to
/// give about 800 keypoints on that image.

#include <dekf/frontend/features/Surf.h>

#include <benchmark/benchmark.h>
#include <opencv2/features2d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <functional>
#include <map>
#include <random>
#include <string>

namespace
{
using dekf::frontend::Surf;
using dekf::frontend::SurfParams;

constexpr int kTargetKeypoints = 800;

const cv::Mat& testImage()
{
    static const cv::Mat img = []
    {
        cv::Mat src = cv::imread(std::string(DEKF_SHARED_DATA_DIR) + "/oxford/graf/img1.png",
                                 cv::IMREAD_GRAYSCALE);
        if (src.empty())
        {
            // Fixed-seed blobs on noise: a texture with structure at several scales.
            src = cv::Mat(480, 640, CV_8U, cv::Scalar(128));
            std::mt19937 rng(42);
            std::uniform_int_distribution<int> x(0, 639), y(0, 479), r(2, 25), g(0, 255);
            for (int i = 0; i < 1500; ++i)
                cv::circle(src, {x(rng), y(rng)}, r(rng), cv::Scalar(g(rng)), cv::FILLED);
            cv::GaussianBlur(src, src, cv::Size(0, 0), 1.0);
        }
        cv::Mat out;
        cv::resize(src, out, cv::Size(640, 480), 0, 0, cv::INTER_AREA);
        return out;
    }();
    return img;
}

size_t countKeypoints(const cv::Ptr<cv::Feature2D>& f)
{
    std::vector<cv::KeyPoint> kps;
    f->detect(testImage(), kps);
    return kps.size();
}

/// Bisection on a threshold t in [lo, hi] where the count decreases with t.
template <class Make>
cv::Ptr<cv::Feature2D> tuned(Make make, double lo, double hi, bool log_scale)
{
    for (int it = 0; it < 30; ++it)
    {
        const double mid = log_scale ? std::sqrt(lo * hi) : 0.5 * (lo + hi);
        if (countKeypoints(make(mid)) > kTargetKeypoints)
            lo = mid;
        else
            hi = mid;
    }
    return make(hi);
}

cv::Ptr<cv::Feature2D> detector(const std::string& name)
{
    static std::map<std::string, cv::Ptr<cv::Feature2D>> cache;
    auto it = cache.find(name);
    if (it != cache.end()) return it->second;
    cv::setNumThreads(2);
    cv::Ptr<cv::Feature2D> f;
    auto surf = [](bool upright)
    {
        return [upright](double t) -> cv::Ptr<cv::Feature2D>
        {
            SurfParams p;
            p.hessian_threshold = t;
            p.upright = upright;
            return Surf::create(p);
        };
    };
    if (name == "surf")
        f = tuned(surf(false), 1, 5000, true);
    else if (name == "surf_upright")
        f = tuned(surf(true), 1, 5000, true);
    else if (name == "orb")
        f = cv::ORB::create(kTargetKeypoints);
    else if (name == "akaze")
        f = tuned(
            [](double t) -> cv::Ptr<cv::Feature2D>
            { return cv::AKAZE::create(cv::AKAZE::DESCRIPTOR_MLDB, 0, 3, static_cast<float>(t)); },
            1e-5, 0.1, true);
    else if (name == "sift")
        f = tuned([](double t) -> cv::Ptr<cv::Feature2D> { return cv::SIFT::create(0, 3, t); },
                  1e-4, 0.5, true);
    cache[name] = f;
    return f;
}

enum class Stage
{
    Detect,
    Describe,
    Both
};

void run(benchmark::State& state, const std::string& name, Stage stage)
{
    const cv::Ptr<cv::Feature2D> f = detector(name);
    const int threads = static_cast<int>(state.range(0));
    cv::setNumThreads(threads);
    const cv::Mat& img = testImage();
    std::vector<cv::KeyPoint> kps;
    f->detect(img, kps);
    const std::vector<cv::KeyPoint> detected = kps;
    cv::Mat desc;
    for (auto _ : state)
    {
        switch (stage)
        {
            case Stage::Detect:
                f->detect(img, kps);
                break;
            case Stage::Describe:
                kps = detected;
                f->compute(img, kps, desc);
                break;
            case Stage::Both:
                f->detectAndCompute(img, cv::noArray(), kps, desc);
                break;
        }
        benchmark::DoNotOptimize(kps.data());
        benchmark::ClobberMemory();
    }
    state.counters["keypoints"] = static_cast<double>(kps.size());
    cv::setNumThreads(-1);
}

void registerAll()
{
    for (const std::string name : {"surf", "surf_upright", "orb", "akaze", "sift"})
        for (const auto& [sname, stage] :
             {std::pair{"detect", Stage::Detect}, std::pair{"describe", Stage::Describe},
              std::pair{"detect_describe", Stage::Both}})
        {
            benchmark::RegisterBenchmark((name + "/" + sname).c_str(),
                                         [name = name, stage = stage](benchmark::State& s)
                                         { run(s, name, stage); })
                ->Arg(1)
                ->Arg(2)
                ->ArgName("threads")
                ->Unit(benchmark::kMillisecond)
                ->UseRealTime()
                ->MinTime(0.5);
        }
}
}  // namespace

int main(int argc, char** argv)
{
    registerAll();
    benchmark::Initialize(&argc, argv);
    if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
    benchmark::RunSpecifiedBenchmarks();
    benchmark::Shutdown();
    return 0;
}
