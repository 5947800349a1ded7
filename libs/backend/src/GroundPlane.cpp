#include <dekf/backend/GroundPlane.h>

#include <Eigen/Eigenvalues>
#include <cmath>
#include <limits>
#include <random>
#include <vector>

namespace dekf::backend
{
namespace
{
struct Point
{
    Eigen::Vector3d p;
    Eigen::Matrix3d P;
};

/// Landmarks on the plane (n, d) and below it, each judged against its own variance along n.
void count(const std::vector<Point>& pts, const Eigen::Vector3d& n, double d, double gate2,
           size_t& on, size_t& below, std::vector<bool>* in = nullptr)
{
    on = below = 0;
    if (in) in->assign(pts.size(), false);
    for (size_t i = 0; i < pts.size(); ++i)
    {
        const double h = n.dot(pts[i].p) + d, var = n.dot(pts[i].P * n);
        if (h * h <= gate2 * var)
        {
            ++on;
            if (in) (*in)[i] = true;
        }
        else if (h < 0)
            ++below;
    }
}
}  // namespace

void GroundPlane::estimate(const EkfSlam& main, double gate2, uint64_t seed)
{
    std::vector<Point> pts;
    pts.reserve(main.numLandmarks());
    for (const auto k : main.keys())
        if (!main.isConsider(k))  // dynamic landmarks are not structure
            pts.push_back(
                {main.landmarkMean(k).head<3>(), main.landmarkCov(k).topLeftCorner<3, 3>()});
    const size_t n_pts = pts.size();
    const size_t need = std::max(kMinInliers, static_cast<size_t>(std::ceil(kMinShare * n_pts)));
    if (n_pts < need || n_pts < 3) return;
    const Pose3 T = main.robotPose();
    const Eigen::Vector3d up = T.linear().col(2), cam = T.translation();
    const double cos_max = std::cos(kMaxTiltDeg * M_PI / 180);
    const size_t max_below = static_cast<size_t>(kMaxBelowShare * static_cast<double>(n_pts));

    Eigen::Vector3d best_n = n_;
    double best_d = d_;
    size_t best_on = 0;
    const auto consider = [&](Eigen::Vector3d n, double d)
    {
        if (n.dot(up) < 0)
        {
            n = -n;
            d = -d;
        }
        // Facing up from the carrier, under the camera.
        if (n.dot(up) < cos_max || n.dot(cam) + d <= 0) return;
        size_t on = 0, below = 0;
        count(pts, n, d, gate2, on, below);
        if (on < need || below > max_below || on <= best_on) return;
        best_on = on;
        best_n = n;
        best_d = d;
    };
    if (known_) consider(n_, d_);
    std::mt19937_64 rng(seed);
    std::uniform_int_distribution<size_t> pick(0, n_pts - 1);
    for (int it = 0; it < kIterations; ++it)
    {
        const size_t a = pick(rng), b = pick(rng), c = pick(rng);
        if (a == b || b == c || a == c) continue;
        const Eigen::Vector3d nn = (pts[b].p - pts[a].p).cross(pts[c].p - pts[a].p);
        if (!(nn.norm() > 1e-6)) continue;
        const Eigen::Vector3d n = nn.normalized();
        consider(n, -n.dot(pts[a].p));
    }
    if (best_on == 0) return;
    // Least-squares refit over the inliers: the normal is the smallest principal direction.
    std::vector<bool> in;
    size_t on = 0, below = 0;
    count(pts, best_n, best_d, gate2, on, below, &in);
    Eigen::Vector3d mean = Eigen::Vector3d::Zero();
    for (size_t i = 0; i < n_pts; ++i)
        if (in[i]) mean += pts[i].p;
    mean /= static_cast<double>(on);
    Eigen::Matrix3d C = Eigen::Matrix3d::Zero();
    for (size_t i = 0; i < n_pts; ++i)
        if (in[i]) C += (pts[i].p - mean) * (pts[i].p - mean).transpose();
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(C);
    Eigen::Vector3d n = es.eigenvectors().col(0);
    if (n.dot(best_n) < 0) n = -n;
    known_ = true;
    n_ = n;
    d_ = -n.dot(mean);
    inliers_ = on;
}

std::pair<double, double> GroundPlane::height(const Eigen::Vector3d& l,
                                              const Eigen::Matrix3d& P) const
{
    if (!known_)
        return {std::numeric_limits<double>::quiet_NaN(), std::numeric_limits<double>::quiet_NaN()};
    return {n_.dot(l) + d_, n_.dot(P * n_)};
}

}  // namespace dekf::backend
