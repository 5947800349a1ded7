#include <dekf/backend/DynamicEkfBackend.h>
#include <dekf/core/Trajectory.h>
#include <mrpt/math/CMatrixDynamic.h>
#include <mrpt/slam/data_association.h>

#include <Eigen/Cholesky>
#include <cmath>
#include <set>

namespace dekf::backend
{
using core::LandmarkClass;
using core::LandmarkId;
using core::LandmarkState;

const char* toString(Policy p)
{
    switch (p)
    {
        case Policy::Dynamic:
            return "dynamic";
        case Policy::AsNew:
            return "as_new";
        case Policy::Ignore:
            return "ignore";
        case Policy::Naive:
            return "naive";
    }
    return "?";
}

Policy policyFromString(const std::string& s)
{
    if (s == "dynamic") return Policy::Dynamic;
    if (s == "as_new") return Policy::AsNew;
    if (s == "ignore") return Policy::Ignore;
    if (s == "naive") return Policy::Naive;
    throw std::invalid_argument("unknown policy '" + s + "'");
}

void BackendParams::load(const core::Config& cfg, const std::string& section)
{
    policy = cfg.getChoice(section, "policy", policy, {"dynamic", "as_new", "ignore", "naive"});
    association = cfg.getChoice(section, "association", association, {"nn", "jcbb"});
    DEKF_LOAD(cfg, section, *this, gate_probability);
    DEKF_LOAD(cfg, section, *this, new_landmark_probability);
    DEKF_LOAD(cfg, section, *this, evidence_steps);
    DEKF_LOAD(cfg, section, *this, outgoing_evidence_steps);
    DEKF_LOAD(cfg, section, *this, relative_consistency);
    DEKF_LOAD(cfg, section, *this, pose_confirmation_steps);
    if (pose_confirmation_steps < 0)
        cfg.fail(section, "pose_confirmation_steps", "violates pose_confirmation_steps >= 0");
    DEKF_LOAD(cfg, section, *this, dynamic_retire_steps);
    DEKF_LOAD(cfg, section, *this, initial_x_m);
    DEKF_LOAD(cfg, section, *this, initial_y_m);
    DEKF_LOAD(cfg, section, *this, initial_theta_deg);
    DEKF_LOAD(cfg, section, *this, initial_std_xy_m);
    DEKF_LOAD(cfg, section, *this, initial_std_theta_deg);
    visibility.load(cfg, section);
    // validate()
    if (!(gate_probability > 0 && gate_probability < 1))
        cfg.fail(section, "gate_probability", "violates 0 < gate_probability < 1");
    if (!(new_landmark_probability >= gate_probability && new_landmark_probability < 1))
        cfg.fail(section, "new_landmark_probability",
                 "violates gate_probability <= new_landmark_probability < 1");
    if (evidence_steps < 1) cfg.fail(section, "evidence_steps", "violates evidence_steps >= 1");
    if (outgoing_evidence_steps < 1)
        cfg.fail(section, "outgoing_evidence_steps", "violates outgoing_evidence_steps >= 1");
    if (dynamic_retire_steps < 0)
        cfg.fail(section, "dynamic_retire_steps", "violates dynamic_retire_steps >= 0");
    core::checkNonNegative(cfg, section, "initial_std_xy_m", initial_std_xy_m);
    core::checkNonNegative(cfg, section, "initial_std_theta_deg", initial_std_theta_deg);
}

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
    association_ = p.association == "nn" ? Association::NearestNeighbour : Association::Jcbb;
    for (int d = 1; d <= 3; ++d) gate2_[d] = core::chi2Quantile(p.gate_probability, d);
}

void DynamicEkfBackend::initialise(const core::Step& step)
{
    model_ = step.model;
    dim_ = landmarkDim(model_);
    main_ = EkfSlam(dim_);
    const double sxy = params_.initial_std_xy_m;
    const double sth = params_.initial_std_theta_deg * M_PI / 180.0;
    main_.reset(
        Vec3(params_.initial_x_m, params_.initial_y_m, params_.initial_theta_deg * M_PI / 180.0),
        Eigen::Vector3d(sxy * sxy, sxy * sxy, sth * sth).asDiagonal());
    initialised_ = true;
}

