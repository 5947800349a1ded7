/// \file Evaluation.cpp
/// Repeatability and matching score under a homography (Mikolajczyk et al. 2005).

#include "dekf/frontend/features/Evaluation.h"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <limits>
#include <stdexcept>
#include <tuple>

namespace dekf::frontend
{
namespace
{
/// A region mapped into the other image: centre, and "covariance" Sigma = r^2 J J^T, so that
/// the region is { y : (y - c)^T Sigma^-1 (y - c) <= 1 }.
struct MappedRegion
{
    cv::Point2d c;
    double sxx = 0, sxy = 0, syy = 0;
    double sqrt_det = 0;  ///< area / pi
    double max_axis = 0;  ///< largest semi-axis
};

MappedRegion mapRegion(const cv::Point2f& p, float r, const cv::Matx33d& H)
{
    const double x = p.x, y = p.y;
    const double w = H(2, 0) * x + H(2, 1) * y + H(2, 2);
    const double u = (H(0, 0) * x + H(0, 1) * y + H(0, 2)) / w;
    const double v = (H(1, 0) * x + H(1, 1) * y + H(1, 2)) / w;
    // Jacobian of the projective map at p.
    const double j00 = (H(0, 0) - u * H(2, 0)) / w, j01 = (H(0, 1) - u * H(2, 1)) / w;
    const double j10 = (H(1, 0) - v * H(2, 0)) / w, j11 = (H(1, 1) - v * H(2, 1)) / w;
    const double r2 = static_cast<double>(r) * r;
    MappedRegion m;
    m.c = {u, v};
    m.sxx = r2 * (j00 * j00 + j01 * j01);
    m.sxy = r2 * (j00 * j10 + j01 * j11);
    m.syy = r2 * (j10 * j10 + j11 * j11);
    m.sqrt_det = std::sqrt(std::max(0.0, m.sxx * m.syy - m.sxy * m.sxy));
    const double tr = 0.5 * (m.sxx + m.syy);
    const double disc = std::sqrt(std::max(0.0, tr * tr - (m.sxx * m.syy - m.sxy * m.sxy)));
    m.max_axis = std::sqrt(tr + disc);
    return m;
}

bool insideImage(const MappedRegion& m, cv::Size size)
{
    const double ex = std::sqrt(m.sxx), ey = std::sqrt(m.syy);
    return m.c.x - ex >= 0 && m.c.y - ey >= 0 && m.c.x + ex <= size.width - 1 &&
           m.c.y + ey <= size.height - 1 && std::isfinite(m.c.x) && std::isfinite(m.c.y);
}

/// Overlap error between the circle (c1, r1) and the mapped region m, both scaled about their
/// centres by R / r1. `max_error` allows an early exit (returns 1 when surely above it).
double overlapErrorMapped(const cv::Point2f& c1, float r1, const MappedRegion& m, double R,
                          double max_error)
{
    if (!(r1 > 0) || !(m.sqrt_det > 0)) return 1.0;
    const double s = R / r1;
    const double s2 = s * s;
    const double area_a = CV_PI * R * R;
    const double area_b = CV_PI * s2 * m.sqrt_det;
    const double min_ratio = 1.0 - max_error;
    if (std::min(area_a, area_b) / std::max(area_a, area_b) < min_ratio) return 1.0;
    const double dx = m.c.x - c1.x, dy = m.c.y - c1.y;
    const double reach = R + s * m.max_axis;
    if (dx * dx + dy * dy >= reach * reach) return 1.0;
    // Scaled region B: Sigma' = s^2 Sigma; its inverse for the membership test.
    const double bxx = s2 * m.sxx, bxy = s2 * m.sxy, byy = s2 * m.syy;
    const double det = bxx * byy - bxy * bxy;
    const double ixx = byy / det, ixy = -bxy / det, iyy = bxx / det;
    const double ebx = std::sqrt(bxx), eby = std::sqrt(byy);
    // Grid of 1 px over the intersection of the two bounding boxes, relative to c1.
    const double x0 = std::max(-R, dx - ebx), x1 = std::min(R, dx + ebx);
    const double y0 = std::max(-R, dy - eby), y1 = std::min(R, dy + eby);
    if (x0 >= x1 || y0 >= y1) return 1.0;
    const double R2 = R * R;
    long count = 0;
    for (double y = std::floor(y0) + 0.5; y < y1; y += 1.0)
    {
        const double qy = y - dy;
        for (double x = std::floor(x0) + 0.5; x < x1; x += 1.0)
        {
            if (x * x + y * y > R2) continue;
            const double qx = x - dx;
            if (ixx * qx * qx + 2 * ixy * qx * qy + iyy * qy * qy <= 1.0) ++count;
        }
    }
    const double inter = static_cast<double>(count);
    const double uni = area_a + area_b - inter;
    if (!(uni > 0)) return 1.0;
    return std::clamp(1.0 - inter / uni, 0.0, 1.0);
}

cv::Matx33d inverse(const cv::Matx33d& H)
{
    bool ok = true;
    cv::Matx33d Hi = H.inv(cv::DECOMP_LU, &ok);
    if (!ok) throw std::invalid_argument("evaluateHomography: the homography is singular");
    return Hi * (1.0 / Hi(2, 2));
}
}  // namespace

cv::Matx33d readHomography(const std::string& path)
{
    std::ifstream f(path);
    if (!f) throw std::runtime_error(path + ": cannot open the homography file");
    cv::Matx33d H;
    for (int i = 0; i < 9; ++i)
    {
        if (!(f >> H.val[i]))
            throw std::runtime_error(path +
                                     ": expected 9 numbers (3x3 homography, row major), read " +
                                     std::to_string(i));
    }
    if (!(std::abs(H(2, 2)) > 1e-12) || !std::isfinite(H(2, 2)))
        throw std::runtime_error(path + ": H(3,3) is zero, cannot normalise");
    return H * (1.0 / H(2, 2));
}

double overlapError(const cv::Point2f& c1, float r1, const cv::Point2f& c2, float r2,
                    const cv::Matx33d& H, double normalised_radius_px)
{
    const MappedRegion m = mapRegion(c2, r2, inverse(H));
    return overlapErrorMapped(c1, r1, m, normalised_radius_px, 1.0);
}

HomographyScores evaluateHomography(const std::vector<cv::KeyPoint>& kp1, const cv::Mat& desc1,
                                    cv::Size size1, const std::vector<cv::KeyPoint>& kp2,
                                    const cv::Mat& desc2, cv::Size size2, const cv::Matx33d& H,
                                    int norm, const HomographyEvalParams& params)
{
    if (desc1.rows != static_cast<int>(kp1.size()) || desc2.rows != static_cast<int>(kp2.size()))
        throw std::invalid_argument("evaluateHomography: descriptor rows != keypoints");
    const cv::Matx33d Hi = inverse(H);
    const double R = params.normalised_radius_px;
    const double emax = params.max_overlap_error;

    // Common region: regions mapped into the other image lie inside it.
    std::vector<int> idx1, idx2;
    std::vector<MappedRegion> back2;  // regions of image 2 mapped into image 1
    for (int i = 0; i < static_cast<int>(kp1.size()); ++i)
        if (insideImage(mapRegion(kp1[i].pt, kp1[i].size / 2, H), size2)) idx1.push_back(i);
    for (int j = 0; j < static_cast<int>(kp2.size()); ++j)
    {
        const MappedRegion m = mapRegion(kp2[j].pt, kp2[j].size / 2, Hi);
        if (insideImage(m, size1))
        {
            idx2.push_back(j);
            back2.push_back(m);
        }
    }
    HomographyScores sc;
    sc.common1 = static_cast<int>(idx1.size());
    sc.common2 = static_cast<int>(idx2.size());
    const size_t n1 = idx1.size(), n2 = idx2.size();
    const double denom = static_cast<double>(std::min(n1, n2));
    if (n1 == 0 || n2 == 0) return sc;

    auto error = [&](size_t a, size_t b)
    {
        const cv::KeyPoint& k = kp1[static_cast<size_t>(idx1[a])];
        return overlapErrorMapped(k.pt, k.size / 2, back2[b], R, emax);
    };

    // Repeatability: greedy one-to-one assignment on the overlap error.
    std::vector<std::tuple<double, size_t, size_t>> cand;
    for (size_t a = 0; a < n1; ++a)
        for (size_t b = 0; b < n2; ++b)
        {
            const double e = error(a, b);
            if (e < emax) cand.emplace_back(e, a, b);
        }
    std::sort(cand.begin(), cand.end());
    {
        std::vector<char> used1(n1, 0), used2(n2, 0);
        for (const auto& [e, a, b] : cand)
        {
            if (used1[a] || used2[b]) continue;
            used1[a] = used2[b] = 1;
            ++sc.correspondences;
        }
    }
    sc.repeatability = sc.correspondences / denom;

    // Descriptor matching among the common-region keypoints.
    if (desc1.empty() || desc2.empty()) return sc;
    cv::Mat d1(static_cast<int>(n1), desc1.cols, desc1.type());
    cv::Mat d2(static_cast<int>(n2), desc2.cols, desc2.type());
    for (size_t a = 0; a < n1; ++a) desc1.row(idx1[a]).copyTo(d1.row(static_cast<int>(a)));
    for (size_t b = 0; b < n2; ++b) desc2.row(idx2[b]).copyTo(d2.row(static_cast<int>(b)));
    cv::Mat dist;
    const int dtype = norm == cv::NORM_HAMMING || norm == cv::NORM_HAMMING2 ? CV_32S : CV_32F;
    cv::batchDistance(d1, d2, dist, dtype, cv::noArray(), norm);
    if (dtype != CV_32F) dist.convertTo(dist, CV_32F);

    // Greedy one-to-one nearest neighbours (smallest distance first).
    std::vector<std::tuple<float, uint32_t, uint32_t>> pairs;
    pairs.reserve(n1 * n2);
    for (size_t a = 0; a < n1; ++a)
    {
        const float* row = dist.ptr<float>(static_cast<int>(a));
        for (size_t b = 0; b < n2; ++b)
            pairs.emplace_back(row[b], static_cast<uint32_t>(a), static_cast<uint32_t>(b));
    }
    std::sort(pairs.begin(), pairs.end());
    std::vector<char> used1(n1, 0), used2(n2, 0);
    size_t matched = 0;
    for (const auto& [d, a, b] : pairs)
    {
        if (used1[a] || used2[b]) continue;
        used1[a] = used2[b] = 1;
        if (error(a, b) < emax) ++sc.correct_matches;
        if (++matched == std::min(n1, n2)) break;
    }
    sc.matching_score = sc.correct_matches / denom;

    // Mutual nearest neighbours for the precision.
    std::vector<int> best2(n2, -1);
    std::vector<float> best2d(n2, std::numeric_limits<float>::infinity());
    std::vector<int> best1(n1, -1);
    for (size_t a = 0; a < n1; ++a)
    {
        const float* row = dist.ptr<float>(static_cast<int>(a));
        float bd = std::numeric_limits<float>::infinity();
        for (size_t b = 0; b < n2; ++b)
        {
            if (row[b] < bd)
            {
                bd = row[b];
                best1[a] = static_cast<int>(b);
            }
            if (row[b] < best2d[b])
            {
                best2d[b] = row[b];
                best2[b] = static_cast<int>(a);
            }
        }
    }
    for (size_t a = 0; a < n1; ++a)
    {
        const int b = best1[a];
        if (b < 0 || best2[static_cast<size_t>(b)] != static_cast<int>(a)) continue;
        ++sc.mutual_matches;
        if (error(a, static_cast<size_t>(b)) < emax) ++sc.mutual_correct;
    }
    sc.precision =
        sc.mutual_matches > 0 ? static_cast<double>(sc.mutual_correct) / sc.mutual_matches : 0.0;
    return sc;
}

}  // namespace dekf::frontend
