#include <dekf/simulation/rgbd/RgbdCamera.h>

#include <mrpt/img/CImage.h>
#include <mrpt/poses/CPose3D.h>
#include <boost/math/special_functions/erf.hpp>
#include <opencv2/core.hpp>

#include <algorithm>
#include <array>
#include <cmath>
#include <thread>

namespace dekf::sim
{
namespace
{
uint64_t mix64(uint64_t z)
{
    z += 0x9E3779B97F4A7C15ULL;
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

const std::array<float, 65536>& gaussTable()
{
    static const std::array<float, 65536> table = []
    {
        std::array<float, 65536> t{};
        for (size_t i = 0; i < t.size(); ++i)
        {
            const double p = (static_cast<double>(i) + 0.5) / 65536.0;
            t[i] = static_cast<float>(std::sqrt(2.0) * boost::math::erf_inv(2 * p - 1));
        }
        return t;
    }();
    return table;
}
}  // namespace

float gaussianFromBits(uint16_t bits)
{
    return gaussTable()[bits];
}

void applySensorModel(const CameraParams& cam, const RenderBuffers& clean, uint64_t seed,
                      uint64_t frame, SensorFrame& out, int threads)
{
    const auto& G = gaussTable();
    const int W = clean.camera.width, H = clean.camera.height;
    const size_t n = static_cast<size_t>(W) * static_cast<size_t>(H);
    out.width = W;
    out.height = H;
    out.depth_mm.assign(n, 0);
    out.bgr.assign(3 * n, 0);
    const uint64_t key = mix64(seed ^ mix64(frame + 0x5EED5EEDULL));
    const float cos_max = static_cast<float>(std::cos(cam.max_incidence_deg * M_PI / 180));
    const double fb = cam.fx_px * cam.stereo_baseline_m;
    const double step = cam.disparity_step_px;
    const double edge_ratio = cam.depth_edge_ratio;
    const float sigma_c = static_cast<float>(cam.color_noise_sigma);
    const bool has_colour = clean.bgr.size() == 3 * n;
    auto rows = [&](size_t i0, size_t i1)
    {
        for (size_t i = i0; i < i1; ++i)
        {
            const uint64_t h = mix64(key ^ (static_cast<uint64_t>(i) * 0xD1B54A32D192ED03ULL));
            if (has_colour)
                for (int c = 0; c < 3; ++c)
                {
                    const float v = clean.bgr[3 * i + c] + sigma_c * G[(h >> (16 * c)) & 0xFFFF];
                    out.bgr[3 * i + c] =
                        static_cast<uint8_t>(std::min(255.f, std::max(0.f, v)) + 0.5f);
                }
            const double z = clean.depth[i];
            if (!(z > 0) || clean.cos_incidence[i] < cos_max) continue;
            if (edge_ratio > 0)
            {
                // Depth discontinuity: a 4-neighbour more than edge_ratio * z nearer or farther.
                const size_t u = i % static_cast<size_t>(W), v = i / static_cast<size_t>(W);
                const float lim = static_cast<float>(edge_ratio * z);
                const float zf = static_cast<float>(z);
                if ((u > 0 && std::abs(clean.depth[i - 1] - zf) > lim) ||
                    (u + 1 < static_cast<size_t>(W) && std::abs(clean.depth[i + 1] - zf) > lim) ||
                    (v > 0 && std::abs(clean.depth[i - static_cast<size_t>(W)] - zf) > lim) ||
                    (v + 1 < static_cast<size_t>(H) &&
                     std::abs(clean.depth[i + static_cast<size_t>(W)] - zf) > lim))
                    continue;
            }
            double zn = z + cam.depth_noise_coeff_per_m * z * z * G[(h >> 48) & 0xFFFF];
            if (step > 0 && zn > 0)
            {
                const double disp = std::floor(fb / zn / step + 0.5) * step;
                if (!(disp > 0)) continue;
                zn = fb / disp;
            }
            if (zn < cam.min_depth_m || zn > cam.max_depth_m) continue;
            if (cam.depth_dropout_prob > 0 &&
                static_cast<double>(mix64(h) >> 11) * 0x1.0p-53 < cam.depth_dropout_prob)
                continue;
            out.depth_mm[i] = static_cast<uint16_t>(std::min(65535.0, zn * 1000.0 + 0.5));
        }
    };
    const size_t nt = static_cast<size_t>(std::max(1, threads));
    if (nt == 1)
    {
        rows(0, n);
        return;
    }
    std::vector<std::thread> pool;
    for (size_t t = 1; t < nt; ++t) pool.emplace_back(rows, n * t / nt, n * (t + 1) / nt);
    rows(0, n / nt);
    for (auto& t : pool) t.join();
}

mrpt::obs::CObservation3DRangeScan::Ptr makeRangeScan(const CameraParams& cam, const SensorFrame& f,
                                                      mrpt::Clock::time_point stamp)
{
    auto obs = mrpt::obs::CObservation3DRangeScan::Create();
    obs->sensorLabel = "RGBD";
    obs->timestamp = stamp;
    obs->hasPoints3D = false;
    obs->hasConfidenceImage = false;

    obs->hasRangeImage = true;
    obs->range_is_depth = true;
    obs->rangeUnits = 0.001f;
    obs->rangeImage_setSize(f.height, f.width);
    for (int r = 0; r < f.height; ++r)
        for (int c = 0; c < f.width; ++c)
            obs->rangeImage(r, c) = f.depth_mm[static_cast<size_t>(r) * f.width + c];

    obs->hasIntensityImage = true;
    obs->intensityImageChannel = mrpt::obs::CObservation3DRangeScan::CH_VISIBLE;
    const cv::Mat bgr(f.height, f.width, CV_8UC3, const_cast<uint8_t*>(f.bgr.data()));
    obs->intensityImage = mrpt::img::CImage(bgr, mrpt::img::DEEP_COPY);

    mrpt::img::TCamera K;
    K.ncols = static_cast<uint32_t>(f.width);
    K.nrows = static_cast<uint32_t>(f.height);
    K.setIntrinsicParamsFromValues(cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px);
    K.dist.fill(0);
    obs->cameraParams = K;
    obs->cameraParamsIntensity = K;
    // Registered sensor: the colour camera (optical frame, z forward) sits at the depth frame's
    // origin (x forward, y left, z up).
    obs->relativePoseIntensityWRTDepth = mrpt::poses::CPose3D(0, 0, 0, -M_PI / 2, 0, -M_PI / 2);
    obs->maxRange = static_cast<float>(cam.max_depth_m);
    obs->stdError = static_cast<float>(cam.depth_noise_coeff_per_m * 4.0);  // sigma at 2 m
    obs->sensorPose = mrpt::poses::CPose3D(cam.x_m, cam.y_m, cam.height_m, cam.yaw_deg * M_PI / 180,
                                           cam.tilt_down_deg * M_PI / 180, 0);
    return obs;
}
}  // namespace dekf::sim
