#pragma once
/// \file Detectors.h
/// The feature detector plugins of the frontend: our `surf` and OpenCV's `orb`, `akaze`,
/// `sift`, `brisk`, `kaze` behind one interface, created by name from the INI.
///
/// INI layout:
///     [features]
///     detector = surf        ; one of detectorRegistry().names()
///     [surf]                 ; the parameters of each detector, in a section named after it
///     hessian_threshold = 400
///
/// A detector library registers each implementation with a static core::Registrar, so an
/// external plugin adds a detector by linking a Registrar of its own.

#include <dekf/core/Registry.h>

#include <opencv2/core.hpp>
#include <opencv2/features2d.hpp>

#include <memory>
#include <string>
#include <vector>

namespace dekf::core
{
class Config;
}

namespace dekf::frontend
{
/// One feature detector + descriptor extractor.
class FeatureDetector
{
   public:
    virtual ~FeatureDetector() = default;

    /// Registered name (`surf`, `orb`, ...).
    virtual std::string name() const = 0;
    /// Reads and validates the detector's keys from `section` (absent keys keep defaults).
    virtual void configure(const core::Config& cfg, const std::string& section) = 0;
    /// The configured OpenCV object (detect, compute, matchers, drawing work on it).
    virtual cv::Ptr<cv::Feature2D> feature2d() const = 0;

    /// Detects keypoints and describes them in one call.
    void detectAndCompute(const cv::Mat& image, std::vector<cv::KeyPoint>& keypoints,
                          cv::Mat& descriptors) const;
    /// cv::NORM_L2 for float descriptors, cv::NORM_HAMMING for binary ones.
    int defaultNorm() const { return feature2d()->defaultNorm(); }
};

/// The registry every detector registers with.
core::Registry<FeatureDetector>& detectorRegistry();

/// Creates detector `name`, configured from section `name` of `cfg` (if present).
std::unique_ptr<FeatureDetector> createDetector(const std::string& name, const core::Config& cfg);

/// Creates the detector named by `section.detector` (default `surf`).
std::unique_ptr<FeatureDetector> createDetectorFromConfig(const core::Config& cfg,
                                                          const std::string& section = "features");

/// Configures every registered detector that has a section in `cfg`, so that a bad key of a
/// detector that is not in use is still reported (and the section counts as read).
void validateDetectorSections(const core::Config& cfg);

}  // namespace dekf::frontend
