/// Issue 5, frontend "rgbd": configuration, raw depth resampling, descriptor conversion.

#include <dekf/core/Config.h>
#include <dekf/frontend/features/Depth.h>
#include <dekf/frontend/rgbd/RgbdFrontend.h>

#include <gtest/gtest.h>

#include <opencv2/core.hpp>

#include <random>

namespace dekf::frontend
{
namespace
{
/// The shipped config/rgbd.ini, with overrides. The other stages' sections are marked used, so
/// checkAllUsed() checks the frontend's ([frontend], [surf], [depth], [selection]).
core::Config frontendConfig(const std::vector<std::string>& overrides = {})
{
    auto cfg = core::Config::fromFile(std::string(DEKF_SOURCE_DIR) + "/config/rgbd.ini", overrides);
    for (const auto& s : cfg.sections())
        if (s != "frontend" && s != "surf" && s != "depth" && s != "selection")
            cfg.markSectionUsed(s);
    return cfg;
}

std::string configError(const std::vector<std::string>& overrides)
{
    try
    {
        RgbdFrontend f;
        f.configure(frontendConfig(overrides), "frontend");
    }
    catch (const core::ConfigError& e)
    {
        return e.what();
    }
    return "";
}

/// A synthetic scan: depth camera and intensity camera of different size and pose.
mrpt::obs::CObservation3DRangeScan makeScan(bool registered)
{
    mrpt::obs::CObservation3DRangeScan o;
    o.hasRangeImage = true;
    o.rangeUnits = 0.001f;
    o.range_is_depth = true;
    o.rangeImage.resize(60, 80);
    std::mt19937 rng(3);
    std::uniform_int_distribution<int> d(400, 4000);
    for (int r = 0; r < 60; ++r)
        for (int c = 0; c < 80; ++c)
            o.rangeImage(r, c) = (r * 80 + c) % 7 == 0 ? 0 : static_cast<uint16_t>(d(rng));
    o.cameraParams.ncols = 80;
    o.cameraParams.nrows = 60;
    o.cameraParams.fx(70);
    o.cameraParams.fy(70);
    o.cameraParams.cx(39.5);
    o.cameraParams.cy(29.5);
    o.cameraParamsIntensity = o.cameraParams;
    o.relativePoseIntensityWRTDepth = mrpt::poses::CPose3D(0, 0, 0, -M_PI / 2, 0, -M_PI / 2);
    if (!registered)
    {
        o.cameraParamsIntensity.ncols = 100;
        o.cameraParamsIntensity.nrows = 70;
        o.cameraParamsIntensity.fx(90);
        o.cameraParamsIntensity.fy(88);
        o.cameraParamsIntensity.cx(50);
        o.cameraParamsIntensity.cy(35);
        o.relativePoseIntensityWRTDepth =
            mrpt::poses::CPose3D(0.01, -0.025, 0.003, -M_PI / 2 + 0.02, 0.01, -M_PI / 2);
    }
    return o;
}
}  // namespace

TEST(RgbdFrontendConfig, ShippedConfigUsesEveryKey)
{
    const auto cfg = frontendConfig();
    RgbdFrontend f;
    f.configure(cfg, "frontend");
    EXPECT_NO_THROW(cfg.checkAllUsed());
    EXPECT_EQ(f.params().detector, "surf");
    EXPECT_EQ(f.params().max_features, 300);
    EXPECT_EQ(f.params().motion, "auto");
    // The rawlog's own odometry pose: no robot calibration is built in.
    EXPECT_EQ(f.params().odometry.odometry, "auto");
    EXPECT_EQ(f.params().odometry.ticks_per_m, 0.0);
    EXPECT_EQ(f.params().odometry.wheel_base_m, 0.0);
}

TEST(RgbdFrontendConfig, BadValuesNameTheKey)
{
    EXPECT_NE(configError({"frontend.max_features=-1"}).find("max_features"), std::string::npos);
    const std::string e = configError({"frontend.detector=fast"});
    EXPECT_NE(e.find("detector"), std::string::npos) << e;
    EXPECT_NE(e.find("surf"), std::string::npos) << e;  // the registered names
    EXPECT_NE(configError({"frontend.odometry=gps"}).find("odometry"), std::string::npos);
    EXPECT_NE(configError({"frontend.motion=gps"}).find("motion"), std::string::npos);
    // Encoders need this robot's own calibration: both keys are required, and only then used.
    EXPECT_NE(configError({"frontend.odometry=encoders"}).find("ticks_per_m"), std::string::npos);
    EXPECT_NE(configError({"frontend.odometry=encoders", "frontend.ticks_per_m=8000"})
                  .find("wheel_base_m"),
              std::string::npos);
    EXPECT_NE(configError({"frontend.odometry=encoders", "frontend.ticks_per_m=8000",
                           "frontend.wheel_base_m=0"})
                  .find("wheel_base_m"),
              std::string::npos);
    EXPECT_NE(
        configError({"frontend.wheel_base_m=0.35"}).find("only used with odometry = encoders"),
        std::string::npos);
    EXPECT_EQ(configError({"frontend.odometry=encoders", "frontend.ticks_per_m=8000",
                           "frontend.wheel_base_m=0.335"}),
              "");
    EXPECT_NE(configError({"visual_odometry.min_inliers=2"}).find("min_inliers"),
              std::string::npos);
    EXPECT_NE(configError({"frontend.fusion_probability=1"}).find("fusion_probability"),
              std::string::npos);
    EXPECT_NE(configError({"surf.octaves=0"}).find("octaves"), std::string::npos);
    EXPECT_NE(configError({"depth.max_depth_m=0.1"}).find("max_depth_m"), std::string::npos);
    EXPECT_EQ(configError({}), "");
}

TEST(RgbdFrontendConfig, UnknownKeyIsReported)
{
    const auto cfg = frontendConfig({"frontend.max_feature=10"});
    RgbdFrontend f;
    f.configure(cfg, "frontend");
    try
    {
        cfg.checkAllUsed();
        FAIL() << "expected an unused-key error";
    }
    catch (const core::ConfigError& e)
    {
        EXPECT_NE(std::string(e.what()).find("max_feature"), std::string::npos) << e.what();
    }
}

TEST(RgbdRawDepth, EqualsTheSharedResamplingWithoutSmoothingOrGating)
{
    DepthParams p;
    p.smoothing = "none";
    p.min_depth_m = 1e-6;
    p.max_depth_m = 1e6;
    for (bool registered : {true, false})
    {
        SCOPED_TRACE(registered);
        const auto o = makeScan(registered);
        const int w = static_cast<int>(o.cameraParamsIntensity.ncols);
        const int h = static_cast<int>(o.cameraParamsIntensity.nrows);
        const cv::Mat ref = depthInIntensityFrame(o, p);
        ASSERT_EQ(ref.cols, w);
        ASSERT_EQ(ref.rows, h);
        std::vector<float> buf(static_cast<size_t>(w) * h, -1.0f);
        cv::Mat raw(h, w, CV_32F, buf.data());
        rawDepthInIntensityFrame(o, w, h, raw);
        ASSERT_EQ(raw.data, reinterpret_cast<uchar*>(buf.data()));  // written in place
        size_t valid = 0, diff = 0;
        for (int r = 0; r < h; ++r)
            for (int c = 0; c < w; ++c)
            {
                const float a = raw.at<float>(r, c), b = ref.at<float>(r, c);
                valid += a > 0;
                if (std::abs(a - b) > 1e-5f * std::max(1.0f, b)) ++diff;
            }
        EXPECT_EQ(diff, 0u);
        EXPECT_GT(valid, static_cast<size_t>(w * h / 3));
    }
}

TEST(RgbdRawDepth, RangesAlongTheRayBecomeDepth)
{
    auto o = makeScan(true);
    o.range_is_depth = false;
    cv::Mat raw;
    rawDepthInIntensityFrame(o, 80, 60, raw);
    const double ky = (39.5 - 5) / 70.0, kz = (29.5 - 7) / 70.0;
    const double want = o.rangeImage(7, 5) * 0.001 / std::sqrt(1 + ky * ky + kz * kz);
    EXPECT_NEAR(raw.at<float>(7, 5), want, 1e-5);
}

TEST(RgbdDescriptors, BitsToFloatsGivesHammingAsSquaredL2)
{
    const uint8_t a[2] = {0b10110001, 0xFF}, b[2] = {0b00110011, 0x0F};
    const auto fa = bitsToFloats(a, 2), fb = bitsToFloats(b, 2);
    ASSERT_EQ(fa.size(), 16u);
    double d2 = 0;
    for (size_t i = 0; i < 16; ++i) d2 += (fa[i] - fb[i]) * (fa[i] - fb[i]);
    EXPECT_EQ(d2, 2 + 4);
    EXPECT_EQ(fa[0], 1.0f);
    EXPECT_EQ(fa[1], 0.0f);
}

namespace
{
// OpenCV's worker count is process-wide: it changes only while no other lease is held, and a
// lease given back lets the next change happen.
TEST(OpenCvThreads, CountChangesOnlyWhileNoOtherFrontendIsOpen)
{
    const int before = cv::getNumThreads();
    {
        OpenCvThreadsLease a, b;
        EXPECT_TRUE(a.acquire(1));
        EXPECT_EQ(cv::getNumThreads(), 1);
        EXPECT_FALSE(b.acquire(3));  // a is open: the count stays
        EXPECT_EQ(cv::getNumThreads(), 1);
        EXPECT_EQ(OpenCvThreadsLease::heldCount(), 2);
        EXPECT_TRUE(b.acquire(1));                      // the count it asks for: nothing to change
        EXPECT_TRUE(b.acquire(0));                      // 0: whatever the count is
        EXPECT_EQ(OpenCvThreadsLease::heldCount(), 2);  // taken again, not twice
        a.release();
        a.release();  // nothing when not held
        EXPECT_EQ(OpenCvThreadsLease::heldCount(), 1);
        EXPECT_TRUE(b.acquire(3));  // b alone: re-acquiring may change the count
        EXPECT_EQ(cv::getNumThreads(), 3);
    }
    EXPECT_EQ(OpenCvThreadsLease::heldCount(), 0);
    cv::setNumThreads(before);
}

}  // namespace
}  // namespace dekf::frontend
