#include <dekf/backend/ChangeDetection.h>
#include <dekf/backend/VisibilityEvidence.h>

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>

namespace dekf::backend
{
namespace
{
/// Depth evidence of absence is ambiguous while at least 1 / 4 of the depth window is at the
/// landmark's depth: a landmark on an edge or a corner has at least that much of its own
/// surface around it (a straight edge a half, a corner a quarter).
constexpr int kEdgeShareDenominator = 4;
/// Predicted depths below this (metres) are behind or at the camera: not in view.
constexpr double kMinPredictedDepthM = 1e-3;
/// Depth windows up to this many pixels (a 15 x 15 window) are read into a stack buffer.
constexpr int kStackWindowPixels = 256;
}  // namespace

bool DepthImageEvidence::usable(const core::Step& step, core::ObservationModel model)
{
    return step.rgbd && model == core::ObservationModel::Point3D && step.rgbd->width > 0 &&
           step.rgbd->height > 0 &&
           step.rgbd->depth_m.size() == static_cast<size_t>(step.rgbd->width) * step.rgbd->height;
}

void DepthImageEvidence::beginStep(const core::Step& step, const LandmarkMap& map)
{
    // Camera position in the world (the weak outgoing test's views).
    view_d_ = p_.outgoing_weak_steps > 0 ? p_.outgoing_weak_view_distance_m : 0.0;
    cam_w_ = Eigen::Vector3d::Zero();
    if (view_d_ > 0)
    {
        const auto& T = step.T_robot_sensor;
        if (map.filter().poseKind() == PoseKind::Planar)
        {
            const Vec3 x = map.filter().robotMean();
            const double c = std::cos(x[2]), sn = std::sin(x[2]);
            cam_w_ << x[0] + c * T.x() - sn * T.y(), x[1] + sn * T.x() + c * T.y(), T.z();
        }
        else
            cam_w_ = map.filter().robotPose() * Vec3(T.x(), T.y(), T.z());
    }
    want_look_ = p_.outgoing_weak_steps > 0 && p_.outgoing_weak_appearance;
    can_look_ = want_look_ && static_cast<bool>(step.rgbd->describe);
    looks_.clear();
}

void DepthImageEvidence::confirmed(LandmarkRecord& r) const
{
    // Found within the gate with its place in view: a hit of the match quality, and a view it
    // was found from.
    ++r.n_acc;
    ++r.attempts, ++r.hits;
    if (!(view_d_ > 0) || nearHitView(r, cam_w_, view_d_)) return;
    if (r.hit_views.size() >= kWeakViews) r.hit_views.erase(r.hit_views.begin());
    r.hit_views.push_back(cam_w_);
}

bool DepthImageEvidence::placeStillThere(const Eigen::VectorXd& l, const Eigen::MatrixXd& P_l,
                                         const Eigen::MatrixXd& R, const core::Step& step,
                                         const LandmarkMap& map) const
{
    return evidence(l, P_l, R, step, map) == 1;
}

int DepthImageEvidence::evidence(const Eigen::VectorXd& l, const Eigen::MatrixXd& P_l,
                                 const Eigen::MatrixXd& R, const core::Step& step,
                                 const LandmarkMap& map, Vec3* uvz) const
{
    const core::RgbdFrame& f = *step.rgbd;
    Mat3 S;
    const Vec3 p = map.pointPrediction(l, P_l, R, f.T_robot_camera, S);
    if (!(p.z() > kMinPredictedDepthM)) return -1;
    const double k = p_.visibility.sigma_margin;
    const double sd = std::sqrt(std::max(0.0, S(2, 2)));
    const double rm = p_.visibility.range_margin_m;
    if (p.z() - k * sd - rm < step.fov.min_range_m || p.z() + k * sd + rm > step.fov.max_range_m)
        return -1;
    const double u = f.fx * p.x() / p.z() + f.cx, v = f.fy * p.y() / p.z() + f.cy;
    const double su = f.fx * std::sqrt(std::max(0.0, S(0, 0))) / p.z();
    const double sv = f.fy * std::sqrt(std::max(0.0, S(1, 1))) / p.z();
    const double mu = p_.image_margin_px + k * su, mv = p_.image_margin_px + k * sv;
    if (!(u >= mu && u <= f.width - 1 - mu && v >= mv && v <= f.height - 1 - mv)) return -1;
    if (uvz) *uvz = Vec3(u, v, p.z());
    const int ui = static_cast<int>(std::lround(u)), vi = static_cast<int>(std::lround(v));
    const int wdw = p_.depth_window_px;
    float buf[kStackWindowPixels];
    std::vector<float> big;
    float* d = buf;
    const int n_max = (2 * wdw + 1) * (2 * wdw + 1);
    if (n_max > kStackWindowPixels)
    {
        big.resize(static_cast<size_t>(n_max));
        d = big.data();
    }
    int n = 0;
    for (int y = vi - wdw; y <= vi + wdw; ++y)
        for (int x = ui - wdw; x <= ui + wdw; ++x)
        {
            const float z = f.depthAt(x, y);
            if (z > 0 && std::isfinite(z)) d[n++] = z;
        }
    // Too little depth (a surface seen at a grazing angle loses its depth, and what is left
    // of the window is the background): no evidence either way.
    if (n == 0 || n < p_.depth_min_valid_fraction * n_max) return 0;
    std::nth_element(d, d + n / 2, d + n);
    const double med = d[n / 2];
    const double margin = p_.depth_margin_sigma * sd + p_.depth_margin_m;
    if (med < p.z() - margin) return 0;  // occluded by a nearer surface
    // Gone when the surface around its pixel is farther. When a quarter or more of the window
    // is still at its depth, the landmark may sit on an edge (a shelf board, a table top) with
    // the background behind filling the rest, or its object may be gone with another surface
    // at the same depth there (the floor under a removed box): ambiguous (3), left to the
    // appearance test where the frontend offers one.
    const int at_depth = static_cast<int>(
        std::count_if(d, d + n, [&](float z) { return std::abs(z - p.z()) <= margin; }));
    if (med > p.z() + margin) return at_depth * kEdgeShareDenominator < n ? 2 : 3;
    return 1;  // the surface is still there: a missed detection
}

void DepthImageEvidence::judgeMissing(core::LandmarkId id, LandmarkRecord& r,
                                      const core::Step& step, LandmarkMap& map, bool analyse)
{
    // Occlusion-aware expected set (docs/backend.md): only a landmark whose pixel now shows a
    // farther surface counts as strong evidence of its absence.
    const EkfSlam& main = map.filter();
    // In the filter (static, or an individual filter's consider landmark), or parked.
    const EkfSlam::Key k = r.key >= 0 ? r.key : r.fkey;
    const Eigen::VectorXd l = k >= 0 ? main.landmarkMean(k) : r.last_p;
    const Eigen::MatrixXd Pl = k >= 0 ? main.landmarkCov(k) : r.last_P;
    const bool in_floor_band = map.onFloor(l, Pl, p_);
    Vec3 uvz;
    int ev = evidence(l, Pl, r.last_R, step, map, &uvz);
    if (ev == 3)
    {
        // Farther but ambiguous: the appearance test decides where there is one (the image at
        // its pixel still showing the landmark: an edge, no evidence), otherwise the depth
        // alone counts as before.
        if (can_look_ && r.size_depth > 0 && !r.desc.empty() &&
            r.n_acc >= static_cast<size_t>(p_.prune_min_observations) && analyse && !in_floor_band)
        {
            looks_.push_back({id, {uvz[0], uvz[1], r.size_depth / uvz[2]}, true});
            return;
        }
        ev = 2;
    }
    if (ev == 1 && r.key >= 0) ++r.attempts;  // in view, surface there, not found
    if (!analyse) return;
    if (in_floor_band) return;  // room structure (floor): not a candidate for a move
    if (r.n_acc < static_cast<size_t>(p_.prune_min_observations))
        return;  // not confirmed yet: a landmark seen once cannot be said to move
    if (ev < 0)
    {
        r.miss = 0;
        r.weak_miss = 0;
        return;
    }
    if (ev == 0) return;  // occluded or no depth: no evidence either way
    if (ev == 1 && view_d_ > 0 && !nearHitView(r, cam_w_, view_d_))
    {
        r.miss = 0;  // a new view: a miss may be the viewpoint, no evidence
        return;
    }
    if (ev == 1 && want_look_)
    {
        // Decided after the loop, with one descriptor batch for the frame; without an
        // appearance test a weak miss is no evidence.
        r.miss = 0;
        if (can_look_ && r.size_depth > 0 && !r.desc.empty())
            looks_.push_back({id, {uvz[0], uvz[1], r.size_depth / uvz[2]}, false});
        return;
    }
    if (countMiss(r, ev, p_)) map.declareOutgoing(r, step);
}

void DepthImageEvidence::endOutgoing(const core::Step& step, LandmarkMap& map)
{
    if (looks_.empty()) return;
    // Appearance test of the weak misses: the image at the pixel still looks like the
    // landmark (a detector that did not fire) is no evidence; otherwise it is a miss.
    std::vector<core::RgbdFrame::ImagePoint> pts;
    for (const auto& lk : looks_) pts.push_back(lk.pt);
    const auto d = step.rgbd->describe(pts);
    for (size_t k = 0; k < looks_.size(); ++k)
    {
        LandmarkRecord& r = map.at(looks_[k].id);
        const bool strong = looks_[k].strong;
        if (k >= d.size() || d[k].empty())
        {
            if (strong && countMiss(r, 2, p_))
                map.declareOutgoing(r, step);  // not describable: the depth alone, as before
            continue;                          // a weak miss without appearance: no evidence
        }
        if (nearestViewDistance(r, d[k]) <= p_.descriptor_max_distance)
        {
            r.weak_miss = 0;  // still looks like it
            if (strong) r.miss = 0;
        }
        else if (countMiss(r, strong ? 2 : 1, p_))
            map.declareOutgoing(r, step);
    }
}

}  // namespace dekf::backend
