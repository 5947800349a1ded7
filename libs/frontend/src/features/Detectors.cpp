/// \file Detectors.cpp
/// Registration of `surf` (ours) and OpenCV's ORB, AKAZE, SIFT, BRISK, KAZE.

#include "dekf/frontend/features/Detectors.h"

#include "dekf/frontend/features/Surf.h"

#include <dekf/core/Config.h>

namespace dekf::frontend
{
void FeatureDetector::detectAndCompute(const cv::Mat& image, std::vector<cv::KeyPoint>& keypoints,
                                       cv::Mat& descriptors) const
{
    feature2d()->detectAndCompute(image, cv::noArray(), keypoints, descriptors);
}

core::Registry<FeatureDetector>& detectorRegistry()
{
    static core::Registry<FeatureDetector> registry("feature detector");
    return registry;
}

std::unique_ptr<FeatureDetector> createDetector(const std::string& name, const core::Config& cfg)
{
    auto d = detectorRegistry().create(name, cfg.origin() + ": [features] detector");
    d->configure(cfg, name);
    return d;
}

std::unique_ptr<FeatureDetector> createDetectorFromConfig(const core::Config& cfg,
                                                          const std::string& section)
{
    const std::string name = cfg.getString(section, "detector", "surf");
    auto d = detectorRegistry().create(name, cfg.origin() + ": [" + section + "] detector");
    d->configure(cfg, name);
    return d;
}

void validateDetectorSections(const core::Config& cfg)
{
    for (const auto& name : detectorRegistry().names())
        if (cfg.hasSection(name)) detectorRegistry().create(name, name)->configure(cfg, name);
}

namespace
{
class SurfDetector : public FeatureDetector
{
   public:
    std::string name() const override { return "surf"; }
    void configure(const core::Config& cfg, const std::string& section) override
    {
        surf_ = Surf::create(SurfParams::load(cfg, section));
    }
    cv::Ptr<cv::Feature2D> feature2d() const override { return surf_; }

   private:
    cv::Ptr<Surf> surf_ = Surf::create();
};

class OrbDetector : public FeatureDetector
{
   public:
    std::string name() const override { return "orb"; }
    void configure(const core::Config& cfg, const std::string& s) override
    {
        int max_keypoints = 1000, levels = 8, edge_threshold_px = 31, fast_threshold = 20;
        double scale_factor = 1.2;
        cfg.read(s, "max_keypoints", max_keypoints);
        cfg.read(s, "scale_factor", scale_factor);
        cfg.read(s, "levels", levels);
        cfg.read(s, "edge_threshold_px", edge_threshold_px);
        cfg.read(s, "fast_threshold", fast_threshold);
        core::checkPositive(cfg, s, "max_keypoints", max_keypoints);
        core::checkRange(cfg, s, "scale_factor", scale_factor, 1.01, 4.0);
        core::checkRange(cfg, s, "levels", levels, 1, 32);
        core::checkRange(cfg, s, "edge_threshold_px", edge_threshold_px, 1, 200);
        core::checkRange(cfg, s, "fast_threshold", fast_threshold, 1, 255);
        orb_ = cv::ORB::create(max_keypoints, static_cast<float>(scale_factor), levels,
                               edge_threshold_px, 0, 2, cv::ORB::HARRIS_SCORE, edge_threshold_px,
                               fast_threshold);
    }
    cv::Ptr<cv::Feature2D> feature2d() const override { return orb_; }

   private:
    cv::Ptr<cv::Feature2D> orb_ = cv::ORB::create();
};

class SiftDetector : public FeatureDetector
{
   public:
    std::string name() const override { return "sift"; }
    void configure(const core::Config& cfg, const std::string& s) override
    {
        int max_keypoints = 0, octave_layers = 3;
        double contrast_threshold = 0.04, edge_threshold = 10, sigma = 1.6;
        cfg.read(s, "max_keypoints", max_keypoints);
        cfg.read(s, "octave_layers", octave_layers);
        cfg.read(s, "contrast_threshold", contrast_threshold);
        cfg.read(s, "edge_threshold", edge_threshold);
        cfg.read(s, "sigma", sigma);
        core::checkNonNegative(cfg, s, "max_keypoints", max_keypoints);
        core::checkRange(cfg, s, "octave_layers", octave_layers, 1, 10);
        core::checkPositive(cfg, s, "contrast_threshold", contrast_threshold);
        core::checkPositive(cfg, s, "edge_threshold", edge_threshold);
        core::checkPositive(cfg, s, "sigma", sigma);
        sift_ = cv::SIFT::create(max_keypoints, octave_layers, contrast_threshold, edge_threshold,
                                 sigma);
    }
    cv::Ptr<cv::Feature2D> feature2d() const override { return sift_; }

