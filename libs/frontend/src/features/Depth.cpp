/// \file Depth.cpp
/// Depth at keypoints, back-projection with covariance, distinct-feature selection.

#include "dekf/frontend/features/Depth.h"

#include <dekf/core/Config.h>

#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

namespace dekf::frontend
{
DepthParams DepthParams::load(const core::Config& cfg, const std::string& section)
{
    DepthParams p;
    p.smoothing = cfg.getChoice(section, "smoothing", p.smoothing, {"none", "median", "bilateral"});
    DEKF_LOAD(cfg, section, p, median_kernel_px);
    DEKF_LOAD(cfg, section, p, bilateral_diameter_px);
    DEKF_LOAD(cfg, section, p, bilateral_sigma_space_px);
    DEKF_LOAD(cfg, section, p, bilateral_sigma_depth_m);
    DEKF_LOAD(cfg, section, p, min_depth_m);
    DEKF_LOAD(cfg, section, p, max_depth_m);
    DEKF_LOAD(cfg, section, p, window_radius_px);
    DEKF_LOAD(cfg, section, p, min_valid_fraction);
    DEKF_LOAD(cfg, section, p, max_depth_spread_ratio);
    DEKF_LOAD(cfg, section, p, pixel_sigma_px);
    DEKF_LOAD(cfg, section, p, pixel_sigma_per_size);
    DEKF_LOAD(cfg, section, p, depth_sigma_coeff_per_m);
    p.validate(cfg, section);
    return p;
}

void DepthParams::validate(const core::Config& cfg, const std::string& s) const
{
    if (median_kernel_px != 3 && median_kernel_px != 5)
        cfg.fail(s, "median_kernel_px", "violates median_kernel_px in {3, 5}");
    core::checkRange(cfg, s, "bilateral_diameter_px", bilateral_diameter_px, 1, 15);
    core::checkPositive(cfg, s, "bilateral_sigma_space_px", bilateral_sigma_space_px);
    core::checkPositive(cfg, s, "bilateral_sigma_depth_m", bilateral_sigma_depth_m);
    core::checkPositive(cfg, s, "min_depth_m", min_depth_m);
    if (!(max_depth_m > min_depth_m))
        cfg.fail(s, "max_depth_m", "violates max_depth_m > min_depth_m");
    core::checkRange(cfg, s, "window_radius_px", window_radius_px, 0, 10);
    core::checkRange(cfg, s, "min_valid_fraction", min_valid_fraction, 0.0, 1.0);
    core::checkPositive(cfg, s, "max_depth_spread_ratio", max_depth_spread_ratio);
    core::checkPositive(cfg, s, "pixel_sigma_px", pixel_sigma_px);
    core::checkRange(cfg, s, "pixel_sigma_per_size", pixel_sigma_per_size, 0.0, 1.0);
    core::checkPositive(cfg, s, "depth_sigma_coeff_per_m", depth_sigma_coeff_per_m);
}

SelectionParams SelectionParams::load(const core::Config& cfg, const std::string& section)
{
    SelectionParams p;
    DEKF_LOAD(cfg, section, p, min_response);
    DEKF_LOAD(cfg, section, p, min_size_px);
    DEKF_LOAD(cfg, section, p, max_size_px);
    DEKF_LOAD(cfg, section, p, frame_ratio);
    DEKF_LOAD(cfg, section, p, landmark_ratio);
    DEKF_LOAD(cfg, section, p, max_match_distance);
    p.validate(cfg, section);
    return p;
}

void SelectionParams::validate(const core::Config& cfg, const std::string& s) const
{
    core::checkNonNegative(cfg, s, "min_response", min_response);
    core::checkNonNegative(cfg, s, "min_size_px", min_size_px);
    core::checkNonNegative(cfg, s, "max_size_px", max_size_px);
    if (max_size_px > 0 && max_size_px < min_size_px)
        cfg.fail(s, "max_size_px", "violates max_size_px = 0 or max_size_px >= min_size_px");
    core::checkRange(cfg, s, "frame_ratio", frame_ratio, 0.0, 1.0);
    core::checkRange(cfg, s, "landmark_ratio", landmark_ratio, 0.0, 1.0);
    core::checkPositive(cfg, s, "max_match_distance", max_match_distance);
}

CameraModel CameraModel::intensityCamera(const mrpt::obs::CObservation3DRangeScan& obs)
{
    CameraModel c;
    const auto& k = obs.cameraParamsIntensity;
    c.fx = k.fx();
    c.fy = k.fy();
    c.cx = k.cx();
    c.cy = k.cy();
    c.width = static_cast<int>(k.ncols);
    c.height = static_cast<int>(k.nrows);
    for (size_t i = 0; i < c.dist.size(); ++i) c.dist[i] = k.dist[i];
    c.T_robot_camera = obs.sensorPose + obs.relativePoseIntensityWRTDepth;
    return c;
}

bool CameraModel::hasDistortion() const
{
    for (double d : dist)
        if (d != 0.0) return true;
    return false;
}

Eigen::Vector2d CameraModel::undistortedNormalised(double u, double v) const
{
    std::vector<cv::Point2d> in{cv::Point2d(u, v)}, out;
    const cv::Matx33d K(fx, 0, cx, 0, fy, cy, 0, 0, 1);
    const cv::Vec<double, 5> D(dist[0], dist[1], dist[2], dist[3], dist[4]);
    // 20 iterations, not OpenCV's default 5: with TUM fr1's lens (k3 = 1.16) 5 leave 0.13 px of
    // reprojection error at the image corners, 20 leave 5e-9 px.
    cv::undistortPoints(
        in, out, K, D, cv::noArray(), cv::noArray(),
        cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 20, 1e-12));
    return {out[0].x, out[0].y};
}

