/// \file test_surf.cpp
/// Issue 3: our SURF. Invariance on synthetic transforms of a fixed-seed textured image, keypoint
/// conventions, edge cases (blank, tiny, 16-bit, colour, non-contiguous) and determinism.

#include "TestImages.h"

#include <dekf/core/Config.h>
#include <dekf/frontend/features/Evaluation.h>
#include <dekf/frontend/features/Surf.h>

#include <gtest/gtest.h>
#include <opencv2/imgproc.hpp>

#include <cmath>
#include <cstdlib>
#include <cstring>
#include <random>

namespace dekf::frontend
{
namespace
{
using test::rotationAboutCentre;
using test::texturedImage;
using test::warp;

struct Detection
{
    std::vector<cv::KeyPoint> kps;
    cv::Mat desc;
};

Detection run(const cv::Mat& img, const SurfParams& p)
{
    Detection d;
    Surf::create(p)->detectAndCompute(img, cv::noArray(), d.kps, d.desc);
    return d;
}

SurfParams defaults()
{
    SurfParams p;
    p.hessian_threshold = 200;
    return p;
}

HomographyScores scoreTransform(const cv::Matx33d& H, const SurfParams& p, double noise_sigma = 0)
{
    const cv::Mat img = texturedImage();
    cv::Mat img2 = warp(img, H, img.size());
    if (noise_sigma > 0)
    {
        cv::Mat noise(img2.size(), CV_32F);
        cv::RNG rng(1234);
        rng.fill(noise, cv::RNG::NORMAL, 0.0, noise_sigma);
        cv::Mat f;
        img2.convertTo(f, CV_32F);
        f += noise;
        f.convertTo(img2, CV_8U);
    }
    const Detection a = run(img, p), b = run(img2, p);
    return evaluateHomography(a.kps, a.desc, img.size(), b.kps, b.desc, img2.size(), H,
                              cv::NORM_L2);
}

cv::Matx33d zoomAboutCentre(cv::Size size, double s)
{
    const double cx = 0.5 * (size.width - 1), cy = 0.5 * (size.height - 1);
    return {s, 0, (1 - s) * cx, 0, s, (1 - s) * cy, 0, 0, 1};
}

bool sameBits(const Detection& a, const Detection& b)
{
    if (a.kps.size() != b.kps.size()) return false;
    for (size_t i = 0; i < a.kps.size(); ++i)
    {
        const cv::KeyPoint &x = a.kps[i], &y = b.kps[i];
        if (std::memcmp(&x.pt, &y.pt, sizeof(x.pt)) != 0 || x.size != y.size ||
            x.angle != y.angle || x.response != y.response || x.octave != y.octave ||
            x.class_id != y.class_id)
            return false;
    }
    if (a.desc.size() != b.desc.size() || a.desc.type() != b.desc.type()) return false;
    return a.desc.empty() ||
           std::memcmp(a.desc.data, b.desc.data, a.desc.total() * a.desc.elemSize()) == 0;
}
}  // namespace

// --- invariance ------------------------------------------------------------------------------

class SurfRotation : public ::testing::TestWithParam<double>
{
};

TEST_P(SurfRotation, RepeatableAndMatchable)
{
    const cv::Size size = texturedImage().size();
    const HomographyScores s = scoreTransform(rotationAboutCentre(size, GetParam()), defaults());
    EXPECT_GT(s.common1, 100);
    // Measured (issue 3, current defaults): 30 deg: 0.82 / 0.70 / 0.96; 60 deg: 0.85 / 0.70 /
    // 0.96; 90 deg: 0.98 / 0.85 / 0.99 (before: 0.79 / 0.65 / 0.94, 0.81 / 0.67 / 0.93, 1.00 /
    // 0.88 / 1.00).
    EXPECT_GE(s.repeatability, 0.68) << "rotation " << GetParam();
    EXPECT_GE(s.matching_score, 0.55) << "rotation " << GetParam();
    EXPECT_GE(s.precision, 0.83) << "rotation " << GetParam();
}

INSTANTIATE_TEST_SUITE_P(Issue3, SurfRotation, ::testing::Values(30.0, 60.0, 90.0));

class SurfScale : public ::testing::TestWithParam<double>
{
};

TEST_P(SurfScale, RepeatableAndMatchable)
{
    const cv::Size size = texturedImage().size();
    const HomographyScores s = scoreTransform(zoomAboutCentre(size, GetParam()), defaults());
    EXPECT_GT(s.common1, 30);
    // Measured (issue 3, current defaults): 1.5: 0.79 / 0.69; 2: 0.83 / 0.77 (before: 0.77 /
    // 0.67, 0.82 / 0.72).
    EXPECT_GE(s.repeatability, 0.65) << "scale " << GetParam();
    EXPECT_GE(s.matching_score, 0.55) << "scale " << GetParam();
}

INSTANTIATE_TEST_SUITE_P(Issue3, SurfScale, ::testing::Values(1.5, 2.0));

TEST(Surf, NoiseKeepsRepeatability)
{
    const HomographyScores s = scoreTransform(cv::Matx33d::eye(), defaults(), 8.0);
    // Measured (issue 3, current defaults): 0.95 / 0.90 with sigma 8 grey levels (before: 0.91 /
    // 0.88).
    EXPECT_GE(s.repeatability, 0.80);
    EXPECT_GE(s.matching_score, 0.75);
}

TEST(Surf, UprightFailsRotationButNotTranslation)
{
    SurfParams up = defaults();
    up.upright = true;
    const cv::Size size = texturedImage().size();
    const HomographyScores rotated = scoreTransform(rotationAboutCentre(size, 60), up);
    const HomographyScores regular = scoreTransform(rotationAboutCentre(size, 60), defaults());
    const HomographyScores shifted = scoreTransform({1, 0, 7, 0, 1, -5, 0, 0, 1}, up);
    // Detection does not depend on the orientation, the descriptor does.
    // Measured (issue 3): upright at 60 deg: repeatability 0.81, matching score 0.004;
    // regular 0.67; upright shifted 0.98.
    EXPECT_GE(rotated.repeatability, 0.70);
    EXPECT_LT(rotated.matching_score, 0.10);
    EXPECT_GT(regular.matching_score, rotated.matching_score + 0.45);
    EXPECT_GE(shifted.matching_score, 0.88);
}

TEST(Surf, ExtendedDescriptorMatchesUnderRotation)
{
    SurfParams p = defaults();
    p.extended = true;
    const cv::Size size = texturedImage().size();
    const HomographyScores s = scoreTransform(rotationAboutCentre(size, 30), p);
    EXPECT_GE(s.matching_score, 0.50);  // measured 0.62 (issue 3)
}

// --- keypoint conventions ----------------------------------------------------------------------

TEST(Surf, SingleBlobIsFoundAtItsCentreWithLaplacianSign)
{
    for (const bool dark : {true, false})
    {
        cv::Mat img(200, 200, CV_8U, cv::Scalar(dark ? 220 : 30));
        cv::circle(img, {100, 90}, 10, cv::Scalar(dark ? 30 : 220), cv::FILLED, cv::LINE_AA);
        cv::GaussianBlur(img, img, cv::Size(0, 0), 1.0);
        SurfParams p;
        p.hessian_threshold = 1000;
        const Detection d = run(img, p);
        ASSERT_FALSE(d.kps.empty());
        const cv::KeyPoint& k = d.kps.front();  // strongest
        EXPECT_NEAR(k.pt.x, 100.0, 0.5);
        EXPECT_NEAR(k.pt.y, 90.0, 0.5);
        EXPECT_EQ(k.class_id, dark ? 1 : -1);
        // A disc of radius R peaks near sigma = R / sqrt(2); SURF's s = 1.2 L / 9.
        const double s = 1.2 * k.size / 9.0;
        EXPECT_GT(s, 0.5 * 10 / std::sqrt(2.0));
        EXPECT_LT(s, 2.0 * 10 / std::sqrt(2.0));
    }
}

TEST(Surf, KeypointFieldsAndDescriptorsFollowOpenCV)
{
    const SurfParams p = defaults();
    const Detection d = run(texturedImage(), p);
    ASSERT_GT(d.kps.size(), 100u);
    ASSERT_EQ(d.desc.rows, static_cast<int>(d.kps.size()));
    EXPECT_EQ(d.desc.cols, 64);
    EXPECT_EQ(d.desc.type(), CV_32F);
    auto surf = Surf::create(p);
    EXPECT_EQ(surf->descriptorSize(), 64);
    EXPECT_EQ(surf->descriptorType(), CV_32F);
    EXPECT_EQ(surf->defaultNorm(), cv::NORM_L2);
    for (size_t i = 0; i < d.kps.size(); ++i)
    {
        const cv::KeyPoint& k = d.kps[i];
        EXPECT_GE(k.angle, 0.0f);
        EXPECT_LT(k.angle, 360.0f);
        EXPECT_GT(k.response, p.hessian_threshold);
        EXPECT_GE(k.size, 9.0f);
        EXPECT_TRUE(k.class_id == 1 || k.class_id == -1);
        EXPECT_GE(k.octave, 0);
        EXPECT_LT(k.octave, p.octaves);
        EXPECT_NEAR(cv::norm(d.desc.row(static_cast<int>(i))), 1.0, 1e-4);
        if (i > 0)
        {
            EXPECT_GE(d.kps[i - 1].response, k.response);  // best first
        }
    }
    SurfParams ext = p;
    ext.extended = true;
    EXPECT_EQ(run(texturedImage(), ext).desc.cols, 128);
}

TEST(Surf, OpenCvMatchersDrawingAndFiltersWorkUnchanged)
{
    const cv::Mat img = texturedImage();
    const cv::Matx33d H = rotationAboutCentre(img.size(), 30);
    const cv::Mat img2 = warp(img, H, img.size());
    cv::Ptr<cv::Feature2D> f = Surf::create(defaults());
    std::vector<cv::KeyPoint> k1, k2;
    cv::Mat d1, d2;
    f->detectAndCompute(img, cv::noArray(), k1, d1);
    f->detectAndCompute(img2, cv::noArray(), k2, d2);
    cv::BFMatcher matcher(f->defaultNorm(), true);
    std::vector<cv::DMatch> matches;
    matcher.match(d1, d2, matches);
    ASSERT_GT(matches.size(), 50u);
    int good = 0;
    for (const auto& m : matches)
    {
        const cv::Point2f p = k1[static_cast<size_t>(m.queryIdx)].pt;
        const cv::Vec3d q = H * cv::Vec3d(p.x, p.y, 1.0);
        const cv::Point2f r(static_cast<float>(q[0] / q[2]), static_cast<float>(q[1] / q[2]));
        if (cv::norm(r - k2[static_cast<size_t>(m.trainIdx)].pt) < 3.0) ++good;
    }
    EXPECT_GT(good, static_cast<int>(0.7 * static_cast<double>(matches.size())));
    cv::Mat canvas;
    cv::drawKeypoints(img, k1, canvas, cv::Scalar::all(-1),
                      cv::DrawMatchesFlags::DRAW_RICH_KEYPOINTS);
    EXPECT_EQ(canvas.size(), img.size());
    std::vector<cv::KeyPoint> best = k1;
    cv::KeyPointsFilter::retainBest(best, 10);
    ASSERT_EQ(best.size(), 10u);
    float top = 0;  // retainBest does not keep the order
    for (const auto& k : best) top = std::max(top, k.response);
    EXPECT_EQ(top, k1.front().response);
}

TEST(Surf, ComputeOnGivenKeypointsKeepsThemAndFillsMissingAngles)
{
    const cv::Mat img = texturedImage();
    auto surf = Surf::create(defaults());
    std::vector<cv::KeyPoint> kps;
    surf->detect(img, kps);
    ASSERT_FALSE(kps.empty());
    const std::vector<cv::KeyPoint> detected = kps;
    cv::Mat desc;
    surf->compute(img, kps, desc);
    ASSERT_EQ(kps.size(), detected.size());
    EXPECT_EQ(kps.front().angle, detected.front().angle);
    // Foreign keypoints: no angle, at the border and outside the image: no crash, no removal.
    std::vector<cv::KeyPoint> foreign = {cv::KeyPoint(240, 240, 20, -1), cv::KeyPoint(0, 0, 30, -1),
                                         cv::KeyPoint(-50, 900, 15, -1)};
    surf->compute(img, foreign, desc);
    ASSERT_EQ(foreign.size(), 3u);
    EXPECT_EQ(desc.rows, 3);
    EXPECT_GE(foreign[0].angle, 0.0f);
}

TEST(Surf, MaxKeypointsCapsAndSpreads)
{
    SurfParams p = defaults();
    p.hessian_threshold = 10;
    p.max_keypoints = 200;
    const cv::Mat img = texturedImage();
    const Detection d = run(img, p);
    EXPECT_EQ(d.kps.size(), 200u);
    // Every quarter of the image keeps some keypoints.
    int quarters[4] = {0, 0, 0, 0};
    for (const auto& k : d.kps) ++quarters[(k.pt.x > 240 ? 1 : 0) + (k.pt.y > 240 ? 2 : 0)];
    for (int q : quarters) EXPECT_GT(q, 20);
}

TEST(Surf, MaskRestrictsDetection)
{
    const cv::Mat img = texturedImage();
    cv::Mat mask(img.size(), CV_8U, cv::Scalar(0));
    mask(cv::Rect(0, 0, 240, 480)).setTo(255);
    std::vector<cv::KeyPoint> kps;
    Surf::create(defaults())->detect(img, kps, mask);
    ASSERT_FALSE(kps.empty());
    for (const auto& k : kps) EXPECT_LT(k.pt.x, 240.5f);
}

// --- edge cases ------------------------------------------------------------------------------

TEST(Surf, BlankTinyAndEmptyImagesGiveNoKeypoints)
{
    auto surf = Surf::create(defaults());
    std::vector<cv::KeyPoint> kps;
    cv::Mat desc;
    surf->detectAndCompute(cv::Mat(480, 640, CV_8U, cv::Scalar(77)), cv::noArray(), kps, desc);
    EXPECT_TRUE(kps.empty());
    EXPECT_EQ(desc.rows, 0);
    // Smaller than the first filter pair: nothing, no crash.
    for (const cv::Size s : {cv::Size(1, 1), cv::Size(8, 8), cv::Size(14, 40), cv::Size(40, 14)})
    {
        cv::Mat tiny(s, CV_8U);
        cv::randu(tiny, 0, 255);
        surf->detectAndCompute(tiny, cv::noArray(), kps, desc);
        EXPECT_TRUE(kps.empty()) << s;
    }
    surf->detectAndCompute(cv::Mat(), cv::noArray(), kps, desc);
    EXPECT_TRUE(kps.empty());
}

TEST(Surf, SixteenBitColourFloatAndRoiGiveTheGreyResult)
{
    const cv::Mat grey = texturedImage();
    const Detection ref = run(grey, defaults());
    ASSERT_FALSE(ref.kps.empty());

    cv::Mat img16;
    grey.convertTo(img16, CV_16U, 257.0);
    EXPECT_TRUE(sameBits(run(img16, defaults()), ref));

    cv::Mat colour;
    cv::cvtColor(grey, colour, cv::COLOR_GRAY2BGR);
    EXPECT_TRUE(sameBits(run(colour, defaults()), ref));
    cv::Mat bgra;
    cv::cvtColor(grey, bgra, cv::COLOR_GRAY2BGRA);
    EXPECT_TRUE(sameBits(run(bgra, defaults()), ref));

    cv::Mat f32;
    grey.convertTo(f32, CV_32F, 1.0 / 255.0);
    EXPECT_TRUE(sameBits(run(f32, defaults()), ref));

    // A non-contiguous view gives the same as its contiguous copy.
    cv::Mat big(600, 700, CV_8U, cv::Scalar(0));
    grey.copyTo(big(cv::Rect(100, 50, grey.cols, grey.rows)));
    const cv::Mat roi = big(cv::Rect(100, 50, grey.cols, grey.rows));
    ASSERT_FALSE(roi.isContinuous());
    EXPECT_TRUE(sameBits(run(roi, defaults()), ref));
}

TEST(Surf, IntegralImageBoxSumsStayExactBeyondTwoToThe32)
{
    // 4200 x 4200 x 255 = 4.5e9 > 2^32: the uint32 integral wraps, box sums must not.
    const cv::Mat white(4200, 4200, CV_8U, cv::Scalar(255));
    const cv::Mat I = surf_detail::integralU32(white);
    auto at = [&](int y, int x) { return static_cast<uint32_t>(I.at<int32_t>(y, x)); };
    auto box = [&](int y0, int x0, int y1, int x1)
    { return static_cast<int32_t>(at(y1, x1) - at(y0, x1) - at(y1, x0) + at(y0, x0)); };
    EXPECT_EQ(box(4190, 4190, 4200, 4200), 100 * 255);
    EXPECT_EQ(box(0, 0, 10, 10), 100 * 255);
    EXPECT_EQ(box(2000, 3000, 2100, 3050), 5000 * 255);
}

TEST(Surf, UnsupportedTypesThrowClearly)
{
    auto surf = Surf::create(defaults());
    std::vector<cv::KeyPoint> kps;
    try
    {
        surf->detect(cv::Mat(100, 100, CV_64F, cv::Scalar(0.5)), kps);
        FAIL() << "no exception for a 64F image";
    }
    catch (const cv::Exception& e)
    {
        EXPECT_NE(std::string(e.what()).find("unsupported image depth"), std::string::npos);
    }
    EXPECT_THROW(surf->detect(cv::Mat(100, 100, CV_8UC2, cv::Scalar(1, 2)), kps), cv::Exception);
}

TEST(Surf, SameImageSameBitsForAnyThreadCount)
{
    const cv::Mat img = texturedImage(640, 480, 3);
    const int saved = cv::getNumThreads();
    cv::setNumThreads(1);
    const Detection one = run(img, defaults());
    cv::setNumThreads(2);
    const Detection two = run(img, defaults());
    const Detection again = run(img, defaults());
    cv::setNumThreads(saved);
    ASSERT_FALSE(one.kps.empty());
    EXPECT_TRUE(sameBits(one, two));
    EXPECT_TRUE(sameBits(two, again));
}

TEST(Surf, Avx2AndBaselineKernelsGiveTheSameBits)
{
    // The response maps of octave 0 have an AVX2 kernel beside the baseline one (Surf.cpp); both
    // must give the same keypoints and descriptors, or results would depend on the machine.
    if (!surf_detail::simdAvailable()) GTEST_SKIP() << "this CPU has no AVX2: one kernel only";
    const cv::Mat img = texturedImage(640, 480, 3);
    for (const bool upright : {false, true})
    {
        SurfParams p = defaults();
        p.upright = upright;
        const bool was = surf_detail::setSimd(false);
        const Detection base = run(img, p);
        surf_detail::setSimd(true);
        const Detection simd = run(img, p);
        surf_detail::setSimd(was);
        ASSERT_GT(base.kps.size(), 100u);
        EXPECT_TRUE(sameBits(base, simd)) << "upright = " << upright;
    }
}

// DEKF_SIMD=0 (core::simdAllowed) starts SURF on its baseline kernels, as on a CPU without AVX2
// (in a fresh process: the choice is made once).
TEST(Surf, DekfSimdZeroStartsOnTheBaselineKernels)
{
    if (!surf_detail::simdAvailable()) GTEST_SKIP() << "this CPU has no AVX2: one kernel only";
    GTEST_FLAG_SET(death_test_style, "threadsafe");
    ASSERT_EQ(::setenv("DEKF_SIMD", "0", 1), 0);
    // setSimd returns the choice in effect before it.
    EXPECT_EXIT(std::exit(surf_detail::setSimd(true) ? 1 : 0), ::testing::ExitedWithCode(0), "");
    ASSERT_EQ(::unsetenv("DEKF_SIMD"), 0);
    EXPECT_EXIT(std::exit(surf_detail::setSimd(true) ? 1 : 0), ::testing::ExitedWithCode(1), "");
}

TEST(Surf, OwnAtan2GivesTheBitsOfFastAtan2)
{
    // The orientation bins are the integer parts of these angles: any difference from
    // cv::fastAtan2 moves some keypoints' orientations (and so their descriptors) from what they
    // were. Haar responses are integers: test those, from small to large, and the axes.
    std::mt19937 rng(7);
    int checked = 0;
    for (const int range : {4, 300, 40000, 5000000})
    {
        std::uniform_int_distribution<int> d(-range, range);
        for (int i = 0; i < 200000; ++i)
        {
            const auto x = static_cast<float>(d(rng)), y = static_cast<float>(d(rng));
            if (x == 0.0f && y == 0.0f) continue;
            ASSERT_EQ(surf_detail::fastAtan2Degrees(y, x), cv::fastAtan2(y, x))
                << "x = " << x << ", y = " << y;
            ++checked;
        }
    }
    EXPECT_GT(checked, 790000);
}

TEST(Surf, SamplePositionsRoundHalvesAwayFromZeroAsLround)
{
    // The sample grid rounds as std::lround (the reference the Oxford figures were taken with);
    // exact halves are where it differs from cvRound's halves to even.
    for (const float v : {0.5f, 1.5f, 2.5f, -0.5f, -1.5f, -2.5f, 0.49999997f, -0.49999997f, 0.0f,
                          -0.0f, 7.0f, 639.5f, 1e7f + 1.0f, -1e7f - 1.0f, 123.25f, -3.75f})
        EXPECT_EQ(surf_detail::roundHalfAwayFromZero(v), std::lround(v)) << "v = " << v;
    std::mt19937 rng(3);
    std::uniform_real_distribution<float> d(-2000.0f, 2000.0f);
    for (int i = 0; i < 100000; ++i)
    {
        const float v = d(rng);
        ASSERT_EQ(surf_detail::roundHalfAwayFromZero(v), std::lround(v)) << "v = " << v;
    }
}

// --- parameters ------------------------------------------------------------------------------

TEST(SurfParams, LoadsEveryKeyAndRejectsBadValuesNamingThem)
{
    const auto cfg = core::Config::fromText(
        "[surf]\nhessian_threshold = 321\noctaves = 3\nlayers = 3\nextended = true\n"
        "upright = true\nmax_keypoints = 50\nspread_grid = 4\ninitial_step = 2\n"
        "first_subsampled_octave = 2\ninterpolation_moves = 2\n",
        "test.ini");
    const SurfParams p = SurfParams::load(cfg);
    EXPECT_EQ(p.hessian_threshold, 321);
    EXPECT_EQ(p.octaves, 3);
    EXPECT_EQ(p.layers, 3);
    EXPECT_TRUE(p.extended);
    EXPECT_TRUE(p.upright);
    EXPECT_EQ(p.max_keypoints, 50);
    EXPECT_EQ(p.spread_grid, 4);
    EXPECT_EQ(p.initial_step, 2);
    EXPECT_EQ(p.first_subsampled_octave, 2);
    EXPECT_EQ(p.interpolation_moves, 2);
    EXPECT_NO_THROW(cfg.checkAllUsed());

    for (const std::string bad :
         {"octaves = 0", "layers = 12", "hessian_threshold = -1", "max_keypoints = -5",
          "initial_step = 3", "interpolation_moves = 5"})
    {
        const auto c = core::Config::fromText("[surf]\n" + bad + "\n", "bad.ini");
        try
        {
            (void)SurfParams::load(c);
            FAIL() << "accepted " << bad;
        }
        catch (const core::ConfigError& e)
        {
            const std::string key = bad.substr(0, bad.find(' '));
            const std::string value = bad.substr(bad.find('=') + 2);
            const std::string msg = e.what();
            EXPECT_NE(msg.find("surf"), std::string::npos) << msg;
            EXPECT_NE(msg.find(key), std::string::npos) << msg;
            EXPECT_NE(msg.find(value), std::string::npos) << msg;
        }
    }
    SurfParams direct;
    direct.octaves = 0;
    EXPECT_THROW(Surf{direct}, std::invalid_argument);
}

}  // namespace dekf::frontend
