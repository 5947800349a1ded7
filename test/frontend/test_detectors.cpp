/// \file test_detectors.cpp
/// Issue 3: the detector registry (surf + OpenCV's) and the shipped feature INIs.

#include "TestImages.h"

#include <dekf/core/Config.h>
#include <dekf/frontend/features/Depth.h>
#include <dekf/frontend/features/Detectors.h>
#include <dekf/frontend/features/Evaluation.h>
#include <dekf/frontend/features/Surf.h>

#include <gtest/gtest.h>

#include <algorithm>

namespace dekf::frontend
{
TEST(FeatureDetectorRegistry, HoldsSurfAndTheOpenCvDetectors)
{
    const auto names = detectorRegistry().names();
    for (const char* n : {"surf", "orb", "akaze", "sift", "brisk", "kaze"})
        EXPECT_NE(std::find(names.begin(), names.end(), n), names.end()) << n;
}

TEST(FeatureDetectorRegistry, EveryDetectorFindsAndDescribesFeatures)
{
    const cv::Mat img = test::texturedImage();
    const auto cfg = core::Config::fromText("", "<empty>");
    for (const auto& name : detectorRegistry().names())
    {
        const auto det = createDetector(name, cfg);
        EXPECT_EQ(det->name(), name);
        std::vector<cv::KeyPoint> kps;
        cv::Mat desc;
        det->detectAndCompute(img, kps, desc);
        EXPECT_GT(kps.size(), 50u) << name;
        EXPECT_EQ(desc.rows, static_cast<int>(kps.size())) << name;
        const int norm = det->defaultNorm();
        EXPECT_TRUE(norm == cv::NORM_L2 || norm == cv::NORM_HAMMING) << name;
        // Same interface, same evaluation: identity must give near-perfect scores (on the
        // first 300 keypoints, to keep the O(n^2) evaluation short).
        const size_t n = std::min<size_t>(kps.size(), 300);
        const std::vector<cv::KeyPoint> sub(kps.begin(), kps.begin() + static_cast<long>(n));
        const cv::Mat dsub = desc.rowRange(0, static_cast<int>(n));
        const auto s = evaluateHomography(sub, dsub, img.size(), sub, dsub, img.size(),
                                          cv::Matx33d::eye(), norm);
        EXPECT_GT(s.repeatability, 0.95) << name;
    }
}

TEST(FeatureDetectorRegistry, SelectedByNameInTheIniWithItsParameters)
{
    const auto cfg = core::Config::fromText(
        "[features]\ndetector = orb\n[orb]\nmax_keypoints = 123\n", "sel.ini");
    const auto det = createDetectorFromConfig(cfg);
    EXPECT_EQ(det->name(), "orb");
    std::vector<cv::KeyPoint> kps;
    cv::Mat desc;
    det->detectAndCompute(test::texturedImage(), kps, desc);
    EXPECT_LE(kps.size(), 123u);
    EXPECT_GT(kps.size(), 100u);
    EXPECT_NO_THROW(cfg.checkAllUsed());
}

TEST(FeatureDetectorRegistry, UnknownNameListsTheRegisteredOnes)
{
    const auto cfg = core::Config::fromText("[features]\ndetector = surff\n", "typo.ini");
    try
    {
        (void)createDetectorFromConfig(cfg);
        FAIL() << "no error for an unknown detector";
    }
    catch (const core::RegistryError& e)
    {
        const std::string msg = e.what();
        EXPECT_NE(msg.find("typo.ini"), std::string::npos) << msg;
        EXPECT_NE(msg.find("[features] detector"), std::string::npos) << msg;
        EXPECT_NE(msg.find("'surff'"), std::string::npos) << msg;
        for (const char* n : {"surf", "orb", "akaze", "sift", "brisk", "kaze"})
            EXPECT_NE(msg.find(n), std::string::npos) << msg;
    }
}

TEST(FeatureDetectorRegistry, BadDetectorKeysAreReportedWithSectionAndValue)
{
    const auto cfg = core::Config::fromText("[sift]\ncontrast_threshold = -0.1\n", "b.ini");
    try
    {
        validateDetectorSections(cfg);
        FAIL() << "negative contrast threshold accepted";
    }
    catch (const core::ConfigError& e)
    {
        const std::string msg = e.what();
        EXPECT_NE(msg.find("sift"), std::string::npos) << msg;
        EXPECT_NE(msg.find("contrast_threshold"), std::string::npos) << msg;
        EXPECT_NE(msg.find("-0.1"), std::string::npos) << msg;
    }
    const auto unknown = core::Config::fromText("[orb]\nnfeatures = 10\n", "u.ini");
    validateDetectorSections(unknown);
    EXPECT_THROW(unknown.checkAllUsed(), core::ConfigError);
}

/// Every shipped features INI loads with all its keys read (style: no dead keys).
TEST(FeatureShippedConfig, FeaturesIniLoadsCompletely)
{
    const auto cfg = core::Config::fromFile(std::string(DEKF_SOURCE_DIR) + "/config/features.ini");
    const auto det = createDetectorFromConfig(cfg);
    EXPECT_EQ(det->name(), "surf");
    validateDetectorSections(cfg);
    const DepthParams dp = DepthParams::load(cfg);
    EXPECT_DOUBLE_EQ(dp.min_depth_m, 0.5);
    EXPECT_DOUBLE_EQ(dp.max_depth_m, 2.5);
    (void)SelectionParams::load(cfg);
    EXPECT_NO_THROW(cfg.checkAllUsed());
}

TEST(FeatureShippedConfig, OxfordIniLoadsCompletely)
{
    const auto cfg =
        core::Config::fromFile(std::string(DEKF_SOURCE_DIR) + "/config/features_oxford.ini");
    validateDetectorSections(cfg);
    HomographyEvalParams ep;
    DEKF_LOAD(cfg, "evaluation", ep, max_overlap_error);
    DEKF_LOAD(cfg, "evaluation", ep, normalised_radius_px);
    EXPECT_DOUBLE_EQ(ep.max_overlap_error, 0.4);
    EXPECT_NO_THROW(cfg.checkAllUsed());
}

TEST(FeatureEvaluation, OverlapErrorOfKnownCircles)
{
    const cv::Matx33d I = cv::Matx33d::eye();
    EXPECT_NEAR(overlapError({50, 50}, 5, {50, 50}, 5, I), 0.0, 0.02);
    // Same centre, radius ratio k: error = 1 - 1/k^2 (after normalisation too).
    EXPECT_NEAR(overlapError({50, 50}, 5, {50, 50}, 6, I), 1 - 25.0 / 36.0, 0.02);
    // Offset d between two 30 px circles: lens area formula.
    const double R = 30, d = 10;
    const double lens = 2 * R * R * std::acos(d / (2 * R)) - 0.5 * d * std::sqrt(4 * R * R - d * d);
    const double expected = 1 - lens / (2 * CV_PI * R * R - lens);
    // A 5 px region is scaled to 30 px about its centre; the 10 px offset is kept.
    EXPECT_NEAR(overlapError({50, 50}, 5, {60, 50}, 5, I), expected, 0.02);
    EXPECT_DOUBLE_EQ(overlapError({50, 50}, 5, {150, 50}, 5, I), 1.0);
    // Under a zoom by 2 a circle of radius 10 maps exactly onto radius 20.
    const cv::Matx33d Z(2, 0, 0, 0, 2, 0, 0, 0, 1);
    EXPECT_NEAR(overlapError({40, 30}, 10, {80, 60}, 20, Z), 0.0, 0.02);
}
/// Our repeatability agrees with OpenCV's own implementation of the Mikolajczyk protocol
/// (cv::evaluateFeatureDetector) on the same keypoints.
TEST(FeatureEvaluation, RepeatabilityAgreesWithOpenCvsEvaluateFeatureDetector)
{
    const cv::Mat img1 = test::texturedImage();
    for (const double deg : {15.0, 40.0})
    {
        const cv::Matx33d H = test::rotationAboutCentre(img1.size(), deg);
        const cv::Mat img2 = test::warp(img1, H, img1.size());
        SurfParams p;
        p.hessian_threshold = 300;
        auto surf = Surf::create(p);
        std::vector<cv::KeyPoint> k1, k2;
        cv::Mat d1, d2;
        surf->detectAndCompute(img1, cv::noArray(), k1, d1);
        surf->detectAndCompute(img2, cv::noArray(), k2, d2);
        const auto ours =
            evaluateHomography(k1, d1, img1.size(), k2, d2, img2.size(), H, cv::NORM_L2);
        float rep = 0;
        int corr = 0;
        std::vector<cv::KeyPoint> c1 = k1, c2 = k2;
        cv::evaluateFeatureDetector(img1, img2, cv::Mat(H), &c1, &c2, rep, corr);
        EXPECT_NEAR(ours.repeatability, rep, 0.03) << deg << " deg";
        EXPECT_NEAR(ours.correspondences, corr, 0.05 * corr) << deg << " deg";
    }
}
}  // namespace dekf::frontend