cv::Mat smoothAndGate(const cv::Mat& depth_m, const DepthParams& p)
{
    CV_Assert(depth_m.type() == CV_32FC1);
    cv::Mat out;
    if (p.smoothing == "median")
        cv::medianBlur(depth_m, out, p.median_kernel_px);
    else if (p.smoothing == "bilateral")
        cv::bilateralFilter(depth_m, out, p.bilateral_diameter_px, p.bilateral_sigma_depth_m,
                            p.bilateral_sigma_space_px);
    else
        out = depth_m.clone();
    // Holes stay holes; the reliable range gates the rest.
    const auto lo = static_cast<float>(p.min_depth_m), hi = static_cast<float>(p.max_depth_m);
    for (int r = 0; r < out.rows; ++r)
    {
        const float* src = depth_m.ptr<float>(r);
        float* d = out.ptr<float>(r);
        for (int c = 0; c < out.cols; ++c)
            if (!(src[c] > 0) || !(d[c] >= lo && d[c] <= hi)) d[c] = 0.0f;
    }
    return out;
}

cv::Mat depthInIntensityFrame(const mrpt::obs::CObservation3DRangeScan& obs, const DepthParams& p)
{
    if (!obs.hasRangeImage || obs.rangeImage.rows() == 0)
        throw std::invalid_argument("depthInIntensityFrame: the observation has no range image");
    obs.load();
    const int rows = static_cast<int>(obs.rangeImage.rows());
    const int cols = static_cast<int>(obs.rangeImage.cols());
    const auto& kd = obs.cameraParams;
    const double fx = kd.fx(), fy = kd.fy(), cx = kd.cx(), cy = kd.cy();
    // Depth along the depth camera's forward axis, metres.
    cv::Mat raw(rows, cols, CV_32F);
    for (int r = 0; r < rows; ++r)
        for (int c = 0; c < cols; ++c)
        {
            double d = obs.rangeImage(r, c) * static_cast<double>(obs.rangeUnits);
            if (!obs.range_is_depth && d > 0)
            {
                const double ky = (cx - c) / fx, kz = (cy - r) / fy;
                d /= std::sqrt(1 + ky * ky + kz * kz);
            }
            raw.at<float>(r, c) = static_cast<float>(d);
        }
    const cv::Mat depth = smoothAndGate(raw, p);

    const CameraModel cam = CameraModel::intensityCamera(obs);
    int w = cam.width, h = cam.height;
    if (obs.hasIntensityImage && obs.intensityImage.getWidth() > 0)
    {
        w = static_cast<int>(obs.intensityImage.getWidth());
        h = static_cast<int>(obs.intensityImage.getHeight());
    }
    cv::Mat out(h, w, CV_32F, cv::Scalar(0));
    const auto& T = obs.relativePoseIntensityWRTDepth;  // T_depth_intensity
    for (int r = 0; r < rows; ++r)
        for (int c = 0; c < cols; ++c)
        {
            const double X = depth.at<float>(r, c);
            if (!(X > 0)) continue;
            // MRPT depth frame: X forward, Y left, Z up.
            const double Y = (cx - c) * X / fx, Z = (cy - r) * X / fy;
            double x = 0, y = 0, z = 0;
            T.inverseComposePoint(X, Y, Z, x, y, z);  // into the intensity optical frame
            if (!(z > 0)) continue;
            const int u = static_cast<int>(std::lround(cam.fx * x / z + cam.cx));
            const int v = static_cast<int>(std::lround(cam.fy * y / z + cam.cy));
            if (u < 0 || v < 0 || u >= w || v >= h) continue;
            float& o = out.at<float>(v, u);
            if (o == 0.0f || z < o) o = static_cast<float>(z);
        }
    return out;
}