   private:
    cv::Ptr<cv::Feature2D> sift_ = cv::SIFT::create();
};

class AkazeDetector : public FeatureDetector
{
   public:
    std::string name() const override { return "akaze"; }
    void configure(const core::Config& cfg, const std::string& s) override
    {
        double threshold = 0.001;
        int octaves = 4, octave_layers = 4;
        cfg.read(s, "threshold", threshold);
        cfg.read(s, "octaves", octaves);
        cfg.read(s, "octave_layers", octave_layers);
        core::checkPositive(cfg, s, "threshold", threshold);
        core::checkRange(cfg, s, "octaves", octaves, 1, 10);
        core::checkRange(cfg, s, "octave_layers", octave_layers, 1, 10);
        akaze_ = cv::AKAZE::create(cv::AKAZE::DESCRIPTOR_MLDB, 0, 3, static_cast<float>(threshold),
                                   octaves, octave_layers);
    }
    cv::Ptr<cv::Feature2D> feature2d() const override { return akaze_; }

   private:
    cv::Ptr<cv::Feature2D> akaze_ = cv::AKAZE::create();
};

class KazeDetector : public FeatureDetector
{
   public:
    std::string name() const override { return "kaze"; }
    void configure(const core::Config& cfg, const std::string& s) override
    {
        double threshold = 0.001;
        int octaves = 4, octave_layers = 4;
        bool extended = false, upright = false;
        cfg.read(s, "threshold", threshold);
        cfg.read(s, "octaves", octaves);
        cfg.read(s, "octave_layers", octave_layers);
        cfg.read(s, "extended", extended);
        cfg.read(s, "upright", upright);
        core::checkPositive(cfg, s, "threshold", threshold);
        core::checkRange(cfg, s, "octaves", octaves, 1, 10);
        core::checkRange(cfg, s, "octave_layers", octave_layers, 1, 10);
        kaze_ = cv::KAZE::create(extended, upright, static_cast<float>(threshold), octaves,
                                 octave_layers);
    }
    cv::Ptr<cv::Feature2D> feature2d() const override { return kaze_; }

   private:
    cv::Ptr<cv::Feature2D> kaze_ = cv::KAZE::create();
};

class BriskDetector : public FeatureDetector
{
   public:
    std::string name() const override { return "brisk"; }
    void configure(const core::Config& cfg, const std::string& s) override
    {
        int threshold = 30, octaves = 3;
        double pattern_scale = 1.0;
        cfg.read(s, "threshold", threshold);
        cfg.read(s, "octaves", octaves);
        cfg.read(s, "pattern_scale", pattern_scale);
        core::checkRange(cfg, s, "threshold", threshold, 1, 255);
        core::checkRange(cfg, s, "octaves", octaves, 0, 10);
        core::checkPositive(cfg, s, "pattern_scale", pattern_scale);
        brisk_ = cv::BRISK::create(threshold, octaves, static_cast<float>(pattern_scale));
    }
    cv::Ptr<cv::Feature2D> feature2d() const override { return brisk_; }

   private:
    cv::Ptr<cv::Feature2D> brisk_ = cv::BRISK::create();
};

template <class T>
core::Registry<FeatureDetector>::Factory factory()
{
    return [] { return std::make_unique<T>(); };
}

const core::Registrar<FeatureDetector> kSurf(detectorRegistry(), "surf", factory<SurfDetector>());
const core::Registrar<FeatureDetector> kOrb(detectorRegistry(), "orb", factory<OrbDetector>());
const core::Registrar<FeatureDetector> kSift(detectorRegistry(), "sift", factory<SiftDetector>());
const core::Registrar<FeatureDetector> kAkaze(detectorRegistry(), "akaze",
                                              factory<AkazeDetector>());
const core::Registrar<FeatureDetector> kKaze(detectorRegistry(), "kaze", factory<KazeDetector>());
const core::Registrar<FeatureDetector> kBrisk(detectorRegistry(), "brisk",
                                              factory<BriskDetector>());
}  // namespace

}  // namespace dekf::frontend
