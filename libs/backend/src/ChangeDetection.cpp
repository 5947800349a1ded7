#include <dekf/backend/ChangeDetection.h>
#include <dekf/core/Trajectory.h>
#include <mrpt/math/CMatrixFixed.h>

#include <Eigen/Cholesky>
#include <cmath>
#include <cstdint>

namespace dekf::backend
{
using core::LandmarkId;

std::vector<size_t> consistentCore(const core::Step& step,
                                   const std::vector<StaticObservation>& obs,
                                   const LandmarkMap& map, double gate_probability,
                                   bool bearing_test)
{
    // Pairwise test, independent of the robot pose: the distance between two landmarks in the
    // map against the distance between their observed positions in the sensor frame (with
    // bearing_test also their direction, which depends on the robot's heading only).
    const EkfSlam& main = map.filter();
    const int dim = map.dim();
    const size_t m = obs.size();
    std::vector<Eigen::VectorXd> p(m);
    std::vector<Eigen::MatrixXd> Sp(m);
    for (size_t k = 0; k < m; ++k)
    {
        const auto& z = step.observations[obs[k].obs];
        if (map.model() == core::ObservationModel::RangeBearing2D)
        {
            const double r = z.z[0], b = z.z[1], c = std::cos(b), sn = std::sin(b);
            Eigen::Matrix2d J;
            J << c, -r * sn, sn, r * c;
            p[k] = Eigen::Vector2d(r * c, r * sn);
            Sp[k] = J * z.R * J.transpose();
        }
        else
        {
            p[k] = z.z;
            Sp[k] = z.R;
        }
    }
    // Pairs closer than this (metres, in the map or in the observations) carry no direction:
    // they are left consistent.
    constexpr double kDegenerateDistanceM = 1e-6;
    const double gate1 = core::chi2Quantile(gate_probability, 1);
    std::vector<std::vector<bool>> ok(m, std::vector<bool>(m, true));
    // The observed landmarks' joint covariance, read once from the main filter's lower triangle
    // (not P(), which mirrors the whole map's covariance).
    std::vector<Eigen::Index> off(m), idx;
    idx.reserve(m * static_cast<size_t>(dim));
    for (size_t a = 0; a < m; ++a)
    {
        off[a] = main.landmarkOffset(main.slotOf(map.at(obs[a].id).key));
        for (int k = 0; k < dim; ++k) idx.push_back(off[a] + k);
    }
    const Eigen::MatrixXd Pobs = main.covarianceOf(idx);
    // Bearing test: planar pose and 2-D range-bearing observations only.
    const bool bearing = bearing_test && main.poseKind() == PoseKind::Planar &&
                         map.model() == core::ObservationModel::RangeBearing2D;
    const double heading = bearing ? main.robotMean()[2] + step.T_robot_sensor.yaw() : 0.0;
    const double P_th = bearing ? main.robotCov()(2, 2) : 0.0;
    for (size_t a = 0; a < m; ++a)
        for (size_t b = a + 1; b < m; ++b)
        {
            const Eigen::Index oa = off[a], ob = off[b];
            const Eigen::Index ia = static_cast<Eigen::Index>(a) * dim;
            const Eigen::Index ib = static_cast<Eigen::Index>(b) * dim;
            const Eigen::VectorXd dm = main.x().segment(oa, dim) - main.x().segment(ob, dim);
            const Eigen::VectorXd dz = p[a] - p[b];
            const double nm = dm.norm(), nz = dz.norm();
            if (nm < kDegenerateDistanceM || nz < kDegenerateDistanceM) continue;
            const Eigen::VectorXd um = dm / nm, uz = dz / nz;
            const Eigen::MatrixXd Pm = Pobs.block(ia, ia, dim, dim) + Pobs.block(ib, ib, dim, dim) -
                                       Pobs.block(ia, ib, dim, dim) - Pobs.block(ib, ia, dim, dim);
            const double var = um.dot(Pm * um) + uz.dot((Sp[a] + Sp[b]) * uz);
            const double e = nm - nz;
            ok[a][b] = ok[b][a] = e * e <= gate1 * var;
            if (bearing && ok[a][b])
            {
                // The pair's direction in the map against its direction seen from the robot's
                // heading; the heading's own variance keeps a drifted heading consistent.
                const Eigen::Vector2d nm_perp(-um[1], um[0]), nz_perp(-uz[1], uz[0]);
                const double var_b = P_th + nm_perp.dot(Pm * nm_perp) / (nm * nm) +
                                     nz_perp.dot((Sp[a] + Sp[b]) * nz_perp) / (nz * nz);
                const double eb =
                    wrapAngle(std::atan2(dm[1], dm[0]) - std::atan2(dz[1], dz[0]) - heading);
                ok[a][b] = ok[b][a] = eb * eb <= gate1 * var_b;
            }
        }
    // Largest mutually consistent subset: exhaustive for small m, greedy otherwise.
    std::vector<size_t> best;
    if (m <= kExhaustiveCoreSize)
    {
        for (uint32_t mask = 1; mask < (1u << m); ++mask)
        {
            if (static_cast<size_t>(__builtin_popcount(mask)) <= best.size()) continue;
            std::vector<size_t> set;
            bool good = true;
            for (size_t a = 0; a < m && good; ++a)
            {
                if (!(mask & (1u << a))) continue;
                for (size_t b : set) good = good && ok[a][b];
                set.push_back(a);
            }
            if (good) best = set;
        }
        return best;
    }
    std::vector<size_t> set(m);
    for (size_t k = 0; k < m; ++k) set[k] = k;
    while (set.size() > 1)
    {
        size_t worst = 0, worst_bad = 0;
        for (size_t i = 0; i < set.size(); ++i)
        {
            size_t bad = 0;
            for (size_t j : set) bad += !ok[set[i]][j];
            if (bad > worst_bad) worst_bad = bad, worst = i;
        }
        if (worst_bad == 0) break;
        set.erase(set.begin() + static_cast<std::ptrdiff_t>(worst));
    }
    return set;
}

int agreeingEvidence(LandmarkRecord& r, const Eigen::VectorXd& p_world, double agreement_m)
{
    const Eigen::VectorXd& pw = p_world;
    if (r.mismatch > 0 && r.ev_p.size() == pw.size() && (pw - r.ev_p).norm() <= agreement_m)
    {
        r.ev_p = (r.ev_p * r.mismatch + pw) / (r.mismatch + 1);
        ++r.mismatch;
    }
    else
    {
        r.mismatch = 1;
        r.ev_p = pw;
    }
    return r.mismatch;
}

bool countMiss(LandmarkRecord& r, int ev, const BackendParams& p)
{
    if (r.weak_miss == 0)
    {
        // Streak begins: judge the track record before this miss.
        const size_t att = r.attempts - (ev == 1 && r.key >= 0 ? 1 : 0);
        r.weak_reliable =
            att >= static_cast<size_t>(p.quality_min_attempts) &&
            static_cast<double>(r.hits) >= p.outgoing_weak_min_hit_ratio * static_cast<double>(att);
    }
    ++r.weak_miss;
    if (ev == 2)
        ++r.miss;
    else
        r.miss = 0;
    if (r.miss >= p.outgoing_evidence_steps ||
        (p.outgoing_weak_steps > 0 && r.weak_miss >= p.outgoing_weak_steps &&
         (p.outgoing_weak_min_hit_ratio <= 0 || r.weak_reliable)))
    {
        r.weak_miss = 0;
        return true;
    }
    return false;
}

bool onFloor(double z, double var_z, const BackendParams& p)
{
    if (!(p.static_floor_band_m > 0)) return false;
    const double gate = std::sqrt(core::chi2Quantile(p.gate_probability, 1) * std::max(0.0, var_z));
    return z < std::min(p.static_floor_band_m, gate);
}

bool RigidGroups::confirms(LandmarkId id, const Eigen::VectorXd& p_old,
                           const Eigen::VectorXd& p_new, size_t step, int min_group, int dim,
                           bool old_on_floor)
{
    if (dim == 3 && old_on_floor) return false;  // room structure (floor) does not move
    if (min_group <= 1) return true;
    const size_t win = static_cast<size_t>(p_.ingoing_group_window_steps);
    for (auto it = pending_moves_.begin(); it != pending_moves_.end();)
        it = step - it->second.step > win ? pending_moves_.erase(it) : std::next(it);
    pending_moves_[id] = PendingMove{p_old, p_new, step};
    // A rigid body keeps every mutual distance: the group is a clique of pairwise consistent
    // moves (greedy, in id order: deterministic), not a set of pairs with this landmark only.
    const auto consistent = [&](const PendingMove& a, const PendingMove& b)
    {
        const double d_old = (a.p_old - b.p_old).norm();
        if (!(d_old <= p_.ingoing_group_extent_m &&
              std::abs((a.p_new - b.p_new).norm() - d_old) <= p_.ingoing_group_tolerance_m))
            return false;
        // Things people move in a room stay upright (carried, pushed, turned about the
        // vertical): the height difference of two of their points is kept too. Without it a
        // pair is constrained by its distance alone.
        if (dim != 3) return true;
        const double dz_old = a.p_old[2] - b.p_old[2], dz_new = a.p_new[2] - b.p_new[2];
        return std::abs(dz_new - dz_old) <= p_.ingoing_group_tolerance_m;
    };
    const PendingMove& self = pending_moves_.at(id);
    std::vector<const PendingMove*> group{&self};
    for (const auto& [other, pm] : pending_moves_)
    {
        if (other == id) continue;
        bool ok = true;
        for (const PendingMove* g : group) ok = ok && consistent(*g, pm);
        if (ok) group.push_back(&pm);
    }
    return static_cast<int>(group.size()) >= min_group;
}

bool PoseConfirmation::confirmed(bool updated, size_t step, const BackendParams& p)
{
    if (updated) last_confirmed_step_ = step;
    const bool pose_confirmed =
        !p.relative_consistency ||
        (has_confirmed_ &&
         step - last_confirmed_step_ <= static_cast<size_t>(p.pose_confirmation_steps));
    has_confirmed_ = has_confirmed_ || updated;
    return pose_confirmed;
}

void ChangeDetector::configure(const BackendParams& p, const InnovationGates& gates, Policy policy)
{
    p_ = p;
    gates_ = gates;
    policy_ = policy;
    analyse_ = policy_ != Policy::Naive && policy_ != Policy::Gated;
    groups_.configure(p);
    pose_gate2_ = core::chi2Quantile(p.gate_probability, 3);
    pose_gate2_se3_ = core::chi2Quantile(p.gate_probability, 6);
}

std::vector<StaticVerdict> ChangeDetector::judge(const core::Step& step,
                                                 const std::vector<StaticObservation>& statics,
                                                 const StaticGate& gate, const LandmarkMap& map)
{
    const auto& act = gate.act;
    const size_t n_pass = gate.n_pass;
    // 3-D points: which pose the majority of the frame's matches supports (drift is not a move).
    by_consensus_ = analyse_ && map.model() == core::ObservationModel::Point3D;
    consensus_ = {};
    consensus_confirms_ = false;
    if (by_consensus_)
    {
        std::vector<ConsensusMatch> ms;
        ms.reserve(act.size());
        for (size_t k : act)
        {
            const auto& z = step.observations[statics[k].obs];
            const auto& r = map.at(statics[k].id);
            ConsensusMatch m;
            m.z = z.z.head<3>();
            m.R = z.R.topLeftCorner<3, 3>();
            m.l = map.filter().landmarkMean(r.key).head<3>();
            m.P_l = map.filter().landmarkCov(r.key).topLeftCorner<3, 3>();
            ms.push_back(m);
        }
        Eigen::Isometry3d T_rs;
        T_rs.matrix() =
            step.T_robot_sensor.getHomogeneousMatrixVal<mrpt::math::CMatrixDouble44>().asEigen();
        if (map.filter().poseKind() == PoseKind::Planar)
        {
            const Vec3 x = map.filter().robotMean();
            consensus_ = findPoseConsensus(x, T_rs, ms, ConsensusParams{}, step.index);
            if (consensus_.confirmed)
            {
                Vec3 d = consensus_.pose - x;
                d[2] = std::atan2(std::sin(d[2]), std::cos(d[2]));
                const Mat3 S = map.filter().robotCov() + consensus_.cov;
                consensus_confirms_ = d.dot(S.llt().solve(d)) <= pose_gate2_;
            }
        }
        else
        {
            const Pose3 x = map.filter().robotPose();
            consensus_ = findPoseConsensusSe3(x, T_rs, ms, ConsensusParams{}, step.index);
            if (consensus_.confirmed)
            {
                const Vec6 d = localSe3(x, consensus_.T);
                const Mat6 S = map.filter().robotCovariance() + consensus_.cov6;
                consensus_confirms_ = d.dot(S.llt().solve(d)) <= pose_gate2_se3_;
            }
        }
    }
    std::vector<bool> in_core(statics.size(), false);
    const bool use_core = analyse_ && !by_consensus_ && p_.relative_consistency &&
                          n_pass < act.size() && act.size() >= 2;
    size_t core_size = 0;
    if (use_core)
    {
        if (act.size() == statics.size())
        {
            const auto core =
                consistentCore(step, statics, map, p_.gate_probability, p_.core_bearing_test);
            for (size_t k : core) in_core[k] = true;
            core_size = core.size();
        }
        else
        {
            std::vector<StaticObservation> sub;
            for (size_t k : act) sub.push_back(statics[k]);
            const auto core =
                consistentCore(step, sub, map, p_.gate_probability, p_.core_bearing_test);
            for (size_t k : core) in_core[act[k]] = true;
            core_size = core.size();
        }
    }
    std::vector<StaticVerdict> v(statics.size());
    for (size_t i = 0; i < act.size(); ++i)
    {
        const size_t k = act[i];
        bool& accept = v[k].accept;
        bool& evidence = v[k].evidence;
        if (policy_ == Policy::Naive)
            accept = true, evidence = false;
        else if (policy_ == Policy::Gated)
            accept = gate.pass[k], evidence = false;  // a gate failure is an outlier, nothing more
        else if (by_consensus_)
        {
            // The individual gate decides the update; a failure is evidence of a move only when
            // the frame's majority confirms the filter's pose and this match is not part of it.
            accept = gate.pass[k];
            evidence = !gate.pass[k] && consensus_confirms_ && !consensus_.inlier[i];
        }
        else if (core_size >= 2)
            // A core of mutually consistent landmarks: its members update the filter even when
            // they fail the individual gate (the robot drifted: loop closure); the others moved.
            accept = in_core[k], evidence = !in_core[k];
        else
            // No core: the individual gate decides; a failure counts as evidence only when
            // another landmark of this step confirms the robot pose.
            accept = gate.pass[k],
            evidence = !gate.pass[k] && (n_pass > 0 || !p_.relative_consistency);
    }
    return v;
}

void ChangeDetector::countIngoing(const core::Step& step, const StepAssociation& a,
                                  const std::vector<StaticVerdict>& verdicts,
                                  const StaticGate& gate, StepObservations& obs, LandmarkMap& map,
                                  const VisibilityEvidence& vis)
{
    for (size_t k : gate.act)
    {
        if (verdicts[k].accept || !verdicts[k].evidence) continue;
        const auto& so = obs.statics[k];
        LandmarkRecord& r = map.at(so.id);
        const auto& z = step.observations[so.obs];
        if (!z.descriptor.empty() && r.n_acc < static_cast<size_t>(p_.prune_min_observations))
            continue;  // not confirmed yet: possibly created from a wrong match
        if (moveConfirmed(so.id, r, z, map.filter().landmarkMean(r.key),
                          map.filter().landmarkCov(r.key), a.by_descriptor, step, map, vis))
            obs.ingoing.emplace_back(so.id, so.obs);
    }
}

bool ChangeDetector::moveConfirmed(LandmarkId id, LandmarkRecord& r,
                                   const core::LandmarkObservation& z, const Eigen::VectorXd& l,
                                   const Eigen::MatrixXd& P_l, bool rigid, const core::Step& step,
                                   const LandmarkMap& map, const VisibilityEvidence& vis)
{
    if (p_.ingoing_old_place_check && vis.placeStillThere(l, P_l, r.last_R, step, map))
    {
        // Its old place is in view and still shows its surface: the landmark is still there,
        // this observation is of a look-alike (no move evidence).
        r.mismatch = 0;
        return false;
    }
    const int count = evidence(r, z, step, map);
    const bool group = !rigid || groups_.confirms(id, l, r.ev_p, step.index, p_.ingoing_min_group,
                                                  map.dim(), map.onFloor(l, P_l, p_));
    return count >= p_.evidence_steps && group;
}

void ChangeDetector::countParkedIngoing(const core::Step& step, const StepAssociation& a,
                                        StepObservations& obs, LandmarkMap& map,
                                        const VisibilityEvidence& vis)
{
    if (!analyse_ || !a.by_descriptor || !by_consensus_ || !consensus_confirms_) return;
    for (const auto& [id, i] : obs.parked_moved)
    {
        LandmarkRecord& r = map.at(id);
        if (r.n_acc < static_cast<size_t>(p_.prune_min_observations) ||
            r.last_P.rows() != map.dim())
            continue;
        if (moveConfirmed(id, r, step.observations[i], r.last_p, r.last_P, true, step, map, vis))
            obs.ingoing.emplace_back(id, i);
    }
}

void ChangeDetector::declareIngoing(const ObservationList& ingoing, const core::Step& step,
                                    LandmarkMap& map, std::vector<LandmarkId>& assoc) const
{
    for (const auto& [id, i] : ingoing)
    {
        map.declareIngoing(map.at(id), step.observations[i], step);
        assoc[i] = id;
    }
}

void ChangeDetector::declareRefound(const ObservationList& refound, const core::Step& step,
                                    LandmarkMap& map) const
{
    for (const auto& [id, i] : refound)
        map.declareRefound(map.at(id), step.observations[i], step, gates_[3]);
}

int ChangeDetector::evidence(LandmarkRecord& r, const core::LandmarkObservation& z,
                             const core::Step& step, const LandmarkMap& map)
{
    if (z.descriptor.empty()) return ++r.mismatch;
    const Eigen::VectorXd pw =
        map.filter().observeInverse(map.model(), z.z, step.T_robot_sensor, nullptr, nullptr);
    return agreeingEvidence(r, pw, p_.ingoing_agreement_m);
}

bool ChangeDetector::refoundConfirmed(LandmarkId id, LandmarkRecord& r,
                                      const core::LandmarkObservation& z, const core::Step& step,
                                      const LandmarkMap& map)
{
    // Descriptor matches can be wrong: a lost landmark is found again only when the matched
    // observations agree in position over evidence_steps steps.
    const int count = z.descriptor.empty() ? 0 : evidence(r, z, step, map);
    const int need = p_.refound_evidence_steps > 0 ? p_.refound_evidence_steps : p_.evidence_steps;
    const int min_group = p_.refound_min_group > 0 ? p_.refound_min_group : p_.ingoing_min_group;
    const bool group =
        !z.descriptor.empty() && groups_.confirms(id, r.last_p, r.ev_p, step.index, min_group,
                                                  map.dim(), map.onFloor(r.last_p, r.last_P, p_));
    return z.descriptor.empty() || (count >= need && group);
}

}  // namespace dekf::backend