void DynamicEkfBackend::predict(const core::Motion& m)
{
    if (m.kind == core::Motion::Kind::PoseIncrement)
        main_.predictIncrement(m.delta, m.cov);
    else
    {
        if (!(m.wheel_base_m > 0))
            throw std::invalid_argument("backend: wheel motion with wheel base <= 0");
        main_.predictWheels(m.ds_right_m, m.ds_left_m, m.wheel_base_m, m.wheel_cov);
    }
}

void DynamicEkfBackend::setState(Record& r, LandmarkState s, const core::Step& step)
{
    if (r.state == s && s != LandmarkState::Ingoing) return;
    core::StateEvent e;
    e.stamp = step.stamp;
    e.step = step.index;
    e.id = r.id;
    e.from = r.state;
    e.to = s;
    events_.push_back(e);
    r.state = s;
}

void DynamicEkfBackend::addToMain(Record& r, const core::LandmarkObservation& z,
                                  const core::Step& step)
{
    r.key = next_key_++;
    main_.addLandmark(r.key, model_, z.z, z.R, step.T_robot_sensor);
    r.cls = LandmarkClass::Static;
    r.lost = false;
    r.has_filter = false;
}

void DynamicEkfBackend::removeFromMain(Record& r)
{
    if (r.key < 0) return;
    r.last_p = main_.landmarkMean(r.key);
    r.last_P = main_.landmarkCov(r.key);
    main_.removeLandmark(r.key);
    r.key = -1;
}

void DynamicEkfBackend::syncIndividual(Record& r) const
{
    // Approximation: the robot part comes from the main filter each step, and the
    // robot-landmark cross covariance of the individual filter is reset to zero.
    r.xf.head<kPoseDim>() = main_.robotMean();
    r.Pf.topLeftCorner<kPoseDim, kPoseDim>() = main_.robotCov();
    r.Pf.topRightCorner(kPoseDim, dim_).setZero();
    r.Pf.bottomLeftCorner(dim_, kPoseDim).setZero();
}

void DynamicEkfBackend::initIndividual(Record& r, const core::LandmarkObservation& z,
                                       const core::Step& step)
{
    Eigen::MatrixXd G_x, G_z;
    const Vec3 x = main_.robotMean();
    const Eigen::VectorXd l = inverseObservation(model_, x, z.z, step.T_robot_sensor, &G_x, &G_z);
    r.xf.resize(kPoseDim + dim_);
    r.Pf.setZero(kPoseDim + dim_, kPoseDim + dim_);
    r.xf.tail(dim_) = l;
    r.Pf.bottomRightCorner(dim_, dim_) =
        G_x * main_.robotCov() * G_x.transpose() + G_z * z.R * G_z.transpose();
    syncIndividual(r);
    r.has_filter = true;
    r.lost = false;
    r.mismatch = 0;
    r.miss = 0;
}

void DynamicEkfBackend::predictIndividual(const Record& r, const core::Step& step,
                                          const Eigen::MatrixXd& R, Eigen::VectorXd& z_hat,
                                          Eigen::MatrixXd& H, Eigen::MatrixXd& S) const
{
    Eigen::MatrixXd H_x, H_l;
    z_hat = predictObservation(model_, r.xf.head<kPoseDim>(), r.xf.tail(dim_), step.T_robot_sensor,
                               &H_x, &H_l);
    H.resize(dim_, kPoseDim + dim_);
    H << H_x, H_l;
    S = H * r.Pf * H.transpose() + R;
}

