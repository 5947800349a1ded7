#pragma once
/// \file Evaluation.h
/// Detector and descriptor evaluation on planar scenes related by a known homography, after
/// K. Mikolajczyk et al., "A Comparison of Affine Region Detectors", IJCV 65(1/2), 2005, and
/// K. Mikolajczyk, C. Schmid, "A Performance Evaluation of Local Descriptors", PAMI 27(10), 2005.
///
/// Protocol (docs/features.md):
///  - A keypoint is the circular region of radius size/2 around pt. The region of image 2 is
///    mapped into image 1 through the local affine approximation of H^-1 (and vice versa).
///  - Common region: keypoints whose mapped region lies entirely inside the other image.
///  - Overlap error of two regions = 1 - |A n B| / |A u B|, computed after scaling both regions
///    about their own centres so that the image-1 region has a radius of 30 px (the centre
///    offset is not scaled). Correspondence: overlap error below `max_overlap_error` (0.4).
///  - Repeatability = one-to-one correspondences (greedy, smallest error first) / min(n1, n2),
///    n1, n2 counted in the common region.
///  - Matching score = correct matches / min(n1, n2), where matches are one-to-one greedy
///    nearest neighbours in descriptor space (smallest distance first) and a match is correct
///    when its two regions correspond (overlap error below the threshold).
///  - Precision = correct / all among mutual nearest-neighbour matches.

#include <opencv2/core.hpp>

#include <string>
#include <vector>

namespace dekf::frontend
{
struct HomographyEvalParams
{
    /// Largest overlap error of two corresponding regions (0.4 = 40 %).
    double max_overlap_error = 0.4;
    /// Radius in pixels to which the image-1 region is scaled before measuring overlap.
    double normalised_radius_px = 30.0;
};

struct HomographyScores
{
    double repeatability = 0;      ///< 0..1
    double matching_score = 0;     ///< 0..1
    double precision = 0;          ///< 0..1 (0 when there is no match)
    int common1 = 0, common2 = 0;  ///< keypoints in the common region
    int correspondences = 0;       ///< one-to-one region correspondences
    int correct_matches = 0;       ///< correct greedy descriptor matches
    int mutual_matches = 0, mutual_correct = 0;
};

/// Reads a 3x3 ASCII homography (row major) and divides it by H(2,2); throws naming the file.
cv::Matx33d readHomography(const std::string& path);

/// Overlap error of region 1 (circle (c1, r1) of image 1) and region 2 (circle (c2, r2) of
/// image 2) under x2 ~ H x1, normalised as described above. Returns 1 for disjoint regions.
double overlapError(const cv::Point2f& c1, float r1, const cv::Point2f& c2, float r2,
                    const cv::Matx33d& H, double normalised_radius_px = 30.0);

/// Scores keypoints and descriptors of image 1 (size1) and image 2 (size2) under H (1 -> 2).
/// `norm` is cv::NORM_L2 or cv::NORM_HAMMING (the detector's defaultNorm()).
HomographyScores evaluateHomography(const std::vector<cv::KeyPoint>& kp1, const cv::Mat& desc1,
                                    cv::Size size1, const std::vector<cv::KeyPoint>& kp2,
                                    const cv::Mat& desc2, cv::Size size2, const cv::Matx33d& H,
                                    int norm, const HomographyEvalParams& params = {});

}  // namespace dekf::frontend
