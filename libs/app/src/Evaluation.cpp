#include <dekf/app/Evaluation.h>
#include <dekf/backend/Models.h>
#include <dekf/backend/Se3Models.h>
#include <dekf/backend/Visibility.h>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <cmath>
#include <limits>
#include <map>

namespace dekf::app
{
StepRecord makeStepRecord(const core::Step& step, const core::RobotEstimate& robot)
{
    StepRecord rec;
    rec.t = core::toSeconds(step.stamp);
    rec.index = step.index;
    rec.sensed = step.sensed;
    rec.model = step.model;
    rec.fov = step.fov;
    rec.T_robot_sensor = step.T_robot_sensor;
    // Only IDs the rawlog carries (RGB-D observations have none: nothing to keep per frame).
    for (const auto& o : step.observations)
        if (o.id != core::kNoId) rec.observed.push_back(o.id);
    rec.robot = robot;
    return rec;
}

void EvaluationParams::load(const core::Config& cfg, const std::string& s)
{
    DEKF_LOAD(cfg, s, *this, outgoing_min_visible_steps);
    DEKF_LOAD(cfg, s, *this, visible_range_margin_m);
    DEKF_LOAD(cfg, s, *this, visible_angle_margin_deg);
    DEKF_LOAD(cfg, s, *this, max_time_difference_s);
    if (outgoing_min_visible_steps < 1)
        cfg.fail(s, "outgoing_min_visible_steps", "violates outgoing_min_visible_steps >= 1");
    core::checkNonNegative(cfg, s, "visible_range_margin_m", visible_range_margin_m);
    core::checkRange(cfg, s, "visible_angle_margin_deg", visible_angle_margin_deg, 0, 90);
    core::checkPositive(cfg, s, "max_time_difference_s", max_time_difference_s);
    DEKF_LOAD(cfg, s, *this, rgbd_min_visible_frames);
    DEKF_LOAD(cfg, s, *this, rgbd_view_margin_px);
    DEKF_LOAD(cfg, s, *this, rgbd_min_view_depth_m);
    DEKF_LOAD(cfg, s, *this, rgbd_max_view_depth_m);
    DEKF_LOAD(cfg, s, *this, rgbd_min_label_share);
    DEKF_LOAD(cfg, s, *this, rgbd_min_reobservable_landmarks);
    DEKF_LOAD(cfg, s, *this, rgbd_reidentify_angle_deg);
    if (rgbd_min_reobservable_landmarks < 0)
        cfg.fail(s, "rgbd_min_reobservable_landmarks",
                 "violates rgbd_min_reobservable_landmarks >= 0");
    core::checkRange(cfg, s, "rgbd_reidentify_angle_deg", rgbd_reidentify_angle_deg, 0, 180);
    DEKF_LOAD(cfg, s, *this, rgbd_landmark_min_observations);
    DEKF_LOAD(cfg, s, *this, contamination_margin_m);
    DEKF_LOAD(cfg, s, *this, contamination_floor_band_m);
    DEKF_LOAD(cfg, s, *this, ingoing_place_margin_m);
    if (rgbd_min_visible_frames < 1)
        cfg.fail(s, "rgbd_min_visible_frames", "violates rgbd_min_visible_frames >= 1");
    core::checkNonNegative(cfg, s, "rgbd_view_margin_px", rgbd_view_margin_px);
    core::checkNonNegative(cfg, s, "rgbd_min_view_depth_m", rgbd_min_view_depth_m);
    if (!(rgbd_max_view_depth_m > rgbd_min_view_depth_m))
        cfg.fail(s, "rgbd_max_view_depth_m",
                 "violates rgbd_max_view_depth_m > rgbd_min_view_depth_m");
    core::checkRange(cfg, s, "rgbd_min_label_share", rgbd_min_label_share, 0, 1);
    if (rgbd_landmark_min_observations < 1)
        cfg.fail(s, "rgbd_landmark_min_observations",
                 "violates rgbd_landmark_min_observations >= 1");
    core::checkNonNegative(cfg, s, "contamination_margin_m", contamination_margin_m);
    core::checkNonNegative(cfg, s, "contamination_floor_band_m", contamination_floor_band_m);
    core::checkNonNegative(cfg, s, "ingoing_place_margin_m", ingoing_place_margin_m);
}

double DetectionCounts::precision() const
{
    return correct + wrong ? static_cast<double>(correct) / (correct + wrong)
                           : std::numeric_limits<double>::quiet_NaN();
}
double DetectionCounts::recall() const
{
    return expected ? static_cast<double>(found) / expected
                    : std::numeric_limits<double>::quiet_NaN();
}

double ObjectDetectionCounts::precision() const
{
    return declared ? static_cast<double>(declared - declared_wrong) / static_cast<double>(declared)
                    : std::numeric_limits<double>::quiet_NaN();
}

double ObjectDetectionCounts::recall() const
{
    return expected ? static_cast<double>(found) / static_cast<double>(expected)
                    : std::numeric_limits<double>::quiet_NaN();
}

namespace
{
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

/// Whether a pose covariance can judge an error: positive definite, every variance above
/// kMinPoseVariance. Not a determinant threshold: that depends on the pose's dimension and units
/// and drops the most confident steps (a 6-DoF pose known to 1 mm and 0.1 deg has a
/// determinant near 1e-35), so the mean was not over the run (on hand-held runs it came
/// out high: 8.11 against 7.33 with every step).
constexpr double kMinPoseVariance = 1e-18;  // (1 nm)^2 or (1 nrad)^2: the anchored first pose
bool hasCovariance(const Eigen::MatrixXd& P)
{
    if (!P.allFinite()) return false;
    const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(P);
    return es.info() == Eigen::Success && es.eigenvalues().minCoeff() > kMinPoseVariance;
}

/// Index of the ground-truth pose matching each step, or -1.
std::vector<long> matchSteps(const std::vector<StepRecord>& steps, const core::GroundTruth& gt,
                             double max_dt)
{
    std::vector<long> m(steps.size(), -1);
    if (gt.indexed)
    {
        for (size_t i = 0; i < steps.size() && i < gt.robot.size(); ++i)
            m[i] = static_cast<long>(i);
        return m;
    }
    size_t j = 0;
    for (size_t i = 0; i < steps.size(); ++i)
    {
        while (j + 1 < gt.robot.size() &&
               std::abs(gt.robot[j + 1].t - steps[i].t) <= std::abs(gt.robot[j].t - steps[i].t))
            ++j;
        if (!gt.robot.empty() && std::abs(gt.robot[j].t - steps[i].t) <= max_dt)
            m[i] = static_cast<long>(j);
    }
    return m;
}
}  // namespace

Evaluation evaluate(const std::vector<StepRecord>& steps,
                    const std::vector<core::LandmarkEstimate>& landmarks,
                    const std::vector<core::StateEvent>& events, const core::GroundTruth& gt,
                    const EvaluationParams& p)
{
    Evaluation ev;
    const auto match = matchSteps(steps, gt, p.max_time_difference_s);
    core::Trajectory est, ref;
    double sum_err = 0, sum_nees = 0, sum_pos = 0, sum_rot = 0;
    ev.robot_error_per_step.assign(steps.size(), kNaN);
    ev.nees_per_step.assign(steps.size(), kNaN);
    ev.nees_position_per_step.assign(steps.size(), kNaN);
    ev.nees_rotation_per_step.assign(steps.size(), kNaN);
    // The full NEES and the marginal NEES of the position rows [0, np) and the rotation rows
    // [np, n) of the error d against P, at step i.
    const auto record =
        [&](size_t i, const Eigen::VectorXd& d, const Eigen::MatrixXd& P, Eigen::Index np)
    {
        const Eigen::Index nr = d.size() - np;
        const double full = d.dot(P.ldlt().solve(d));
        const double pos = d.head(np).dot(P.topLeftCorner(np, np).ldlt().solve(d.head(np)));
        const double rot = d.tail(nr).dot(P.bottomRightCorner(nr, nr).ldlt().solve(d.tail(nr)));
        ev.nees_per_step[i] = full;
        ev.nees_position_per_step[i] = pos;
        ev.nees_rotation_per_step[i] = rot;
        sum_nees += full;
        sum_pos += pos;
        sum_rot += rot;
        ++ev.nees_steps;
    };
    for (size_t i = 0; i < steps.size(); ++i)
    {
        if (match[i] < 0) continue;
        const auto& g = gt.robot[static_cast<size_t>(match[i])];
        const auto& r = steps[i].robot;
        // A 6-DoF estimate (pose = se3) is judged in 3-D, a planar one in the plane.
        const double e = r.full ? (r.T.translation() - g.p).norm()
                                : std::hypot(r.x[0] - g.p.x(), r.x[1] - g.p.y());
        ev.robot_error_per_step[i] = e;
        sum_err += e;
        ev.robot_error_max_m = std::max(ev.robot_error_max_m, e);
        ++ev.matched_steps;
        const core::StampedPose s = r.full ? core::stampedPose(steps[i].t, r.T)
                                           : core::planarPose(steps[i].t, r.x[0], r.x[1], r.x[2]);
        auto gr = g;
        gr.t = steps[i].t;
        est.push_back(s);
        ref.push_back(gr);
        if (r.full)
        {
            // NEES over the 6-DoF error (Se3Models.h convention).
            const backend::Vec6 d = backend::localSe3(r.T, core::isometryOf(g));
            if (hasCovariance(r.P6)) record(i, d, r.P6, 3);
            continue;
        }
        const Eigen::Vector3d d(r.x[0] - g.p.x(), r.x[1] - g.p.y(),
                                backend::wrapAngle(r.x[2] - g.yaw()));
        if (hasCovariance(r.P)) record(i, d, r.P, 2);
    }
    if (ev.matched_steps)
    {
        ev.robot_error_mean_m = sum_err / ev.matched_steps;
        const auto te = core::evaluateTrajectory(est, ref, 1e-9, 1);
        ev.ate_rmse_m = te.ate_rmse_m;
        ev.rpe_trans_m = te.rpe_trans_m;
    }
    if (ev.nees_steps)
    {
        ev.nees_mean = sum_nees / ev.nees_steps;
        ev.nees_position_mean = sum_pos / ev.nees_steps;
        ev.nees_rotation_mean = sum_rot / ev.nees_steps;
    }

    // Landmark error at the end.
    const double t_end = steps.empty() ? 0.0 : steps.back().t;
    double sum_l = 0, sum_u = 0;
    size_t n_u = 0;
    for (const auto& l : landmarks)
    {
        if (l.cls != core::LandmarkClass::Static || !l.located) continue;
        auto it = gt.landmarks.find(l.id);
        if (it == gt.landmarks.end())
        {
            // Landmarks without an observation ID (NN / JCBB association): nearest true one.
            double best = std::numeric_limits<double>::infinity();
            for (auto jt = gt.landmarks.begin(); jt != gt.landmarks.end(); ++jt)
            {
                const double d = (l.p_world - jt->second.at(t_end)).norm();
                if (d < best) best = d, it = jt;
            }
            if (it == gt.landmarks.end()) continue;
        }
        const Eigen::Vector3d truth = it->second.at(t_end);
        const double e = (l.p_world - truth).norm();
        sum_l += e;
        ++ev.landmarks_evaluated;
        if (it->second.segments.size() == 1)
        {
            sum_u += e;
            ++n_u;
        }
    }
    // Dynamic landmarks: the individual filters' estimates at the end.
    const int ldim = steps.empty() ? 2 : backend::landmarkDim(steps.back().model);
    double sum_d = 0;
    for (const auto& l : landmarks)
    {
        if (l.cls != core::LandmarkClass::Dynamic || !l.located) continue;
        const auto it = gt.landmarks.find(l.id);
        if (it == gt.landmarks.end()) continue;
        const Eigen::VectorXd e = (l.p_world - it->second.at(t_end)).head(ldim);
        const Eigen::MatrixXd C = l.cov.topLeftCorner(ldim, ldim);
        const auto nees = pointNees(e, C);
        if (!nees) continue;
        sum_d += e.norm();
        ev.dynamic_nees_sum += *nees;
        ++ev.dynamic_evaluated;
    }
    if (ev.dynamic_evaluated)
    {
        ev.dynamic_error_mean_m = sum_d / static_cast<double>(ev.dynamic_evaluated);
        ev.dynamic_nees_mean = ev.dynamic_nees_sum / static_cast<double>(ev.dynamic_evaluated);
    }
    if (ev.landmarks_evaluated) ev.landmark_error_mean_m = sum_l / ev.landmarks_evaluated;
    if (n_u) ev.landmark_error_unmoved_mean_m = sum_u / n_u;

    // Change detection: precision over distinct (landmark, label) claims.
    std::map<core::LandmarkId, double> first_seen;
    for (const auto& s : steps)
        for (auto id : s.observed)
            if (!first_seen.count(id)) first_seen[id] = s.t;
    std::map<std::pair<core::LandmarkId, int>, bool> claims;  // (id, label) -> correct
    for (const auto& e : events)
    {
        if (e.to != core::LandmarkState::Ingoing && e.to != core::LandmarkState::Outgoing) continue;
        const double t = core::toSeconds(e.stamp);
        const auto mv = gt.moveOf(e.id);
        const bool ok = mv && t > mv->t;
        auto key = std::make_pair(e.id, static_cast<int>(e.to));
        auto it = claims.find(key);
        if (it == claims.end())
            claims[key] = ok;
        else
            it->second = it->second || ok;
    }
    for (const auto& [key, ok] : claims)
    {
        auto& c =
            key.second == static_cast<int>(core::LandmarkState::Ingoing) ? ev.ingoing : ev.outgoing;
        (ok ? c.correct : c.wrong)++;
    }
    // Recall.
    const double rm = p.visible_range_margin_m, am = p.visible_angle_margin_deg * M_PI / 180.0;
    for (const auto& mv : gt.moves)
    {
        const auto fs = first_seen.find(mv.id);
        if (fs == first_seen.end() || fs->second >= mv.t) continue;  // never mapped before
        ++ev.moved_landmarks;
        // First re-observation after the move.
        double t_reseen = std::numeric_limits<double>::infinity();
        for (const auto& s : steps)
            if (s.t > mv.t)
                for (auto id : s.observed)
                    if (id == mv.id && s.t < t_reseen) t_reseen = s.t;
        const bool in_claim =
            claims.count({mv.id, static_cast<int>(core::LandmarkState::Ingoing)}) &&
            claims.at({mv.id, static_cast<int>(core::LandmarkState::Ingoing)});
        const bool out_claim =
            claims.count({mv.id, static_cast<int>(core::LandmarkState::Outgoing)}) &&
            claims.at({mv.id, static_cast<int>(core::LandmarkState::Outgoing)});
        if (std::isfinite(t_reseen))
        {
            ++ev.ingoing.expected;
            // Found either directly, or as outgoing followed by re-detection at the new place
            // (which the backend also labels ingoing).
            if (in_claim) ++ev.ingoing.found;
        }
        // Old place in the true view for enough consecutive steps before re-observation.
        int run = 0, best = 0;
        for (size_t i = 0; i < steps.size(); ++i)
        {
            const auto& s = steps[i];
            if (s.t <= mv.t || s.t >= t_reseen || !s.sensed || match[i] < 0) continue;
            const auto& g = gt.robot[static_cast<size_t>(match[i])];
            const Eigen::Vector3d x(g.p.x(), g.p.y(), g.yaw());
            Eigen::VectorXd l = mv.from.head(backend::landmarkDim(s.model));
            const Eigen::VectorXd z =
                backend::predictObservation(s.model, x, l, s.T_robot_sensor, nullptr, nullptr);
            if (backend::insideFieldOfView(s.model, z, s.fov, rm, am))
                best = std::max(best, ++run);
            else
                run = 0;
        }
        if (best >= p.outgoing_min_visible_steps)
        {
            ++ev.outgoing.expected;
            if (out_claim) ++ev.outgoing.found;
        }
    }
    return ev;
}

}  // namespace dekf::app