void DynamicEkfBackend::updateIndividual(Record& r, const core::LandmarkObservation& z,
                                         const core::Step& step)
{
    Eigen::VectorXd z_hat;
    Eigen::MatrixXd H, S;
    predictIndividual(r, step, z.R, z_hat, H, S);
    const Eigen::VectorXd nu = innovation(model_, z.z, z_hat);
    const Eigen::LLT<Eigen::MatrixXd> llt(S);
    if (llt.info() != Eigen::Success)
        throw NumericalError("individual filter of landmark " + std::to_string(r.id) +
                             ": S not SPD");
    const double d2 = nu.dot(llt.solve(nu));
    if (d2 > gate2_[dim_])
    {
        ++stats_.observations_gated;
        if (++r.mismatch >= params_.evidence_steps)
        {
            // Moved again: restart its filter at the new place.
            initIndividual(r, z, step);
            setState(r, LandmarkState::Ingoing, step);
        }
        return;
    }
    r.mismatch = 0;
    const Eigen::MatrixXd PHt = r.Pf * H.transpose();
    const Eigen::MatrixXd K = llt.solve(PHt.transpose()).transpose();
    r.xf += K * nu;
    r.Pf -= K * S * K.transpose();
    r.Pf = 0.5 * (r.Pf + r.Pf.transpose()).eval();
    // Only the landmark part is kept: the robot part is overwritten at the next sync.
}

void DynamicEkfBackend::declareIngoing(Record& r, const core::LandmarkObservation& z,
                                       const core::Step& step)
{
    removeFromMain(r);
    r.mismatch = 0;
    r.miss = 0;
    switch (policy_)
    {
        case Policy::Dynamic:
            r.cls = LandmarkClass::Dynamic;
            initIndividual(r, z, step);
            break;
        case Policy::AsNew:
            addToMain(r, z, step);
            break;
        case Policy::Ignore:
            r.cls = LandmarkClass::Dynamic;
            r.ignored = true;
            break;
        case Policy::Naive:
            throw std::logic_error("declareIngoing under policy naive");
    }
    setState(r, LandmarkState::Ingoing, step);
}

void DynamicEkfBackend::declareOutgoing(Record& r, const core::Step& step)
{
    if (r.key >= 0)
        removeFromMain(r);
    else if (r.has_filter)
    {
        r.last_p = r.xf.tail(dim_);
        r.last_P = r.Pf.bottomRightCorner(dim_, dim_);
    }
    r.mismatch = 0;
    r.miss = 0;
    r.has_filter = false;
    r.lost = true;
    if (policy_ == Policy::Ignore) r.ignored = true;
    // as_new keeps the class static: on re-observation it re-enters the main filter as new.
    if (policy_ != Policy::AsNew) r.cls = LandmarkClass::Dynamic;
    setState(r, LandmarkState::Outgoing, step);
}