std::optional<double> robustDepth(const cv::Mat& depth_m, const cv::Point2f& pt,
                                  const DepthParams& p)
{
    CV_Assert(depth_m.type() == CV_32FC1);
    const int u = static_cast<int>(std::lround(pt.x)), v = static_cast<int>(std::lround(pt.y));
    const int R = p.window_radius_px;
    std::vector<float> vals;
    vals.reserve(static_cast<size_t>((2 * R + 1) * (2 * R + 1)));
    for (int dv = -R; dv <= R; ++dv)
        for (int du = -R; du <= R; ++du)
        {
            const int x = u + du, y = v + dv;
            if (x < 0 || y < 0 || x >= depth_m.cols || y >= depth_m.rows) continue;
            const float d = depth_m.at<float>(y, x);
            if (d > 0) vals.push_back(d);
        }
    const double window = (2.0 * R + 1) * (2.0 * R + 1);
    if (vals.empty() || static_cast<double>(vals.size()) < p.min_valid_fraction * window)
        return std::nullopt;
    std::nth_element(vals.begin(), vals.begin() + static_cast<long>(vals.size() / 2), vals.end());
    const double med = vals[vals.size() / 2];
    const auto [mn, mx] = std::minmax_element(vals.begin(), vals.end());
    if (*mx - *mn > p.max_depth_spread_ratio * med) return std::nullopt;
    return med;
}

FeaturePoint backProject(const cv::Point2f& pt, double d, const CameraModel& cam,
                         const DepthParams& p, double size_px)
{
    FeaturePoint f;
    f.depth_m = d;
    double xn = (pt.x - cam.cx) / cam.fx, yn = (pt.y - cam.cy) / cam.fy;
    if (cam.hasDistortion())
    {
        const Eigen::Vector2d n = cam.undistortedNormalised(pt.x, pt.y);
        xn = n.x();
        yn = n.y();
    }
    f.p_camera = {xn * d, yn * d, d};
    // J = d p_camera / d (u, v, d), 3x3.
    Eigen::Matrix3d J;
    J << d / cam.fx, 0, xn,  //
        0, d / cam.fy, yn,   //
        0, 0, 1;
    const double sp = std::max(p.pixel_sigma_px, p.pixel_sigma_per_size * size_px);
    const double sp2 = sp * sp;
    const double sd = p.depth_sigma_coeff_per_m * d * d;
    const Eigen::Vector3d var(sp2, sp2, sd * sd);
    f.cov_camera = J * var.asDiagonal() * J.transpose();
    double gx = 0, gy = 0, gz = 0;
    cam.T_robot_camera.composePoint(f.p_camera.x(), f.p_camera.y(), f.p_camera.z(), gx, gy, gz);
    f.p_robot = {gx, gy, gz};
    const Eigen::Matrix3d R = cam.T_robot_camera.getRotationMatrix().asEigen();
    f.cov_robot = R * f.cov_camera * R.transpose();
    f.cov_robot = 0.5 * (f.cov_robot + f.cov_robot.transpose()).eval();
    return f;
}

