#include <dekf/backend/ChangeDetection.h>
#include <dekf/backend/Models.h>
#include <dekf/backend/MovedObjectSearch.h>
#include <dekf/backend/VisibilityEvidence.h>

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>
#include <numeric>
#include <set>

namespace dekf::backend
{
using core::LandmarkId;

namespace
{
Eigen::Matrix3d yawRotation(double yaw)
{
    const double c = std::cos(yaw), s = std::sin(yaw);
    Eigen::Matrix3d R;
    R << c, -s, 0, s, c, 0, 0, 0, 1;
    return R;
}

/// Mahalanobis distances (squared) of the candidates under a move.
struct Scorer
{
    const std::vector<MoveCandidate>& c;
    std::vector<Eigen::Matrix3d> S_inv;
    explicit Scorer(const std::vector<MoveCandidate>& cands) : c(cands)
    {
        S_inv.reserve(c.size());
        for (const auto& m : c) S_inv.push_back(m.S.llt().solve(Eigen::Matrix3d::Identity()));
    }
    double residual2(size_t k, const Eigen::Matrix3d& R, const Eigen::Vector3d& t) const
    {
        const Eigen::Vector3d e = R * c[k].p_map + t - c[k].p_obs;
        return e.dot(S_inv[k] * e);
    }
};
}  // namespace

RigidMove findRigidMove(const std::vector<MoveCandidate>& c, const RigidMoveParams& p)
{
    RigidMove best;
    const size_t n = c.size();
    if (n < p.min_inliers || p.min_inliers == 0) return best;
    const Scorer sc(c);
    double best_cost = std::numeric_limits<double>::infinity();
    std::vector<std::pair<double, size_t>> hits;
    const double ext2 = p.extent_m * p.extent_m;
    const auto evaluate = [&](double yaw, const Eigen::Vector3d& t, const Eigen::Vector3d& anchor)
    {
        const Eigen::Matrix3d R = yawRotation(yaw);
        hits.clear();
        for (size_t k = 0; k < n; ++k)
        {
            // One body: its landmarks lie within extent_m of the hypothesis' own.
            if ((c[k].p_map - anchor).squaredNorm() > ext2) continue;
            const double r2 = sc.residual2(k, R, t);
            if (r2 <= p.inlier_gate2) hits.emplace_back(r2, k);
        }
        if (hits.size() < std::max(p.min_inliers, best.inliers.size())) return;
        // One candidate per observation and per landmark: the smallest residuals first.
        std::stable_sort(hits.begin(), hits.end(),
                         [](const auto& a, const auto& b) { return a.first < b.first; });
        std::set<std::pair<size_t, size_t>> obs_used;
        std::set<LandmarkId> lm_used;
        std::vector<size_t> in;
        double cost = 0;
        for (const auto& [r2, k] : hits)
        {
            if (!obs_used.insert({c[k].step, c[k].obs}).second || !lm_used.insert(c[k].id).second)
                continue;
            in.push_back(k);
            cost += r2;
        }
        if (in.size() < p.min_inliers) return;
        if (in.size() > best.inliers.size() ||
            (in.size() == best.inliers.size() && cost < best_cost))
        {
            std::sort(in.begin(), in.end());
            best.yaw = yaw;
            best.t = t;
            best.inliers = std::move(in);
            best_cost = cost;
        }
    };
    // Translation only: each candidate on its own.
    for (size_t i = 0; i < n; ++i) evaluate(0.0, c[i].p_obs - c[i].p_map, c[i].p_map);
    // Yaw and translation: two candidates whose landmarks keep their distance and height
    // difference (chi-square, their covariances along the pair).
    for (size_t i = 0; i < n; ++i)
        for (size_t j = i + 1; j < n; ++j)
        {
            if ((c[i].step == c[j].step && c[i].obs == c[j].obs) || c[i].id == c[j].id) continue;
            const Eigen::Vector3d dm = c[j].p_map - c[i].p_map, dz = c[j].p_obs - c[i].p_obs;
            const double nm = dm.norm();
            if (nm > p.extent_m || dm.head<2>().norm() < kMinYawBaselineM ||
                dz.head<2>().norm() < kMinYawBaselineM)
                continue;
            const Eigen::Matrix3d S = c[i].S + c[j].S;
            const Eigen::Vector3d u = dz / dz.norm();
            const double e = dz.norm() - nm, dh = dz.z() - dm.z();
            if (e * e > p.inlier_gate2 * u.dot(S * u) || dh * dh > p.inlier_gate2 * S(2, 2))
                continue;
            const double yaw = std::atan2(dz.y(), dz.x()) - std::atan2(dm.y(), dm.x());
            const double yw = std::atan2(std::sin(yaw), std::cos(yaw));
            const Eigen::Vector3d t = 0.5 * (c[i].p_obs + c[j].p_obs) -
                                      yawRotation(yw) * (0.5 * (c[i].p_map + c[j].p_map));
            evaluate(yw, t, c[i].p_map);
        }
    return best;
}

void MovedObjectSearch::configure(const BackendParams& p, double gate2_3dof)
{
    p_ = p;
    rp_.inlier_gate2 = gate2_3dof;
    rp_.extent_m = p.ingoing_group_extent_m;
    rp_.min_inliers = static_cast<size_t>(std::max(p.ingoing_min_group, 1));
    pool_.clear();
}

void MovedObjectSearch::search(const core::Step& step, const StepAssociation& a,
                               const std::vector<LandmarkId>& assoc, bool pose_confirmed,
                               StepObservations& obs, LandmarkMap& map,
                               const VisibilityEvidence& vis)
{
    const size_t win = static_cast<size_t>(p_.ingoing_group_window_steps);
    if (!a.by_descriptor || a.alternatives.empty() || !pose_confirmed) return;
    const EkfSlam& main = map.filter();
    // The robot's position uncertainty (planar: x and y; se3: its translation rows).
    const Eigen::Matrix3d P_robot = main.robotPositionCov();

    // Landmarks taken where they are at this step (an observation updated them there), and
    // those already moved by this step's analysis: not candidates. Any other observation is:
    // one the map took for a landmark there may be of that landmark's surface moved in (a
    // landmark made from the object's first views at its new place).
    std::set<LandmarkId> placed, taken;
    for (core::LandmarkId id : assoc)
        if (id >= 0) placed.insert(id);
    std::set<size_t> obs_taken;
    for (const auto* list : {&obs.ingoing, &obs.refound, &obs.dynamic, &obs.unpark})
        for (const auto& [id, i] : *list)
        {
            taken.insert(id);
            obs_taken.insert(i);
        }

    std::vector<MoveCandidate> cands;
    for (size_t i = 0; i < a.alternatives.size(); ++i)
    {
        if (obs_taken.count(i) || a.alternatives[i].empty()) continue;
        const auto& z = step.observations[i];
        Eigen::MatrixXd G_x, G_z;
        const Eigen::VectorXd pw =
            main.observeInverse(map.model(), z.z, step.T_robot_sensor, &G_x, &G_z);
        const Eigen::Matrix3d R_w = (G_z * z.R * G_z.transpose()).topLeftCorner<3, 3>();
        for (const auto& alt : a.alternatives[i])
        {
            const LandmarkId id = alt.first;
            if (placed.count(id) || taken.count(id)) continue;
            const LandmarkRecord& r = map.at(id);
            if (r.ignored || r.has_filter) continue;
            Eigen::Vector3d l;
            Eigen::Matrix3d P_l;
            if (r.key >= 0)
            {
                l = main.landmarkMean(r.key).head<3>();
                P_l = main.landmarkCov(r.key).topLeftCorner<3, 3>();
            }
            else if ((r.parked || r.lost) && r.last_p.size() == 3 && r.last_P.rows() == 3)
            {
                l = r.last_p;
                P_l = r.last_P;
            }
            else
                continue;
            // The floor is room structure, not a movable object.
            if (map.onFloor(l, P_l, p_)) continue;
            if (r.n_acc < static_cast<size_t>(p_.prune_min_observations)) continue;
            // Not where the landmark is: a move, not a re-observation.
            const Eigen::Vector3d dv = pw.head<3>() - l;
            const Eigen::Matrix3d S_static = R_w + P_l + P_robot;
            if (dv.dot(S_static.llt().solve(dv)) <= rp_.inlier_gate2) continue;
            MoveCandidate mc;
            mc.step = step.index;
            mc.obs = i;
            mc.id = id;
            mc.p_obs = pw.head<3>();
            mc.p_map = l;
            mc.S = R_w + P_l;
            cands.push_back(mc);
        }
    }

    // The window's pool: earlier steps' candidates (world points from their own poses) whose
    // landmark was not found at its place since, and this step's.
    pool_.erase(std::remove_if(pool_.begin(), pool_.end(),
                               [&](const MoveCandidate& mc) {
                                   return step.index - mc.step > win || placed.count(mc.id) > 0 ||
                                          !map.records().count(mc.id);
                               }),
                pool_.end());
    pool_.insert(pool_.end(), cands.begin(), cands.end());

    std::vector<MoveCandidate> rest = pool_;
    for (size_t round = 0; round < kMaxMovesPerStep && rest.size() >= rp_.min_inliers; ++round)
    {
        RigidMove mv = findRigidMove(rest, rp_);
        if (mv.inliers.empty()) break;
        // Confirmed: the move explains candidates of evidence_steps different steps.
        std::set<size_t> steps;
        for (size_t k : mv.inliers) steps.insert(rest[k].step);
        const bool confirmed = static_cast<int>(steps.size()) >= p_.evidence_steps;
        std::set<std::pair<size_t, size_t>> used_obs;
        std::set<LandmarkId> used_lm;
        for (size_t k : mv.inliers)
        {
            const MoveCandidate& mc = rest[k];
            used_obs.insert({mc.step, mc.obs});
            used_lm.insert(mc.id);
            // Declared from this step's observations (the individual filter starts from one).
            if (!confirmed || mc.step != step.index || obs_taken.count(mc.obs)) continue;
            LandmarkRecord& r = map.at(mc.id);
            if (r.has_filter || r.ignored || taken.count(mc.id)) continue;
            // Its old place in view and still showing its surface: a look-alike moved, not it.
            const Eigen::MatrixXd P_l = r.key >= 0 ? main.landmarkCov(r.key) : r.last_P;
            const Eigen::MatrixXd& R_l =
                r.last_R.rows() == 3 ? r.last_R : step.observations[mc.obs].R;
            if (p_.ingoing_old_place_check &&
                vis.placeStillThere(Eigen::VectorXd(mc.p_map), P_l, R_l, step, map))
                continue;
            if (r.lost)
                obs.refound.emplace_back(mc.id, mc.obs);
            else
                obs.ingoing.emplace_back(mc.id, mc.obs);
            taken.insert(mc.id);
            obs_taken.insert(mc.obs);
        }
        // The next search runs without this move's observations and landmarks.
        std::vector<MoveCandidate> left;
        for (const auto& mc : rest)
            if (!used_obs.count({mc.step, mc.obs}) && !used_lm.count(mc.id)) left.push_back(mc);
        rest.swap(left);
    }
    if (obs_taken.empty()) return;
    obs.new_candidates.erase(std::remove_if(obs.new_candidates.begin(), obs.new_candidates.end(),
                                            [&](size_t i) { return obs_taken.count(i) > 0; }),
                             obs.new_candidates.end());
}

}  // namespace dekf::backend