std::vector<size_t> DynamicEkfBackend::consistentCore(const core::Step& step,
                                                      const std::vector<StaticObs>& obs) const
{
    // Pairwise test, independent of the robot pose: the distance between two landmarks in the
    // map against the distance between their observed positions in the sensor frame.
    const size_t m = obs.size();
    std::vector<Eigen::VectorXd> p(m);
    std::vector<Eigen::MatrixXd> Sp(m);
    for (size_t k = 0; k < m; ++k)
    {
        const auto& z = step.observations[obs[k].obs];
        if (model_ == core::ObservationModel::RangeBearing2D)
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
    const double gate1 = core::chi2Quantile(params_.gate_probability, 1);
    std::vector<std::vector<bool>> ok(m, std::vector<bool>(m, true));
    for (size_t a = 0; a < m; ++a)
        for (size_t b = a + 1; b < m; ++b)
        {
            const EkfSlam::Key ka = records_.at(obs[a].id).key, kb = records_.at(obs[b].id).key;
            const Eigen::Index oa = main_.landmarkOffset(main_.slotOf(ka));
            const Eigen::Index ob = main_.landmarkOffset(main_.slotOf(kb));
            const Eigen::VectorXd dm = main_.x().segment(oa, dim_) - main_.x().segment(ob, dim_);
            const Eigen::VectorXd dz = p[a] - p[b];
            const double nm = dm.norm(), nz = dz.norm();
            if (nm < 1e-6 || nz < 1e-6) continue;
            const Eigen::VectorXd um = dm / nm, uz = dz / nz;
            const Eigen::MatrixXd Pm =
                main_.P().block(oa, oa, dim_, dim_) + main_.P().block(ob, ob, dim_, dim_) -
                main_.P().block(oa, ob, dim_, dim_) - main_.P().block(ob, oa, dim_, dim_);
            const double var = um.dot(Pm * um) + uz.dot((Sp[a] + Sp[b]) * uz);
            const double e = nm - nz;
            ok[a][b] = ok[b][a] = e * e <= gate1 * var;
        }
    // Largest mutually consistent subset: exhaustive for small m, greedy otherwise.
    std::vector<size_t> best;
    if (m <= 12)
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

std::vector<LandmarkId> DynamicEkfBackend::associateWithoutIds(const core::Step& step)
{
    // Predictions of every static landmark inside the sensor's range, with their joint
    // covariance, associated by MRPT's NN or JCBB on the Mahalanobis distance.
    std::vector<LandmarkId> ids(step.observations.size(), core::kNoId);
    if (step.observations.empty()) return ids;
    const Eigen::MatrixXd R0 = step.observations.front().R;
    std::vector<const Record*> cand;
    std::vector<EkfSlam::Prediction> preds;
    for (const auto& [id, r] : records_)
    {
        if (r.key < 0) continue;
        auto p = main_.predict(r.key, model_, step.T_robot_sensor, R0);
        core::SensorFieldOfView wide = step.fov;
        wide.max_range_m *= 1.2;
        if (!insideFieldOfView(model_, p.z_hat, wide)) continue;
        cand.push_back(&r);
        preds.push_back(std::move(p));
    }
    const size_t M = step.observations.size(), N = preds.size();
    std::vector<bool> assigned(M, false);
    if (N > 0)
    {
        mrpt::math::CMatrixDouble Z(M, dim_), Y(N, dim_), Ycov(N * dim_, N * dim_);
        for (size_t i = 0; i < M; ++i)
            for (int k = 0; k < dim_; ++k) Z(i, k) = step.observations[i].z[k];
        // Joint covariance of the predictions: H P H^T with the full P, plus R on the diagonal.
        const Eigen::Index n = main_.stateSize();
        Eigen::MatrixXd H = Eigen::MatrixXd::Zero(static_cast<Eigen::Index>(N) * dim_, n);
        for (size_t j = 0; j < N; ++j)
        {
            const Eigen::Index row = static_cast<Eigen::Index>(j) * dim_;
            H.block(row, 0, dim_, kPoseDim) = preds[j].H_x;
            H.block(row, main_.landmarkOffset(main_.slotOf(preds[j].key)), dim_, dim_) =
                preds[j].H_l;
            for (int k = 0; k < dim_; ++k) Y(j, k) = preds[j].z_hat[k];
        }
        Eigen::MatrixXd C = H * main_.P() * H.transpose();
        for (size_t j = 0; j < N; ++j)
            C.block(static_cast<Eigen::Index>(j) * dim_, static_cast<Eigen::Index>(j) * dim_, dim_,
                    dim_) += R0;
        for (Eigen::Index a = 0; a < C.rows(); ++a)
            for (Eigen::Index b = 0; b < C.cols(); ++b) Ycov(a, b) = C(a, b);
        mrpt::slam::TDataAssociationResults res;
        mrpt::slam::data_association_full_covariance(
            Z, Y, Ycov, res,
            association_ == Association::Jcbb ? mrpt::slam::assocJCBB : mrpt::slam::assocNN,
            mrpt::slam::metricMaha, params_.gate_probability, false);
        for (const auto& [obs_idx, pred_idx] : res.associations)
        {
            ids[obs_idx] = cand[pred_idx]->id;
            assigned[obs_idx] = true;
        }
        // An observation compatible with some landmark (but not associated) is ambiguous: it
        // is neither used nor added, as MRPT's kf-slam does with its new-landmark threshold.
        const double new2 = core::chi2Quantile(params_.new_landmark_probability, dim_);
        for (size_t i = 0; i < M; ++i)
        {
            if (assigned[i]) continue;
            bool near = false;
            for (size_t j = 0; j < N && !near; ++j)
            {
                const Eigen::Index row = static_cast<Eigen::Index>(j) * dim_;
                const Eigen::MatrixXd S = C.block(row, row, dim_, dim_);
                const Eigen::VectorXd nu =
                    innovation(model_, step.observations[i].z, preds[j].z_hat);
                near = nu.dot(S.llt().solve(nu)) < new2;
            }
            if (near) ids[i] = -2;  // ambiguous: skip
        }
    }
    for (size_t i = 0; i < M; ++i)
        if (!assigned[i] && ids[i] == core::kNoId) ids[i] = next_internal_id_++;
    return ids;
}

void DynamicEkfBackend::process(const core::Step& step)
{
    if (!initialised_) initialise(step);
    if (step.model != model_)
        throw std::invalid_argument(
            step.source + ": observation model changed within a run (landmark dimension fixed)");
    for (const auto& m : step.motions) predict(m);
    main_.checkHealth("after prediction");
    if (!step.sensed) return;

    // Landmark IDs: from the observations, or by association.
    std::vector<LandmarkId> ids(step.observations.size());
    bool any_without = false;
    for (size_t i = 0; i < step.observations.size(); ++i)
    {
        ids[i] = step.observations[i].id;
        if (ids[i] == core::kNoId) any_without = true;
    }
    if (any_without)
    {
        const auto assoc = associateWithoutIds(step);
        for (size_t i = 0; i < ids.size(); ++i)
            if (ids[i] == core::kNoId) ids[i] = assoc[i];
    }

    std::vector<EkfSlam::Measurement> accepted;
    std::vector<std::pair<LandmarkId, size_t>> fresh;    // new landmarks (id, observation)
    std::vector<std::pair<LandmarkId, size_t>> dyn_obs;  // dynamic landmarks
    std::vector<std::pair<LandmarkId, size_t>> ingoing;  // static -> moved
    std::vector<std::pair<LandmarkId, size_t>> refound;  // lost -> observed again
    std::set<LandmarkId> seen;
    std::vector<StaticObs> statics;  // observations of landmarks in the main filter
    for (size_t i = 0; i < step.observations.size(); ++i)
    {
        const LandmarkId id = ids[i];
        if (id == -2) continue;
        const auto& z = step.observations[i];
        if (!seen.insert(id).second) continue;  // one observation per landmark and step
        auto it = records_.find(id);
        if (it == records_.end())
        {
            fresh.emplace_back(id, i);
            continue;
        }
        Record& r = it->second;
        r.last_seen = step.index;
        r.last_R = z.R;
        r.miss = 0;
        ++r.n_obs;
        if (r.ignored) continue;
        if (r.lost)
        {
            refound.emplace_back(id, i);
            continue;
        }
        if (r.has_filter)
        {
            dyn_obs.emplace_back(id, i);
            continue;
        }
        statics.push_back(
            StaticObs{id, i, main_.predict(r.key, model_, step.T_robot_sensor, z.R), {}});
    }

    // Decide which observations of static landmarks update the main filter (see the header:
    // the individual gate, and the relative-consistency core that tells a robot error, shared
    // by all landmarks in view, from a landmark that moved).
    std::vector<bool> pass(statics.size()), in_core(statics.size(), false);
    size_t n_pass = 0;
    for (size_t k = 0; k < statics.size(); ++k)
    {
        auto& so = statics[k];
        so.nu = innovation(model_, step.observations[so.obs].z, so.pred.z_hat);
        const double d2 = so.nu.dot(so.pred.S.llt().solve(so.nu));
        pass[k] = d2 <= gate2_[dim_];
        n_pass += pass[k];
    }
    const bool use_core = policy_ != Policy::Naive && params_.relative_consistency &&
                          n_pass < statics.size() && statics.size() >= 2;
    size_t core_size = 0;
    if (use_core)
    {
        const auto core = consistentCore(step, statics);
        for (size_t k : core) in_core[k] = true;
        core_size = core.size();
    }
    for (size_t k = 0; k < statics.size(); ++k)
    {
        auto& so = statics[k];
        Record& r = records_.at(so.id);
        const auto& z = step.observations[so.obs];
        bool accept, evidence;
        if (policy_ == Policy::Naive)
            accept = true, evidence = false;
        else if (core_size >= 2)
            // A core of mutually consistent landmarks: its members update the filter even when
            // they fail the individual gate (the robot drifted: loop closure); the others moved.
            accept = in_core[k], evidence = !in_core[k];
        else
            // No core: the individual gate decides; a failure counts as evidence only when
            // another landmark of this step confirms the robot pose.
            accept = pass[k], evidence = !pass[k] && (n_pass > 0 || !params_.relative_consistency);
        if (accept)
        {
            r.mismatch = 0;
            accepted.push_back(EkfSlam::Measurement{std::move(so.pred), std::move(so.nu), z.R});
            if (r.state != LandmarkState::Existing) setState(r, LandmarkState::Existing, step);
            continue;
        }
        ++stats_.observations_gated;
        if (evidence && ++r.mismatch >= params_.evidence_steps) ingoing.emplace_back(so.id, so.obs);
    }
    stats_.observations_used += accepted.size();
    main_.update(accepted);
    main_.checkHealth("after update");

    // Outgoing analysis: landmarks expected in view (predicted from the updated pose) but not
    // observed. Under naive there is no change detection.
    // A miss only counts when the robot pose is confirmed at this step by at least one accepted
    // observation (relative_consistency): with a drifted pose the expected set is wrong.
    if (!accepted.empty()) last_confirmed_step_ = step.index;
    const bool pose_confirmed =
        !params_.relative_consistency ||
        (has_confirmed_ &&
         step.index - last_confirmed_step_ <= static_cast<size_t>(params_.pose_confirmation_steps));
    has_confirmed_ = has_confirmed_ || !accepted.empty();
    if (policy_ != Policy::Naive && pose_confirmed)
    {
        for (auto& [id, r] : records_)
        {
            if (seen.count(id) || r.ignored || r.lost) continue;
            if (r.key < 0 && !r.has_filter) continue;
            // Cheap test on the mean first: most of the map is far outside the sensor's view.
            {
                const Eigen::VectorXd l = r.key >= 0 ? main_.landmarkMean(r.key) : r.xf.tail(dim_);
                const Eigen::VectorXd z0 = predictObservation(
                    model_, main_.robotMean(), l, step.T_robot_sensor, nullptr, nullptr);
                core::SensorFieldOfView wide = step.fov;
                wide.max_range_m = 1.5 * wide.max_range_m + 1.0;
                wide.fov_h_rad = std::min(2 * M_PI, wide.fov_h_rad + 0.5);
                wide.fov_v_rad = std::min(M_PI, wide.fov_v_rad + 0.5);
                if (!insideFieldOfView(model_, z0, wide))
                {
                    r.miss = 0;
                    continue;
                }
            }
            Eigen::VectorXd z_hat;
            Eigen::MatrixXd S;
            if (r.key >= 0)
            {
                const auto p = main_.predict(r.key, model_, step.T_robot_sensor, r.last_R);
                z_hat = p.z_hat;
                S = p.S;
            }
            else
            {
                syncIndividual(r);
                Eigen::MatrixXd H;
                predictIndividual(r, step, r.last_R, z_hat, H, S);
            }
            if (expectedVisible(model_, z_hat, S, step.fov, params_.visibility))
            {
                if (++r.miss >= params_.outgoing_evidence_steps) declareOutgoing(r, step);
            }
            else
                r.miss = 0;
        }
    }

    for (const auto& [id, i] : ingoing) declareIngoing(records_.at(id), step.observations[i], step);
    for (const auto& [id, i] : dyn_obs)
    {
        Record& r = records_.at(id);
        syncIndividual(r);
        updateIndividual(r, step.observations[i], step);
    }
    for (const auto& [id, i] : refound)
    {
        Record& r = records_.at(id);
        if (policy_ == Policy::Dynamic)
        {
            r.cls = LandmarkClass::Dynamic;
            initIndividual(r, step.observations[i], step);
        }
        else  // as_new: back into the main filter as a new landmark
            addToMain(r, step.observations[i], step);
        setState(r, LandmarkState::Ingoing, step);
    }
    std::vector<EkfSlam::NewLandmark> to_add;
    for (const auto& [id, i] : fresh)
    {
        Record r;
        r.id = id;
        r.n_obs = 1;
        r.last_seen = step.index;
        r.last_R = step.observations[i].R;
        r.key = next_key_++;
        r.cls = LandmarkClass::Static;
        to_add.push_back({r.key, step.observations[i].z, step.observations[i].R});
        Record& stored = records_.emplace(id, std::move(r)).first->second;
        core::StateEvent e;
        e.stamp = step.stamp;
        e.step = step.index;
        e.id = id;
        e.from = LandmarkState::New;
        e.to = LandmarkState::New;
        events_.push_back(e);
        stored.state = LandmarkState::New;
    }
    main_.addLandmarks(to_add, model_, step.T_robot_sensor);
    if (params_.dynamic_retire_steps > 0)
    {
        for (auto& [id, r] : records_)
            if (r.has_filter &&
                step.index - r.last_seen > static_cast<size_t>(params_.dynamic_retire_steps))
            {
                r.last_p = r.xf.tail(dim_);
                r.last_P = r.Pf.bottomRightCorner(dim_, dim_);
                r.has_filter = false;
                r.lost = true;
            }
    }
    main_.checkHealth("after landmark management");
}

core::RobotEstimate DynamicEkfBackend::robot() const
{
    core::RobotEstimate e;
    e.x = main_.robotMean();
    e.P = main_.robotCov();
    return e;
}

std::vector<core::LandmarkEstimate> DynamicEkfBackend::landmarks() const
{
    std::vector<core::LandmarkEstimate> out;
    for (const auto& [id, r] : records_)
    {
        core::LandmarkEstimate e;
        e.id = id;
        e.cls = r.cls;
        e.state = r.state;
        e.observations = r.n_obs;
        Eigen::VectorXd p;
        Eigen::MatrixXd P;
        if (r.key >= 0)
        {
            p = main_.landmarkMean(r.key);
            P = main_.landmarkCov(r.key);
        }
        else if (r.has_filter)
        {
            p = r.xf.tail(dim_);
            P = r.Pf.bottomRightCorner(dim_, dim_);
        }
        else
        {
            p = r.last_p;
            P = r.last_P;
            e.located = false;
        }
        if (p.size() == 0) continue;
        e.p_world.head(dim_) = p;
        e.cov.topLeftCorner(dim_, dim_) = P;
        out.push_back(e);
    }
    return out;
}

std::vector<core::StateEvent> DynamicEkfBackend::takeEvents()
{
    std::vector<core::StateEvent> e;
    e.swap(events_);
    return e;
}

core::BackendStats DynamicEkfBackend::stats() const
{
    core::BackendStats s = stats_;
    s.static_landmarks = main_.numLandmarks();
    s.dynamic_landmarks = 0;
    for (const auto& [id, r] : records_)
        if (r.cls == LandmarkClass::Dynamic) ++s.dynamic_landmarks;
    s.main_covariance_side = static_cast<size_t>(main_.stateSize());
    s.individual_covariance_side = static_cast<size_t>(kPoseDim + dim_);
    s.traditional_covariance_side =
        kPoseDim + (s.static_landmarks + s.dynamic_landmarks) * static_cast<size_t>(dim_);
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
