#include <dekf/backend/DynamicEkfBackend.h>
#include <dekf/backend/MainUpdate.h>
#include <dekf/backend/Prediction.h>

#include <chrono>
#include <cmath>
#include <stdexcept>

namespace dekf::backend
{
using core::LandmarkClass;
using core::LandmarkId;

DynamicEkfBackend::DynamicEkfBackend()
{
    setParams(BackendParams{});
}

void DynamicEkfBackend::configure(const core::Config& cfg, const std::string& section)
{
    BackendParams p;
    p.load(cfg, section);
    setParams(p);
}

void DynamicEkfBackend::setParams(const BackendParams& p)
{
    params_ = p;
    policy_ = policyFromString(p.policy);
    pose_kind_ = p.pose == "se3" ? PoseKind::Se3 : PoseKind::Planar;
    se3_prediction_.configure(p.se3_prior_std_m_per_s, p.se3_prior_std_deg_per_s);
    gates_.set(p.gate_probability);
    map_.setPolicy(policy_);
    associator_.configure(p);
    detector_.configure(p, gates_, policy_);
    moved_.configure(p, gates_[3]);
    fov_evidence_.configure(p);
    depth_evidence_.configure(p);
    individual_.configure(p, gates_);
    manager_.configure(p);
}

void DynamicEkfBackend::initialise(const core::Step& step)
{
    const double sxy = params_.initial_std_xy_m;
    const double sth = params_.initial_std_theta_deg * M_PI / 180.0;
    if (pose_kind_ == PoseKind::Se3)
    {
        // The planar prior keys, level and at z = 0: the first pose defines the world.
        Mat6 P0 = Mat6::Zero();
        P0.diagonal() << sxy * sxy, sxy * sxy, sxy * sxy, sth * sth, sth * sth, sth * sth;
        map_.resetSe3(step.model,
                      poseFromPlanar(Vec3(params_.initial_x_m, params_.initial_y_m,
                                          params_.initial_theta_deg * M_PI / 180.0)),
                      P0);
        se3_prediction_.reset();
        initialised_ = true;
        return;
    }
    map_.reset(
        step.model,
        Vec3(params_.initial_x_m, params_.initial_y_m, params_.initial_theta_deg * M_PI / 180.0),
        Eigen::Vector3d(sxy * sxy, sxy * sxy, sth * sth).asDiagonal());
    map_.filter().setObservabilityConstrained(params_.jacobians == "observability_constrained");
    initialised_ = true;
}

core::StageSeconds DynamicEkfBackend::stageSeconds() const
{
    return {{"association", t_assoc_s_}, {"filter", t_filter_s_}};
}

void DynamicEkfBackend::process(const core::Step& step)
{
    using Clock = std::chrono::steady_clock;
    const auto t0 = Clock::now();
    if (!initialised_) initialise(step);
    if (step.model != map_.model())
        throw std::invalid_argument(
            step.source + ": observation model changed within a run (landmark dimension fixed)");
    if (pose_kind_ == PoseKind::Planar)
        predictMotions(map_.filter(), step.motions);
    else
        switch (se3_prediction_.predict(map_.filter(), step))
        {
            case Se3MotionUsed::Velocity:
                ++stats_.motion_prior_steps;
                break;
            case Se3MotionUsed::Planar:
                ++stats_.motion_planar_steps;
                break;
            default:
                break;
        }
    // se3: the floor is found in the map, not assumed at z = 0 (GroundPlane.h).
    if (pose_kind_ == PoseKind::Se3 && step.sensed) map_.updateGround(gates_[1], step.index);
    const size_t M = step.observations.size();
    assoc_.assign(step.sensed ? M : 0, core::kNoId);
    if (!step.sensed)
    {
        t_filter_s_ += std::chrono::duration<double>(Clock::now() - t0).count();
        return;
    }
    stats_.observations_seen += M;

    // Association: a landmark per observation, then the observations by what it is.
    const auto ta = Clock::now();
    const StepAssociation a = associator_.associate(step, map_);
    const double t_assoc = std::chrono::duration<double>(Clock::now() - ta).count();
    StepObservations obs = sortObservations(step, a, map_, detector_, gates_, stats_, assoc_);
    // The expected set the step's data supports: its depth image, or the field of view.
    VisibilityEvidence& vis = DepthImageEvidence::usable(step, map_.model())
                                  ? static_cast<VisibilityEvidence&>(depth_evidence_)
                                  : fov_evidence_;
    vis.beginStep(step, map_);

    // Main-filter update: the gate, the selection under the cap, the verdicts of the change
    // detection (which failures are moves), the joint update.
    StaticGate gate = gateStatics(step, obs.statics, map_, gates_, params_.landmark_view_wander_m,
                                  params_.observation_decorrelation_m);
    const size_t n_matched_ok = gate.n_pass + obs.dynamic.size() + obs.refound.size();
    selectForUpdate(step, obs.statics, static_cast<size_t>(params_.max_updates_per_step), gate);
    const auto verdicts = detector_.judge(step, obs.statics, gate, map_);
    const auto accepted =
        acceptStatics(step, a, verdicts, gate, obs.statics, map_, vis, params_, stats_, assoc_);
    detector_.countIngoing(step, a, verdicts, gate, obs, map_, vis);
    detector_.countParkedIngoing(step, a, obs, map_, vis);
    if (detector_.analyses() && params_.moved_object_search)
        moved_.search(step, a, assoc_, detector_.consensusConfirms(), obs, map_, vis);
    updateMainFilter(map_.filter(), accepted, step, map_.model(), params_.update_iterations,
                     stats_);

    // Change detection, outgoing: landmarks expected in view (from the updated pose) but not
    // observed, while the pose is confirmed. Under naive there is no change detection; under
    // gated only the map-management bookkeeping.
    const bool pose_confirmed = detector_.poseConfirmed(!accepted.empty(), step.index);
    if (policy_ != Policy::Naive && pose_confirmed)
        vis.outgoing(step, map_, obs.seen, detector_.analyses());
    manager_.confirmLeftOut(obs.statics, gate, map_, vis, assoc_);
    detector_.declareIngoing(obs.ingoing, step, map_, assoc_);

    // Individual filters, then the map: re-entries, new landmarks, retirement, pruning, bound.
    individual_.update(obs.dynamic, step, a, map_, detector_, stats_, assoc_);
    manager_.unpark(obs.unpark, step, map_);
    detector_.declareRefound(obs.refound, step, map_);
    if (a.by_descriptor) manager_.selectNew(step, n_matched_ok, obs, map_, assoc_);
    manager_.createNew(obs.fresh, step, map_, stats_);
    individual_.retire(step, map_);
    manager_.pruneAndForget(step, map_);
    manager_.enforceBound(obs.seen, step, map_);
    map_.filter().checkHealth("after landmark management");
    t_assoc_s_ += t_assoc;
    t_filter_s_ += std::chrono::duration<double>(Clock::now() - t0).count() - t_assoc;
}

core::RobotEstimate DynamicEkfBackend::robot() const
{
    core::RobotEstimate e;
    const EkfSlam& f = map_.filter();
    if (f.poseKind() == PoseKind::Planar)
    {
        e.x = f.robotMean();
        e.P = f.robotCov();
        return e;
    }
    e.full = true;
    e.T = f.robotPose();
    e.P6 = f.robotCovariance();
    const Eigen::Matrix3d& R = e.T.linear();
    e.x = planarFromPose(e.T);
    // (x, y, yaw) to first order: yaw moves by the world-z component of R delta_theta.
    Eigen::Matrix<double, 3, 6> J = Eigen::Matrix<double, 3, 6>::Zero();
    J(0, 0) = J(1, 1) = 1;
    J.block<1, 3>(2, 3) = R.row(2);
    e.P = J * e.P6 * J.transpose();
    const GroundPlane& g = map_.ground();
    e.has_floor = g.known();
    e.up = g.known() ? g.normal() : Eigen::Vector3d(R.col(2));
    e.floor_offset = g.known() ? g.offset() : 0.0;
    return e;
}

std::vector<core::LandmarkEstimate> DynamicEkfBackend::landmarks() const
{
    return estimates(nullptr);
}

std::vector<core::LandmarkEstimate> DynamicEkfBackend::landmarksOfClass(
    core::LandmarkClass cls) const
{
    return estimates(&cls);
}

std::vector<core::LandmarkEstimate> DynamicEkfBackend::estimates(
    const core::LandmarkClass* only) const
{
    const EkfSlam& main = map_.filter();
    const int dim = map_.dim();
    std::vector<core::LandmarkEstimate> out;
    for (const auto& [id, r] : map_.records())
    {
        if (only && r.cls != *only) continue;
        core::LandmarkEstimate e;
        e.id = id;
        e.cls = r.cls;
        e.state = r.state;
        e.observations = r.n_obs;
        e.accepted = r.n_acc;
        Eigen::VectorXd p;
        Eigen::MatrixXd P;
        if (r.key >= 0)
        {
            p = main.landmarkMean(r.key);
            P = main.landmarkCov(r.key);
        }
        else if (r.has_filter)
        {
            p = main.landmarkMean(r.fkey);
            P = main.landmarkCov(r.fkey);
        }
        else
        {
            p = r.last_p;
            P = r.last_P;
            e.located = r.parked;  // a parked landmark is a (frozen) map point
        }
        if (p.size() == 0) continue;
        e.first_step = r.first_step;
        e.last_seen_step = r.last_seen;
        e.has_old_place = r.has_old_place && r.p_old.size() == dim;
        if (e.has_old_place) e.p_old.head(dim) = r.p_old;
        e.p_world.head(dim) = p;
        e.cov.topLeftCorner(dim, dim) = P;
        out.push_back(e);
    }
    return out;
}

std::vector<core::StateEvent> DynamicEkfBackend::takeEvents()
{
    return map_.takeEvents();
}

core::BackendStats DynamicEkfBackend::stats() const
{
    core::BackendStats s = stats_;
    s.landmarks_pruned = manager_.pruned();
    s.landmarks_evicted = manager_.evicted();
    s.static_landmarks = map_.filter().numLandmarks() - map_.filter().numConsider();
    s.dynamic_landmarks = 0;
    for (const auto& [id, r] : map_.records())
        if (r.cls == LandmarkClass::Dynamic) ++s.dynamic_landmarks;
    const size_t pd = static_cast<size_t>(map_.filter().poseDim());
    s.main_covariance_side = pd + s.static_landmarks * static_cast<size_t>(map_.dim());
    s.held_covariance_side = static_cast<size_t>(map_.filter().stateSize());
    s.individual_filters = map_.filter().numConsider();
    s.linearisation_resets = map_.filter().observabilityReanchors();
    s.full_pose = map_.filter().poseKind() == PoseKind::Se3;
    s.individual_covariance_side = pd + static_cast<size_t>(map_.dim());
    s.traditional_covariance_side =
        pd + (s.static_landmarks + s.dynamic_landmarks) * static_cast<size_t>(map_.dim());
    return s;
}

namespace
{
const core::Registrar<core::Backend> kRegisterEkf(core::backendRegistry(), "ekf",
                                                  [] {
                                                      return std::make_unique<DynamicEkfBackend>();
                                                  });
}

}  // namespace dekf::backend