namespace
{
/// Two smallest values of row i of `dist`, skipping column `skip` (-1 = none).
void twoSmallest(const cv::Mat& dist, int i, int skip, float& d1, float& d2, int& j1)
{
    d1 = d2 = std::numeric_limits<float>::infinity();
    j1 = -1;
    const float* row = dist.ptr<float>(i);
    for (int j = 0; j < dist.cols; ++j)
    {
        if (j == skip) continue;
        if (row[j] < d1)
        {
            d2 = d1;
            d1 = row[j];
            j1 = j;
        }
        else if (row[j] < d2)
            d2 = row[j];
    }
}

cv::Mat distances(const cv::Mat& a, const cv::Mat& b, int norm)
{
    cv::Mat dist;
    const bool hamming = norm == cv::NORM_HAMMING || norm == cv::NORM_HAMMING2;
    cv::batchDistance(a, b, dist, hamming ? CV_32S : CV_32F, cv::noArray(), norm);
    if (hamming) dist.convertTo(dist, CV_32F);
    return dist;
}
}  // namespace

std::vector<int> selectDistinct(const std::vector<cv::KeyPoint>& kps, const cv::Mat& desc, int norm,
                                const cv::Mat& landmark_desc, const SelectionParams& p,
                                std::vector<int>* out_landmark)
{
    if (desc.rows != static_cast<int>(kps.size()))
        throw std::invalid_argument("selectDistinct: descriptor rows != keypoints");
    std::vector<int> cand;
    for (int i = 0; i < static_cast<int>(kps.size()); ++i)
    {
        const cv::KeyPoint& k = kps[static_cast<size_t>(i)];
        if (k.response < p.min_response || k.size < p.min_size_px) continue;
        if (p.max_size_px > 0 && k.size > p.max_size_px) continue;
        cand.push_back(i);
    }
    std::vector<int> kept, lm;
    if (cand.empty())
    {
        if (out_landmark) out_landmark->clear();
        return kept;
    }
    cv::Mat sub(static_cast<int>(cand.size()), desc.cols, desc.type());
    for (size_t a = 0; a < cand.size(); ++a) desc.row(cand[a]).copyTo(sub.row(static_cast<int>(a)));
    const cv::Mat self = distances(sub, sub, norm);
    const bool with_landmarks = !landmark_desc.empty();
    cv::Mat to_lm;
    if (with_landmarks)
    {
        if (landmark_desc.cols != desc.cols || landmark_desc.type() != desc.type())
            throw std::invalid_argument("selectDistinct: landmark descriptors of another type");
        to_lm = distances(sub, landmark_desc, norm);
    }
    for (int a = 0; a < sub.rows; ++a)
    {
        float d1, d2;
        int j1;
        if (sub.rows >= 3)
        {
            twoSmallest(self, a, a, d1, d2, j1);
            if (d1 < p.frame_ratio * d2) continue;  // a near twin in the same frame
        }
        int landmark = -1;
        if (with_landmarks)
        {
            twoSmallest(to_lm, a, -1, d1, d2, j1);
            if (d1 <= p.max_match_distance)
            {
                if (!(d1 < p.landmark_ratio * d2)) continue;  // ambiguous between landmarks
                landmark = j1;
            }
        }
        kept.push_back(cand[static_cast<size_t>(a)]);
        lm.push_back(landmark);
    }
    if (out_landmark) *out_landmark = lm;
    return kept;
}

std::vector<FeaturePoint> extractFeaturePoints(const mrpt::obs::CObservation3DRangeScan& obs,
                                               const std::vector<cv::KeyPoint>& kps,
                                               const cv::Mat& desc, int norm,
                                               const cv::Mat& landmark_desc, const DepthParams& dp,
                                               const SelectionParams& sp)
{
    const cv::Mat depth = depthInIntensityFrame(obs, dp);
    const CameraModel cam = CameraModel::intensityCamera(obs);
    std::vector<int> lm;
    const std::vector<int> idx = selectDistinct(kps, desc, norm, landmark_desc, sp, &lm);
    std::vector<FeaturePoint> out;
    for (size_t a = 0; a < idx.size(); ++a)
    {
        const cv::KeyPoint& k = kps[static_cast<size_t>(idx[a])];
        const auto d = robustDepth(depth, k.pt, dp);
        if (!d) continue;
        FeaturePoint f = backProject(k.pt, *d, cam, dp, k.size);
        f.index = idx[a];
        f.landmark = lm[a];
        f.keypoint = k;
        out.push_back(f);
    }
    return out;
}

}  // namespace dekf::frontend
