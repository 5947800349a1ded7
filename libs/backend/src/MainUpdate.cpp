#include <dekf/backend/MainUpdate.h>

#include <Eigen/Cholesky>

#include <algorithm>
#include <cmath>

namespace dekf::backend
{
Eigen::Vector3d sensorPoint(core::ObservationModel m, const Eigen::VectorXd& z_hat)
{
    if (m == core::ObservationModel::RangeBearing2D)
        return {z_hat[0] * std::cos(z_hat[1]), z_hat[0] * std::sin(z_hat[1]), 0.0};
    return z_hat.head<3>();
}

double decorrelationFactor(double decorrelation_m, const Eigen::Vector3d& now, bool has_last,
                           const Eigen::Vector3d& last)
{
    if (!(decorrelation_m > 0) || !has_last) return 1.0;
    const double d = (now - last).norm();
    if (d >= decorrelation_m) return 1.0;
    return std::min(kMaxDecorrelationInflation, decorrelation_m / std::max(d, 1e-12));
}

namespace
{
/// The sensor-to-landmark vector of the observation (or prediction) z in world axes: what
/// observation_decorrelation_m measures the change of view on. A turn on the spot leaves it
/// as it was (the same surface seen along the same ray); a step sideways changes it.
Eigen::Vector3d viewVector(const LandmarkMap& map, const core::Step& step, const Eigen::VectorXd& z)
{
    const Eigen::Matrix3d R_world_sensor =
        map.filter().robotPose().linear() * step.T_robot_sensor.getRotationMatrix().asEigen();
    return R_world_sensor * sensorPoint(map.model(), z);
}
}  // namespace

double viewChange(const LandmarkRecord& r, const LandmarkMap& map, const core::Step& step,
                  const Eigen::VectorXd& z_hat)
{
    return r.has_update_point ? (viewVector(map, step, z_hat) - r.update_point).norm() : 0.0;
}

double takeDecorrelationFactor(LandmarkRecord& r, const LandmarkMap& map, const core::Step& step,
                               const Eigen::VectorXd& z_hat, double decorrelation_m)
{
    const Eigen::Vector3d v = viewVector(map, step, z_hat);
    const double f = decorrelationFactor(decorrelation_m, v, r.has_update_point, r.update_point);
    r.update_point = v;
    r.has_update_point = true;
    return f;
}

double viewWanderVariance(double wander_m, double decorrelation_m, double view_change_m)
{
    if (!(wander_m > 0) || !(view_change_m > 0)) return 0.0;
    const double share = decorrelation_m > 0 ? std::min(1.0, view_change_m / decorrelation_m) : 1.0;
    return wander_m * wander_m * share;
}

double landmarkWanderVariance(const LandmarkRecord& r, const LandmarkMap& map,
                              const core::Step& step, const Eigen::VectorXd& z_hat, double wander_m,
                              double decorrelation_m)
{
    if (!(wander_m > 0)) return 0.0;
    return viewWanderVariance(wander_m, decorrelation_m, viewChange(r, map, step, z_hat));
}

Eigen::MatrixXd innovationCovarianceWith(const EkfSlam::Prediction& p, double landmark_variance)
{
    if (!(landmark_variance > 0)) return p.S;
    return p.S + landmark_variance * p.H_l * p.H_l.transpose();
}

void setUpdatePoint(LandmarkRecord& r, const LandmarkMap& map, const core::Step& step,
                    const Eigen::VectorXd& z)
{
    r.update_point = viewVector(map, step, z);
    r.has_update_point = true;
}

StaticGate gateStatics(const core::Step& step, std::vector<StaticObservation>& statics,
                       const LandmarkMap& map, const InnovationGates& gates, double wander_m,
                       double decorrelation_m)
{
    StaticGate g;
    g.pass.assign(statics.size(), false);
    g.active.assign(statics.size(), true);
    for (size_t k = 0; k < statics.size(); ++k)
    {
        auto& so = statics[k];
        so.nu = innovation(map.model(), step.observations[so.obs].z, so.pred.z_hat);
        so.wander_var = landmarkWanderVariance(map.at(so.id), map, step, so.pred.z_hat, wander_m,
                                               decorrelation_m);
        const Eigen::MatrixXd S = innovationCovarianceWith(so.pred, so.wander_var);
        const double d2 = so.nu.dot(S.llt().solve(so.nu));
        g.pass[k] = d2 <= gates[map.dim()];
        g.n_pass += g.pass[k];
    }
    for (size_t k = 0; k < statics.size(); ++k) g.act.push_back(k);
    return g;
}

std::vector<bool> heldAnchors(const core::Step& step, const std::vector<StaticVerdict>& verdicts,
                              const StaticGate& gate, const std::vector<StaticObservation>& statics,
                              const LandmarkMap& map, const BackendParams& p)
{
    std::vector<bool> held(statics.size(), false);
    if (p.anchor_quorum <= 0) return held;
    const EkfSlam& f = map.filter();
    const int pos_dim = f.positionDim();
    const double bound = p.anchor_sigma_ratio * p.anchor_sigma_ratio * f.robotPositionCov().trace();
    int anchors = 0;
    std::vector<size_t> new_views;
    for (size_t k : gate.act)
    {
        if (!verdicts[k].accept) continue;
        const LandmarkRecord& r = map.at(statics[k].id);
        if (!(f.landmarkCov(r.key).topLeftCorner(pos_dim, pos_dim).trace() < bound)) continue;
        ++anchors;
        if (!r.has_update_point ||
            viewChange(r, map, step, statics[k].pred.z_hat) >= p.observation_decorrelation_m)
            new_views.push_back(k);
    }
    if (anchors < p.anchor_quorum)
        for (size_t k : new_views) held[k] = true;
    return held;
}

std::vector<EkfSlam::Measurement> acceptStatics(const core::Step& step, const StepAssociation& a,
                                                const std::vector<StaticVerdict>& verdicts,
                                                const StaticGate& gate,
                                                std::vector<StaticObservation>& statics,
                                                LandmarkMap& map, const VisibilityEvidence& vis,
                                                const BackendParams& p, core::BackendStats& stats,
                                                std::vector<core::LandmarkId>& assoc)
{
    const std::vector<bool> held = heldAnchors(step, verdicts, gate, statics, map, p);
    std::vector<EkfSlam::Measurement> accepted;
    for (size_t k : gate.act)
    {
        auto& so = statics[k];
        if (!verdicts[k].accept)
        {
            ++stats.observations_gated;
            assoc[so.obs] = core::kNoId;  // associations() reports used observations only
            continue;
        }
        LandmarkRecord& r = map.at(so.id);
        const auto& z = step.observations[so.obs];
        r.mismatch = 0;
        vis.confirmed(r);
        if (held[k])
        {
            // Seen and consistent, but no update: its update point stays, so its next view
            // is still a new one.
            ++stats.observations_held;
            assoc[so.obs] = core::kNoId;
            continue;
        }
        if (z.size_px > 0 && z.z.size() == 3) r.size_depth = z.size_px * z.z[2];
        if (a.by_descriptor && !z.descriptor.empty()) learnDescriptor(r, z.descriptor, p);
        // Correlated re-observations (observation_decorrelation_m): the view's change since
        // the landmark's last accepted update decides how much of an observation is new.
        const double f =
            takeDecorrelationFactor(r, map, step, so.pred.z_hat, p.observation_decorrelation_m);
        // The landmark's point as this new view sees it (landmark_view_wander_m, the gate's
        // variance); update() forms S again from P, so the measurement sees the grown covariance.
        if (so.wander_var > 0) map.filter().addLandmarkVariance(r.key, so.wander_var);
        accepted.push_back(EkfSlam::Measurement{std::move(so.pred), std::move(so.nu),
                                                f == 1.0 ? z.R : Eigen::MatrixXd(f * z.R)});
        if (r.state != core::LandmarkState::Existing)
            map.setState(r, core::LandmarkState::Existing, step);
    }
    return accepted;
}

void updateMainFilter(EkfSlam& filter, const std::vector<EkfSlam::Measurement>& accepted,
                      const core::Step& step, core::ObservationModel model, int iterations,
                      core::BackendStats& stats)
{
    stats.observations_used += accepted.size();
    filter.updateIterated(accepted, model, step.T_robot_sensor, iterations);
    filter.checkHealth("after update");
}

}  // namespace dekf::backend
