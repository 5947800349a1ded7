#include <dekf/backend/DynamicEkfBackend.h>
#include <dekf/core/Trajectory.h>
#include <mrpt/math/CMatrixDynamic.h>
#include <mrpt/slam/data_association.h>

#include <Eigen/Cholesky>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <numeric>
#include <set>
#include <stdexcept>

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
        case Policy::Gated:
            return "gated";
    }
    return "?";
}

Policy policyFromString(const std::string& s)
{
    if (s == "dynamic") return Policy::Dynamic;
    if (s == "as_new") return Policy::AsNew;
    if (s == "ignore") return Policy::Ignore;
    if (s == "naive") return Policy::Naive;
    if (s == "gated") return Policy::Gated;
    throw std::invalid_argument("unknown policy '" + s + "'");
}

void BackendParams::load(const core::Config& cfg, const std::string& section)
{
    policy =
        cfg.getChoice(section, "policy", policy, {"dynamic", "as_new", "ignore", "naive", "gated"});
    association = cfg.getChoice(section, "association", association, {"nn", "jcbb", "descriptor"});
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
    DEKF_LOAD(cfg, section, *this, descriptor_ratio);
    DEKF_LOAD(cfg, section, *this, descriptor_max_distance);
    DEKF_LOAD(cfg, section, *this, descriptors_per_landmark);
    DEKF_LOAD(cfg, section, *this, descriptor_new_view_distance);
    DEKF_LOAD(cfg, section, *this, ingoing_agreement_m);
    DEKF_LOAD(cfg, section, *this, guided_radius_m);
    DEKF_LOAD(cfg, section, *this, ingoing_min_group);
    DEKF_LOAD(cfg, section, *this, refound_evidence_steps);
    DEKF_LOAD(cfg, section, *this, refound_min_group);
    DEKF_LOAD(cfg, section, *this, ingoing_old_place_check);
    DEKF_LOAD(cfg, section, *this, ingoing_group_extent_m);
    DEKF_LOAD(cfg, section, *this, ingoing_group_tolerance_m);
    DEKF_LOAD(cfg, section, *this, ingoing_group_window_steps);
    DEKF_LOAD(cfg, section, *this, static_floor_band_m);
    DEKF_LOAD(cfg, section, *this, max_updates_per_step);
    DEKF_LOAD(cfg, section, *this, max_new_per_step);
    DEKF_LOAD(cfg, section, *this, max_landmarks);
    DEKF_LOAD(cfg, section, *this, target_matched_per_step);
    DEKF_LOAD(cfg, section, *this, evict_when_full);
    DEKF_LOAD(cfg, section, *this, quality_min_ratio);
    DEKF_LOAD(cfg, section, *this, depth_min_valid_fraction);
    core::checkRange(cfg, section, "depth_min_valid_fraction", depth_min_valid_fraction, 0, 1);
    DEKF_LOAD(cfg, section, *this, quality_min_attempts);
    core::checkRange(cfg, section, "quality_min_ratio", quality_min_ratio, 0, 1);
    if (quality_min_attempts < 1)
        cfg.fail(section, "quality_min_attempts", "violates quality_min_attempts >= 1");
    DEKF_LOAD(cfg, section, *this, prune_min_observations);
    DEKF_LOAD(cfg, section, *this, prune_window_steps);
    DEKF_LOAD(cfg, section, *this, forget_lost_steps);
    DEKF_LOAD(cfg, section, *this, image_margin_px);
    DEKF_LOAD(cfg, section, *this, depth_window_px);
    DEKF_LOAD(cfg, section, *this, depth_margin_sigma);
    DEKF_LOAD(cfg, section, *this, depth_margin_m);
    DEKF_LOAD(cfg, section, *this, outgoing_weak_steps);
    DEKF_LOAD(cfg, section, *this, outgoing_weak_min_hit_ratio);
    DEKF_LOAD(cfg, section, *this, outgoing_weak_view_distance_m);
    DEKF_LOAD(cfg, section, *this, outgoing_weak_appearance);
    core::checkNonNegative(cfg, section, "outgoing_weak_view_distance_m",
                           outgoing_weak_view_distance_m);
    core::checkRange(cfg, section, "outgoing_weak_min_hit_ratio", outgoing_weak_min_hit_ratio, 0,
                     1);
    if (!(descriptor_ratio > 0 && descriptor_ratio <= 1))
        cfg.fail(section, "descriptor_ratio", "violates 0 < descriptor_ratio <= 1");
    if (!(descriptor_max_distance > 0))
        cfg.fail(section, "descriptor_max_distance", "violates descriptor_max_distance > 0");
    if (descriptors_per_landmark < 1)
        cfg.fail(section, "descriptors_per_landmark", "violates descriptors_per_landmark >= 1");
    core::checkNonNegative(cfg, section, "descriptor_new_view_distance",
                           descriptor_new_view_distance);
    if (ingoing_min_group < 1)
        cfg.fail(section, "ingoing_min_group", "violates ingoing_min_group >= 1");
    if (refound_evidence_steps < 0)
        cfg.fail(section, "refound_evidence_steps", "violates refound_evidence_steps >= 0");
    if (refound_min_group < 0)
        cfg.fail(section, "refound_min_group", "violates refound_min_group >= 0");
    if (!(ingoing_group_extent_m > 0))
        cfg.fail(section, "ingoing_group_extent_m", "violates ingoing_group_extent_m > 0");
    if (!(ingoing_group_tolerance_m > 0))
        cfg.fail(section, "ingoing_group_tolerance_m", "violates ingoing_group_tolerance_m > 0");
    if (ingoing_group_window_steps < 0)
        cfg.fail(section, "ingoing_group_window_steps", "violates ingoing_group_window_steps >= 0");
    core::checkNonNegative(cfg, section, "static_floor_band_m", static_floor_band_m);
    core::checkNonNegative(cfg, section, "guided_radius_m", guided_radius_m);
    if (!(ingoing_agreement_m > 0))
        cfg.fail(section, "ingoing_agreement_m", "violates ingoing_agreement_m > 0");
    for (const auto& [key, v] :
         {std::pair<const char*, int>{"max_updates_per_step", max_updates_per_step},
          {"max_new_per_step", max_new_per_step},
          {"max_landmarks", max_landmarks},
          {"target_matched_per_step", target_matched_per_step},
          {"prune_min_observations", prune_min_observations},
          {"forget_lost_steps", forget_lost_steps},
          {"depth_window_px", depth_window_px},
          {"outgoing_weak_steps", outgoing_weak_steps}})
        if (v < 0) cfg.fail(section, key, std::string("violates ") + key + " >= 0");
    if (prune_window_steps < 1)
        cfg.fail(section, "prune_window_steps", "violates prune_window_steps >= 1");
    core::checkNonNegative(cfg, section, "image_margin_px", image_margin_px);
    core::checkNonNegative(cfg, section, "depth_margin_sigma", depth_margin_sigma);
    core::checkNonNegative(cfg, section, "depth_margin_m", depth_margin_m);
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
    association_ = p.association == "nn"           ? Association::NearestNeighbour
                   : p.association == "descriptor" ? Association::Descriptor
                                                   : Association::Jcbb;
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
    if (r.cls == LandmarkClass::Static)
    {
        r.has_old_place = true;
        r.p_old = r.last_p;
    }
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

bool DynamicEkfBackend::updateIndividual(Record& r, const core::LandmarkObservation& z,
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
        const int count = z.descriptor.empty() ? ++r.mismatch : agreeingEvidence(r, z, step);
        // Every agreeing observation joins the pending moves (a partner of a rigid group need
        // not have reached evidence_steps itself); the landmark itself must have.
        const bool group =
            z.descriptor.empty() || ingoingGroupConfirms(r.id, r.xf.tail(dim_), r.ev_p, step.index,
                                                         params_.ingoing_min_group);
        if (count >= params_.evidence_steps && group)
        {
            // Moved again: restart its filter at the new place.
            initIndividual(r, z, step);
            setState(r, LandmarkState::Ingoing, step);
        }
        return false;
    }
    r.mismatch = 0;
    const Eigen::MatrixXd PHt = r.Pf * H.transpose();
    const Eigen::MatrixXd K = llt.solve(PHt.transpose()).transpose();
    r.xf += K * nu;
    r.Pf -= K * S * K.transpose();
    r.Pf = 0.5 * (r.Pf + r.Pf.transpose()).eval();
    // Only the landmark part is kept: the robot part is overwritten at the next sync.
    return true;
}

bool DynamicEkfBackend::ingoingGroupConfirms(LandmarkId id, const Eigen::VectorXd& p_old,
                                             const Eigen::VectorXd& p_new, size_t step,
                                             int min_group)
{
    if (params_.static_floor_band_m > 0 && dim_ == 3 && p_old[2] < params_.static_floor_band_m)
        return false;  // room structure (floor) does not move
    if (min_group <= 1) return true;
    const size_t win = static_cast<size_t>(params_.ingoing_group_window_steps);
    for (auto it = pending_moves_.begin(); it != pending_moves_.end();)
        it = step - it->second.step > win ? pending_moves_.erase(it) : std::next(it);
    pending_moves_[id] = PendingMove{p_old, p_new, step};
    // A rigid body keeps every mutual distance: the group is a clique of pairwise consistent
    // moves (greedy, in id order: deterministic), not a set of pairs with this landmark only.
    const auto consistent = [&](const PendingMove& a, const PendingMove& b)
    {
        const double d_old = (a.p_old - b.p_old).norm();
        if (!(d_old <= params_.ingoing_group_extent_m &&
              std::abs((a.p_new - b.p_new).norm() - d_old) <= params_.ingoing_group_tolerance_m))
            return false;
        // Things people move in a room stay upright (carried, pushed, turned about the
        // vertical): the height difference of two of their points is kept too. Without it a
        // pair is constrained by its distance alone.
        if (dim_ != 3) return true;
        const double dz_old = a.p_old[2] - b.p_old[2], dz_new = a.p_new[2] - b.p_new[2];
        return std::abs(dz_new - dz_old) <= params_.ingoing_group_tolerance_m;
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
        case Policy::Gated:
            throw std::logic_error("declareIngoing without landmark state analysis");
    }
    setState(r, LandmarkState::Ingoing, step);
}

void DynamicEkfBackend::declareOutgoing(Record& r, const core::Step& step)
{
    if (r.key >= 0)
        removeFromMain(r);
    else if (r.parked)
    {
        r.parked = false;
        r.has_old_place = true;
        r.p_old = r.last_p;
    }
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

std::vector<LandmarkId> DynamicEkfBackend::associateByDescriptor(const core::Step& step,
                                                                 std::vector<double>& dist)
{
    // Brute force over every known landmark's kept views (static, dynamic and lost ones: a
    // landmark found again elsewhere must match globally), as one float matrix product.
    const size_t M = step.observations.size();
    std::vector<LandmarkId> ids(M, core::kNoId);
    dist.assign(M, std::numeric_limits<double>::infinity());
    Eigen::Index dd = -1;
    for (size_t i = 0; i < M; ++i)
    {
        const auto& z = step.observations[i];
        if (z.id != core::kNoId) continue;
        if (z.descriptor.empty())
            throw std::runtime_error(step.source + ": observation " + std::to_string(i) +
                                     " has neither a landmark ID nor a descriptor (backend "
                                     "association = descriptor)");
        if (dd < 0) dd = static_cast<Eigen::Index>(z.descriptor.size());
        if (static_cast<Eigen::Index>(z.descriptor.size()) != dd)
            throw std::runtime_error(
                step.source + ": observation " + std::to_string(i) + " has a descriptor of size " +
                std::to_string(z.descriptor.size()) + ", expected " + std::to_string(dd));
        for (float v : z.descriptor)
            if (!std::isfinite(v))
                throw std::runtime_error(step.source + ": observation " + std::to_string(i) +
                                         " has a non-finite descriptor value");
    }
    if (dd < 0) return ids;
    std::vector<const Record*> owner;
    std::vector<LandmarkId> owner_id;
    size_t rows = 0;
    for (const auto& [id, r] : records_)
        if (!r.ignored && !r.desc.empty()) rows += r.desc.size();
    Eigen::MatrixXf D(static_cast<Eigen::Index>(rows), dd);
    std::vector<int> row_lm;
    row_lm.reserve(rows);
    Eigen::Index row = 0;
    for (const auto& [id, r] : records_)
    {
        if (r.ignored || r.desc.empty()) continue;
        for (const auto& d : r.desc)
        {
            if (static_cast<Eigen::Index>(d.size()) != dd)
                throw std::runtime_error(step.source + ": descriptor size " + std::to_string(dd) +
                                         " differs from the map's (" + std::to_string(d.size()) +
                                         ")");
            D.row(row++) = Eigen::Map<const Eigen::RowVectorXf>(d.data(), dd);
            row_lm.push_back(static_cast<int>(owner_id.size()));
        }
        owner_id.push_back(id);
    }
    std::vector<size_t> qi;
    for (size_t i = 0; i < M; ++i)
        if (step.observations[i].id == core::kNoId) qi.push_back(i);
    Eigen::MatrixXf Q(static_cast<Eigen::Index>(qi.size()), dd);
    for (size_t k = 0; k < qi.size(); ++k)
        Q.row(static_cast<Eigen::Index>(k)) =
            Eigen::Map<const Eigen::RowVectorXf>(step.observations[qi[k]].descriptor.data(), dd);
    struct Cand
    {
        double d;
        size_t obs;
        int lm;
    };
    std::vector<Cand> cands;
    std::vector<bool> lm_taken(owner_id.size(), false);  // landmarks of the guided stage
    const double ratio = params_.descriptor_ratio, dmax = params_.descriptor_max_distance;
    if (rows > 0)
    {
        const Eigen::VectorXf qn = Q.rowwise().squaredNorm();
        const Eigen::RowVectorXf dn = D.rowwise().squaredNorm().transpose();
        Eigen::MatrixXf G = -2.0f * (Q * D.transpose());
        G.colwise() += qn;
        G.rowwise() += dn;
        // Scanned per observation below: one contiguous column per observation (exact copy).
        const Eigen::MatrixXf Gt = G.transpose();
        // Guided stage (guided_radius_m > 0): near located landmarks first.
        std::vector<bool> guided_done(qi.size(), false);
        if (params_.guided_radius_m > 0)
        {
            std::vector<Eigen::VectorXd> lp(owner_id.size());
            std::vector<char> located(owner_id.size(), 0);
            for (size_t o = 0; o < owner_id.size(); ++o)
            {
                const Record& r = records_.at(owner_id[o]);
                if (r.key >= 0)
                    lp[o] = main_.landmarkMean(r.key), located[o] = 1;
                else if (r.has_filter)
                    lp[o] = r.xf.tail(dim_), located[o] = 1;
            }
            // Per observation the landmark views' minimum distance, for the near landmarks.
            std::vector<Cand> near;
            const double r2 = params_.guided_radius_m * params_.guided_radius_m;
            for (size_t k = 0; k < qi.size(); ++k)
            {
                const Eigen::VectorXd pw =
                    inverseObservation(model_, main_.robotMean(), step.observations[qi[k]].z,
                                       step.T_robot_sensor, nullptr, nullptr);
                std::vector<double> dmin(owner_id.size(), std::numeric_limits<double>::infinity());
                for (Eigen::Index j = 0; j < Gt.rows(); ++j)
                {
                    const int lm = row_lm[static_cast<size_t>(j)];
                    if (!located[static_cast<size_t>(lm)]) continue;
                    dmin[static_cast<size_t>(lm)] =
                        std::min(dmin[static_cast<size_t>(lm)],
                                 static_cast<double>(Gt(j, static_cast<Eigen::Index>(k))));
                }
                for (size_t o = 0; o < owner_id.size(); ++o)
                {
                    if (!located[o] || !std::isfinite(dmin[o])) continue;
                    if ((lp[o] - pw).squaredNorm() > r2) continue;
                    const double d = std::sqrt(std::max(0.0, dmin[o]));
                    if (d <= dmax) near.push_back({d, k, static_cast<int>(o)});
                }
            }
            std::sort(near.begin(), near.end(),
                      [](const Cand& a, const Cand& b) {
                          return a.d < b.d ||
                                 (a.d == b.d && (a.obs < b.obs || (a.obs == b.obs && a.lm < b.lm)));
                      });
            for (const auto& c : near)
            {
                if (guided_done[c.obs] || lm_taken[static_cast<size_t>(c.lm)]) continue;
                guided_done[c.obs] = true;
                lm_taken[static_cast<size_t>(c.lm)] = true;
                ids[qi[c.obs]] = owner_id[static_cast<size_t>(c.lm)];
                dist[qi[c.obs]] = c.d;
            }
        }
        for (size_t k = 0; k < qi.size(); ++k)
        {
            if (guided_done[k]) continue;
            // Nearest and second nearest distinct landmark (min over its views).
            double b1 = std::numeric_limits<double>::infinity(), b2 = b1;
            int l1 = -1, cur = -1;
            double cur_min = b1;
            auto flush = [&]
            {
                if (cur < 0) return;
                if (cur_min < b1)
                    b2 = b1, b1 = cur_min, l1 = cur;
                else if (cur_min < b2)
                    b2 = cur_min;
            };
            for (Eigen::Index j = 0; j < Gt.rows(); ++j)
            {
                const int lm = row_lm[static_cast<size_t>(j)];
                if (lm != cur)
                {
                    flush();
                    cur = lm;
                    cur_min = std::numeric_limits<double>::infinity();
                }
                cur_min =
                    std::min(cur_min, static_cast<double>(Gt(j, static_cast<Eigen::Index>(k))));
            }
            flush();
            const double d1 = std::sqrt(std::max(0.0, b1));
            const double d2 = std::sqrt(std::max(0.0, b2));
            const size_t i = qi[k];
            dist[i] = d1;
            if (l1 < 0 || d1 > dmax) continue;  // new landmark
            if (std::isfinite(b2) && !(d1 < ratio * d2))
            {
                ids[i] = -2;  // ambiguous: dropped
                continue;
            }
            cands.push_back({d1, i, l1});
        }
    }
    // One observation per landmark: greedy by distance.
    std::sort(cands.begin(), cands.end(),
              [](const Cand& a, const Cand& b)
              { return a.d < b.d || (a.d == b.d && a.obs < b.obs); });
    std::vector<bool> used = lm_taken;  // landmarks taken in the guided stage stay taken
    for (const auto& c : cands)
    {
        if (used[static_cast<size_t>(c.lm)])
        {
            ids[c.obs] = -2;  // a closer observation took this landmark
            continue;
        }
        used[static_cast<size_t>(c.lm)] = true;
        ids[c.obs] = owner_id[static_cast<size_t>(c.lm)];
    }
    return ids;
}

int DynamicEkfBackend::agreeingEvidence(Record& r, const core::LandmarkObservation& z,
                                        const core::Step& step)
{
    const Eigen::VectorXd pw =
        inverseObservation(model_, main_.robotMean(), z.z, step.T_robot_sensor, nullptr, nullptr);
    if (r.mismatch > 0 && r.ev_p.size() == pw.size() &&
        (pw - r.ev_p).norm() <= params_.ingoing_agreement_m)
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

void DynamicEkfBackend::learnDescriptor(Record& r, const std::vector<float>& d, double)
{
    if (d.empty()) return;
    size_t best = 0;
    const double best_d = nearestViewDistance(r, d, &best);
    if (!r.desc.empty() && std::isfinite(best_d)) ++r.desc_uses[best];
    if (best_d <= params_.descriptor_new_view_distance) return;  // view known
    if (r.desc.size() < static_cast<size_t>(params_.descriptors_per_landmark))
    {
        r.desc.push_back(d);
        r.desc_uses.push_back(1);
        return;
    }
    // Full: replace the least used view (never the first one, the creation view).
    size_t worst = r.desc.size();
    for (size_t k = 1; k < r.desc.size(); ++k)
        if (worst == r.desc.size() || r.desc_uses[k] < r.desc_uses[worst]) worst = k;
    if (worst == r.desc.size()) return;
    r.desc[worst] = d;
    r.desc_uses[worst] = 1;
}

std::vector<size_t> DynamicEkfBackend::spreadSelect(const core::Step& step,
                                                    const std::vector<size_t>& cand,
                                                    size_t cap) const
{
    if (cand.size() <= cap) return cand;
    // An 8 x 6 grid over the image; round robin over the cells, strongest response first.
    double w = 0, h = 0;
    if (step.rgbd)
        w = step.rgbd->width, h = step.rgbd->height;
    else
        for (size_t i : cand)
        {
            const auto& z = step.observations[i];
            if (std::isfinite(z.u_px)) w = std::max(w, z.u_px + 1);
            if (std::isfinite(z.v_px)) h = std::max(h, z.v_px + 1);
        }
    constexpr int kGx = 8, kGy = 6;
    std::vector<std::vector<size_t>> cells(kGx * kGy);
    for (size_t i : cand)
    {
        const auto& z = step.observations[i];
        int c = 0;
        if (w > 0 && h > 0 && std::isfinite(z.u_px) && std::isfinite(z.v_px))
        {
            const int cx = std::clamp(static_cast<int>(z.u_px / w * kGx), 0, kGx - 1);
            const int cy = std::clamp(static_cast<int>(z.v_px / h * kGy), 0, kGy - 1);
            c = cy * kGx + cx;
        }
        cells[static_cast<size_t>(c)].push_back(i);
    }
    auto stronger = [&](size_t a, size_t b)
    {
        const double ra = step.observations[a].response, rb = step.observations[b].response;
        return ra > rb || (ra == rb && a < b);
    };
    for (auto& c : cells) std::sort(c.begin(), c.end(), stronger);
    std::vector<size_t> out;
    for (size_t rank = 0; out.size() < cap; ++rank)
    {
        std::vector<size_t> layer;
        for (const auto& c : cells)
            if (rank < c.size()) layer.push_back(c[rank]);
        if (layer.empty()) break;
        std::sort(layer.begin(), layer.end(), stronger);
        for (size_t i : layer)
            if (out.size() < cap) out.push_back(i);
    }
    std::sort(out.begin(), out.end());
    return out;
}

Vec3 DynamicEkfBackend::pointPrediction(const Eigen::VectorXd& l, const Eigen::MatrixXd& P_l,
                                        const Eigen::MatrixXd& R,
                                        const mrpt::poses::CPose3D& T_robot_sensor, Mat3& S) const
{
    Mat3 H_x, H_l;
    const Vec3 p =
        pointInSensor(main_.robotMean(), Vec3(l[0], l[1], l[2]), T_robot_sensor, &H_x, &H_l);
    S = H_x * main_.robotCov() * H_x.transpose() + H_l * P_l * H_l.transpose();
    if (R.rows() == 3 && R.cols() == 3) S += R;
    return p;
}

bool DynamicEkfBackend::withinFrozenGate(const Eigen::VectorXd& l, const Eigen::MatrixXd& P_l,
                                         const core::LandmarkObservation& z,
                                         const mrpt::poses::CPose3D& T_robot_sensor) const
{
    if (model_ != core::ObservationModel::Point3D) return false;
    Mat3 S;
    const Vec3 zp = pointPrediction(l, P_l, z.R, T_robot_sensor, S);
    const Vec3 nu = Vec3(z.z[0], z.z[1], z.z[2]) - zp;
    return nu.dot(S.llt().solve(nu)) <= gate2_[3];
}

double DynamicEkfBackend::nearestViewDistance(const Record& r, const std::vector<float>& d,
                                              size_t* index)
{
    double best = std::numeric_limits<double>::infinity();
    for (size_t k = 0; k < r.desc.size(); ++k)
    {
        if (r.desc[k].size() != d.size()) continue;
        double s = 0;
        for (size_t j = 0; j < d.size(); ++j)
        {
            const double e = static_cast<double>(r.desc[k][j]) - d[j];
            s += e * e;
        }
        if (s < best)
        {
            best = s;
            if (index) *index = k;
        }
    }
    return std::sqrt(best);
}

bool DynamicEkfBackend::nearHitView(const Record& r, const Eigen::Vector3d& cam_w, double dist)
{
    return std::any_of(r.hit_views.begin(), r.hit_views.end(),
                       [&](const Eigen::Vector3d& v) { return (v - cam_w).norm() < dist; });
}

namespace
{
/// Depth evidence of absence is ambiguous while at least 1 / 4 of the depth window is at the
/// landmark's depth: a landmark on an edge or a corner has at least that much of its own
/// surface around it (a straight edge a half, a corner a quarter).
constexpr int kEdgeShareDenominator = 4;
}  // namespace

int DynamicEkfBackend::rgbdEvidence(const Eigen::VectorXd& l, const Eigen::MatrixXd& P_l,
                                    const Eigen::MatrixXd& R, const core::Step& step,
                                    Vec3* uvz) const
{
    const core::RgbdFrame& f = *step.rgbd;
    Mat3 S;
    const Vec3 p = pointPrediction(l, P_l, R, f.T_robot_camera, S);
    if (!(p.z() > 1e-3)) return -1;
    const double k = params_.visibility.sigma_margin;
    const double sd = std::sqrt(std::max(0.0, S(2, 2)));
    const double rm = params_.visibility.range_margin_m;
    if (p.z() - k * sd - rm < step.fov.min_range_m || p.z() + k * sd + rm > step.fov.max_range_m)
        return -1;
    const double u = f.fx * p.x() / p.z() + f.cx, v = f.fy * p.y() / p.z() + f.cy;
    const double su = f.fx * std::sqrt(std::max(0.0, S(0, 0))) / p.z();
    const double sv = f.fy * std::sqrt(std::max(0.0, S(1, 1))) / p.z();
    const double mu = params_.image_margin_px + k * su, mv = params_.image_margin_px + k * sv;
    if (!(u >= mu && u <= f.width - 1 - mu && v >= mv && v <= f.height - 1 - mv)) return -1;
    if (uvz) *uvz = Vec3(u, v, p.z());
    const int ui = static_cast<int>(std::lround(u)), vi = static_cast<int>(std::lround(v));
    const int wdw = params_.depth_window_px;
    float buf[256];
    std::vector<float> big;
    float* d = buf;
    const int n_max = (2 * wdw + 1) * (2 * wdw + 1);
    if (n_max > 256)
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
    if (n == 0 || n < params_.depth_min_valid_fraction * n_max) return 0;
    std::nth_element(d, d + n / 2, d + n);
    const double med = d[n / 2];
    const double margin = params_.depth_margin_sigma * sd + params_.depth_margin_m;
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

size_t DynamicEkfBackend::evictForRoom(size_t count, const std::set<LandmarkId>& seen,
                                       const core::Step& step)
{
    // Fewest accepted observations first (a landmark found again many times is worth its
    // place), then the oldest last sighting, then id: deterministic.
    std::vector<std::tuple<size_t, size_t, LandmarkId>> cand;
    const size_t min_age = static_cast<size_t>(params_.prune_window_steps);
    for (const auto& [id, r] : records_)
        if (r.key >= 0 && r.cls == LandmarkClass::Static && !seen.count(id) &&
            step.index - r.last_seen >= min_age)
            cand.emplace_back(r.n_acc, r.last_seen, id);
    std::sort(cand.begin(), cand.end());
    const size_t n = std::min(count, cand.size());
    std::vector<EkfSlam::Key> keys;
    for (size_t k = 0; k < n; ++k)
    {
        Record& r = records_.at(std::get<2>(cand[k]));
        r.last_p = main_.landmarkMean(r.key);
        r.last_P = main_.landmarkCov(r.key);
        keys.push_back(r.key);
        r.key = -1;
        r.parked = true;
        r.miss = 0;
    }
    main_.removeLandmarks(keys);
    evicted_ += n;
    return n;
}

size_t DynamicEkfBackend::filterLandmarks() const
{
    size_t n = main_.numLandmarks();
    for (const auto& [id, r] : records_) n += r.has_filter;
    return n;
}

core::StageSeconds DynamicEkfBackend::stageSeconds() const
{
    return {{"association", t_assoc_s_}, {"filter", t_filter_s_}};
}

void DynamicEkfBackend::process(const core::Step& step)
{
    using Clock = std::chrono::steady_clock;
    const auto t0 = Clock::now();
    double t_assoc = 0;
    if (!initialised_) initialise(step);
    if (step.model != model_)
        throw std::invalid_argument(
            step.source + ": observation model changed within a run (landmark dimension fixed)");
    for (const auto& m : step.motions) predict(m);
    main_.checkHealth("after prediction");
    const size_t M = step.observations.size();
    assoc_.assign(step.sensed ? M : 0, core::kNoId);
    if (step.sensed) stats_.observations_seen += M;
    if (!step.sensed)
    {
        t_filter_s_ += std::chrono::duration<double>(Clock::now() - t0).count();
        return;
    }

    // Landmark IDs: from the observations, or by association.
    const auto ta = Clock::now();
    std::vector<LandmarkId> ids(M);
    bool any_without = false, any_desc = false;
    for (size_t i = 0; i < M; ++i)
    {
        ids[i] = step.observations[i].id;
        if (ids[i] == core::kNoId)
        {
            any_without = true;
            any_desc = any_desc || !step.observations[i].descriptor.empty();
        }
    }
    // Landmark state analysis (change detection): every policy but the plain EKF SLAM ones.
    const bool analyse = policy_ != Policy::Naive && policy_ != Policy::Gated;
    // Descriptor mode: observations without ID associated by appearance (docs/backend.md).
    const bool desc_mode = any_without && (association_ == Association::Descriptor ||
                                           (any_desc && model_ == core::ObservationModel::Point3D));
    std::vector<double> mdist;
    if (desc_mode)
    {
        if (model_ != core::ObservationModel::Point3D)
            throw std::runtime_error(step.source +
                                     ": descriptor association needs Point3D observations");
        const auto assoc = associateByDescriptor(step, mdist);
        for (size_t i = 0; i < M; ++i)
            if (ids[i] == core::kNoId) ids[i] = assoc[i];
    }
    else if (any_without)
    {
        const auto assoc = associateWithoutIds(step);
        for (size_t i = 0; i < ids.size(); ++i)
            if (ids[i] == core::kNoId) ids[i] = assoc[i];
    }
    t_assoc += std::chrono::duration<double>(Clock::now() - ta).count();

    std::vector<EkfSlam::Measurement> accepted;
    std::vector<std::pair<LandmarkId, size_t>> fresh;    // new landmarks (id, observation)
    std::vector<std::pair<LandmarkId, size_t>> dyn_obs;  // dynamic landmarks
    std::vector<std::pair<LandmarkId, size_t>> ingoing;  // static -> moved
    std::vector<std::pair<LandmarkId, size_t>> refound;  // lost -> observed again
    std::vector<std::pair<LandmarkId, size_t>> unpark;   // parked -> back into the filter
    std::vector<size_t> new_cand;                        // descriptor mode: unmatched
    std::set<LandmarkId> seen;
    std::vector<StaticObs> statics;  // observations of landmarks in the main filter
    for (size_t i = 0; i < M; ++i)
    {
        const LandmarkId id = ids[i];
        if (id == -2) continue;
        const auto& z = step.observations[i];
        if (desc_mode && id == core::kNoId)
        {
            new_cand.push_back(i);
            continue;
        }
        if (!seen.insert(id).second) continue;  // one observation per landmark and step
        assoc_[i] = id;
        auto it = records_.find(id);
        if (it == records_.end())
        {
            fresh.emplace_back(id, i);
            continue;
        }
        Record& r = it->second;
        ++stats_.observations_matched;
        r.last_seen = step.index;
        r.last_R = z.R;
        r.miss = 0;
        r.weak_miss = 0;
        ++r.n_obs;
        if (r.ignored)
        {
            assoc_[i] = core::kNoId;
            continue;
        }
        if (r.parked)
        {
            // Found again: back into the main filter when within the gate of its parked place
            // (robot, parked and observation covariances); otherwise no evidence either way.
            if (withinFrozenGate(r.last_p, r.last_P, z, step.T_robot_sensor))
                unpark.emplace_back(id, i);
            else
                assoc_[i] = core::kNoId;
            continue;
        }
        if (r.lost)
        {
            // Descriptor matches can be wrong: a lost landmark is found again only when the
            // matched observations agree in position over evidence_steps steps.
            const int count = z.descriptor.empty() ? 0 : agreeingEvidence(r, z, step);
            const int need = params_.refound_evidence_steps > 0 ? params_.refound_evidence_steps
                                                                : params_.evidence_steps;
            const int min_group = params_.refound_min_group > 0 ? params_.refound_min_group
                                                                : params_.ingoing_min_group;
            const bool group = !z.descriptor.empty() &&
                               ingoingGroupConfirms(id, r.last_p, r.ev_p, step.index, min_group);
            if (z.descriptor.empty() || (count >= need && group))
                refound.emplace_back(id, i);
            else
                assoc_[i] = core::kNoId;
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

    const bool rgbd_vis =
        step.rgbd && model_ == core::ObservationModel::Point3D && step.rgbd->width > 0 &&
        step.rgbd->height > 0 &&
        step.rgbd->depth_m.size() == static_cast<size_t>(step.rgbd->width) * step.rgbd->height;
    // An observation within the gate confirms its landmark (pruning), and with a depth image
    // counts as found for the match quality.
    // Camera position in the world (the weak outgoing test's views).
    const double view_d =
        params_.outgoing_weak_steps > 0 ? params_.outgoing_weak_view_distance_m : 0.0;
    Eigen::Vector3d cam_w = Eigen::Vector3d::Zero();
    if (view_d > 0)
    {
        const Vec3 x = main_.robotMean();
        const double c = std::cos(x[2]), sn = std::sin(x[2]);
        const auto& T = step.T_robot_sensor;
        cam_w << x[0] + c * T.x() - sn * T.y(), x[1] + sn * T.x() + c * T.y(), T.z();
    }
    const auto confirmedByGate = [rgbd_vis, view_d, &cam_w](Record& r)
    {
        ++r.n_acc;
        if (rgbd_vis) ++r.attempts, ++r.hits;
        if (!rgbd_vis || !(view_d > 0) || nearHitView(r, cam_w, view_d)) return;
        constexpr size_t kWeakViews = 16;
        if (r.hit_views.size() >= kWeakViews) r.hit_views.erase(r.hit_views.begin());
        r.hit_views.push_back(cam_w);
    };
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
    const size_t n_matched_ok = n_pass + dyn_obs.size() + refound.size();
    // Cap on the observations of the update (and of the core test): passing and failing ones
    // each chosen by response, spread over the image. The others are seen but left out.
    std::vector<bool> active(statics.size(), true);
    const size_t cap = static_cast<size_t>(params_.max_updates_per_step);
    if (cap > 0 && statics.size() > cap)
    {
        for (int want = 1; want >= 0; --want)
        {
            std::vector<size_t> cand_obs;
            std::map<size_t, size_t> by_obs;
            for (size_t k = 0; k < statics.size(); ++k)
                if (pass[k] == static_cast<bool>(want))
                {
                    cand_obs.push_back(statics[k].obs);
                    by_obs[statics[k].obs] = k;
                }
            if (cand_obs.size() <= cap) continue;
            for (size_t k : cand_obs) active[by_obs[k]] = false;
            for (size_t o : spreadSelect(step, cand_obs, cap)) active[by_obs[o]] = true;
        }
        n_pass = 0;
        for (size_t k = 0; k < statics.size(); ++k) n_pass += active[k] && pass[k];
    }
    std::vector<size_t> act;
    for (size_t k = 0; k < statics.size(); ++k)
        if (active[k]) act.push_back(k);
    const bool use_core =
        analyse && params_.relative_consistency && n_pass < act.size() && act.size() >= 2;
    size_t core_size = 0;
    if (use_core)
    {
        if (act.size() == statics.size())
        {
            const auto core = consistentCore(step, statics);
            for (size_t k : core) in_core[k] = true;
            core_size = core.size();
        }
        else
        {
            std::vector<StaticObs> sub;
            for (size_t k : act) sub.push_back(statics[k]);
            const auto core = consistentCore(step, sub);
            for (size_t k : core) in_core[act[k]] = true;
            core_size = core.size();
        }
    }
    for (size_t k : act)
    {
        auto& so = statics[k];
        Record& r = records_.at(so.id);
        const auto& z = step.observations[so.obs];
        bool accept, evidence;
        if (policy_ == Policy::Naive)
            accept = true, evidence = false;
        else if (policy_ == Policy::Gated)
            accept = pass[k], evidence = false;  // a gate failure is an outlier, nothing more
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
            confirmedByGate(r);
            if (z.size_px > 0 && z.z.size() == 3) r.size_depth = z.size_px * z.z[2];
            if (desc_mode && !z.descriptor.empty()) learnDescriptor(r, z.descriptor, mdist[so.obs]);
            accepted.push_back(EkfSlam::Measurement{std::move(so.pred), std::move(so.nu), z.R});
            if (r.state != LandmarkState::Existing) setState(r, LandmarkState::Existing, step);
            continue;
        }
        ++stats_.observations_gated;
        assoc_[so.obs] = core::kNoId;  // associations() reports used observations only
        if (!evidence) continue;
        if (!z.descriptor.empty() && r.n_acc < static_cast<size_t>(params_.prune_min_observations))
            continue;  // not confirmed yet: possibly created from a wrong match
        if (rgbd_vis && params_.ingoing_old_place_check &&
            rgbdEvidence(main_.landmarkMean(r.key), main_.landmarkCov(r.key), r.last_R, step) == 1)
        {
            // Its old place is in view and still shows its surface: the landmark is still
            // there, this observation is of a look-alike (no move evidence).
            r.mismatch = 0;
            continue;
        }
        const int count = z.descriptor.empty() ? ++r.mismatch : agreeingEvidence(r, z, step);
        const bool group =
            !desc_mode || ingoingGroupConfirms(so.id, main_.landmarkMean(r.key), r.ev_p, step.index,
                                               params_.ingoing_min_group);
        if (count >= params_.evidence_steps && group) ingoing.emplace_back(so.id, so.obs);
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
    // A miss of a landmark expected in view (evidence 1: its surface is there, 2: the depth is
    // farther); outgoing after outgoing_evidence_steps strong or outgoing_weak_steps weak ones.
    const auto countMiss = [&](Record& r, int ev)
    {
        if (r.weak_miss == 0)
        {
            // Streak begins: judge the track record before this miss.
            const size_t att = r.attempts - (ev == 1 && r.key >= 0 ? 1 : 0);
            r.weak_reliable = att >= static_cast<size_t>(params_.quality_min_attempts) &&
                              static_cast<double>(r.hits) >=
                                  params_.outgoing_weak_min_hit_ratio * static_cast<double>(att);
        }
        ++r.weak_miss;
        if (ev == 2)
            ++r.miss;
        else
            r.miss = 0;
        if (r.miss >= params_.outgoing_evidence_steps ||
            (params_.outgoing_weak_steps > 0 && r.weak_miss >= params_.outgoing_weak_steps &&
             (params_.outgoing_weak_min_hit_ratio <= 0 || r.weak_reliable)))
        {
            r.weak_miss = 0;
            declareOutgoing(r, step);
        }
    };
    const bool want_look = params_.outgoing_weak_steps > 0 && params_.outgoing_weak_appearance;
    const bool can_look = want_look && rgbd_vis && static_cast<bool>(step.rgbd->describe);
    // Landmarks whose miss the appearance test decides; `strong`: depth evidence 3 (farther but
    // ambiguous), a strong miss when the image changed.
    struct Look
    {
        LandmarkId id;
        core::RgbdFrame::ImagePoint pt;
        bool strong;
    };
    std::vector<Look> looks;
    if (policy_ != Policy::Naive && pose_confirmed)
    {
        // gated: only the map-management bookkeeping (attempts for the quality pruning).
        for (auto& [id, r] : records_)
        {
            if (seen.count(id) || r.ignored || r.lost) continue;
            if (r.key < 0 && !r.has_filter && !(r.parked && rgbd_vis)) continue;
            if (rgbd_vis)
            {
                // Occlusion-aware expected set (docs/backend.md): only a landmark whose pixel
                // now shows a farther surface counts as strong evidence of its absence.
                const Eigen::VectorXd l = r.key >= 0 ? main_.landmarkMean(r.key)
                                          : r.parked ? r.last_p
                                                     : Eigen::VectorXd(r.xf.tail(dim_));
                const Eigen::MatrixXd Pl =
                    r.key >= 0 ? main_.landmarkCov(r.key)
                    : r.parked ? r.last_P
                               : Eigen::MatrixXd(r.Pf.bottomRightCorner(dim_, dim_));
                Vec3 uvz;
                int ev = rgbdEvidence(l, Pl, r.last_R, step, &uvz);
                if (ev == 3)
                {
                    // Farther but ambiguous: the appearance test decides where there is one
                    // (the image at its pixel still showing the landmark: an edge, no evidence),
                    // otherwise the depth alone counts as before.
                    if (can_look && r.size_depth > 0 && !r.desc.empty() &&
                        r.n_acc >= static_cast<size_t>(params_.prune_min_observations) && analyse &&
                        !(params_.static_floor_band_m > 0 && l[2] < params_.static_floor_band_m))
                    {
                        looks.push_back({id, {uvz[0], uvz[1], r.size_depth / uvz[2]}, true});
                        continue;
                    }
                    ev = 2;
                }
                if (ev == 1 && r.key >= 0) ++r.attempts;  // in view, surface there, not found
                if (!analyse) continue;
                if (params_.static_floor_band_m > 0 && l[2] < params_.static_floor_band_m)
                    continue;  // room structure (floor): not a candidate for a move
                if (r.n_acc < static_cast<size_t>(params_.prune_min_observations))
                    continue;  // not confirmed yet: a landmark seen once cannot be said to move
                if (ev < 0)
                {
                    r.miss = 0;
                    r.weak_miss = 0;
                    continue;
                }
                if (ev == 0) continue;  // occluded or no depth: no evidence either way
                if (ev == 1 && view_d > 0 && !nearHitView(r, cam_w, view_d))
                {
                    r.miss = 0;  // a new view: a miss may be the viewpoint, no evidence
                    continue;
                }
                if (ev == 1 && want_look)
                {
                    // Decided after the loop, with one descriptor batch for the frame; without
                    // an appearance test a weak miss is no evidence.
                    r.miss = 0;
                    if (can_look && r.size_depth > 0 && !r.desc.empty())
                        looks.push_back({id, {uvz[0], uvz[1], r.size_depth / uvz[2]}, false});
                    continue;
                }
                countMiss(r, ev);
                continue;
            }
            if (!analyse) continue;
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

    if (!looks.empty())
    {
        // Appearance test of the weak misses: the image at the pixel still looks like the
        // landmark (a detector that did not fire) is no evidence; otherwise it is a miss.
        std::vector<core::RgbdFrame::ImagePoint> pts;
        for (const auto& lk : looks) pts.push_back(lk.pt);
        const auto d = step.rgbd->describe(pts);
        for (size_t k = 0; k < looks.size(); ++k)
        {
            Record& r = records_.at(looks[k].id);
            const bool strong = looks[k].strong;
            if (k >= d.size() || d[k].empty())
            {
                if (strong) countMiss(r, 2);  // not describable: the depth alone, as before
                continue;                     // a weak miss without appearance: no evidence
            }
            if (nearestViewDistance(r, d[k]) <= params_.descriptor_max_distance)
            {
                r.weak_miss = 0;  // still looks like it
                if (strong) r.miss = 0;
            }
            else
                countMiss(r, strong ? 2 : 1);
        }
    }
    for (size_t k = 0; k < statics.size(); ++k)
        if (!active[k])
        {
            assoc_[statics[k].obs] = core::kNoId;  // seen, left out by the cap
            // Left out by the cap but accepted by the gate: it still confirms the landmark
            // (pruning counts acceptances by the gate, not updates).
            if (pass[k] && policy_ != Policy::Naive) confirmedByGate(records_.at(statics[k].id));
        }
    for (const auto& [id, i] : ingoing)
    {
        declareIngoing(records_.at(id), step.observations[i], step);
        assoc_[i] = id;
    }
    for (const auto& [id, i] : dyn_obs)
    {
        Record& r = records_.at(id);
        syncIndividual(r);
        const auto& z = step.observations[i];
        const bool updated = updateIndividual(r, z, step);
        if (!updated && r.state != LandmarkState::Ingoing) assoc_[i] = core::kNoId;
        if (updated)
        {
            ++r.n_acc;
            if (desc_mode && !z.descriptor.empty()) learnDescriptor(r, z.descriptor, mdist[i]);
        }
    }
    for (const auto& [id, i] : unpark)
    {
        Record& r = records_.at(id);
        r.parked = false;
        ++r.n_acc;
        addToMain(r, step.observations[i], step);
    }
    for (const auto& [id, i] : refound)
    {
        Record& r = records_.at(id);
        const auto& z = step.observations[i];
        if (!z.descriptor.empty() && r.last_P.rows() == 3 &&
            withinFrozenGate(r.last_p, r.last_P, z, step.T_robot_sensor))
        {
            // Found again at its old place (within the gate of its last estimate): it was
            // missed, not moved. Back into the main filter as a static landmark.
            r.has_old_place = false;
            addToMain(r, z, step);
            setState(r, LandmarkState::Existing, step);
            continue;
        }
        if (policy_ == Policy::Dynamic)
        {
            r.cls = LandmarkClass::Dynamic;
            initIndividual(r, step.observations[i], step);
        }
        else  // as_new: back into the main filter as a new landmark
            addToMain(r, step.observations[i], step);
        setState(r, LandmarkState::Ingoing, step);
    }
    if (desc_mode && !new_cand.empty())
    {
        // New landmarks: as many as the step needs (target_matched_per_step), bounded per step
        // and by the map size, strongest and spread first.
        size_t want = new_cand.size();
        if (params_.target_matched_per_step > 0)
        {
            const size_t target = static_cast<size_t>(params_.target_matched_per_step);
            want = n_matched_ok >= target ? 0 : std::min(want, target - n_matched_ok);
        }
        if (params_.max_new_per_step > 0)
            want = std::min(want, static_cast<size_t>(params_.max_new_per_step));
        size_t room = want;
        if (params_.max_landmarks > 0 && want > 0)
        {
            const size_t cap_l = static_cast<size_t>(params_.max_landmarks);
            size_t n = filterLandmarks();
            if (params_.evict_when_full && n + want > cap_l)
                n -= evictForRoom(n + want - cap_l, seen, step);
            room = n >= cap_l ? 0 : std::min(want, cap_l - n);
        }
        for (size_t i : spreadSelect(step, new_cand, room))
        {
            fresh.emplace_back(next_internal_id_++, i);
            assoc_[i] = fresh.back().first;
        }
    }
    std::vector<EkfSlam::NewLandmark> to_add;
    stats_.landmarks_created += fresh.size();
    for (const auto& [id, i] : fresh)
    {
        Record r;
        r.id = id;
        r.n_obs = 1;
        r.n_acc = 1;
        r.first_step = step.index;
        r.last_seen = step.index;
        r.last_R = step.observations[i].R;
        if (step.observations[i].size_px > 0 && step.observations[i].z.size() == 3)
            r.size_depth = step.observations[i].size_px * step.observations[i].z[2];
        r.key = next_key_++;
        r.cls = LandmarkClass::Static;
        if (!step.observations[i].descriptor.empty())
        {
            r.desc.push_back(step.observations[i].descriptor);
            r.desc_uses.push_back(1);
        }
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
    if (params_.prune_min_observations > 0 || params_.forget_lost_steps > 0 ||
        params_.quality_min_ratio > 0)
    {
        // Weak landmarks (seen fewer than N times in the M steps after creation) leave the
        // main filter (marginalised) and are forgotten; so are long-lost ones.
        const size_t win = static_cast<size_t>(params_.prune_window_steps);
        std::vector<EkfSlam::Key> weak_keys;
        for (auto it = records_.begin(); it != records_.end();)
        {
            Record& r = it->second;
            const bool weak =
                r.key >= 0 && r.cls == LandmarkClass::Static &&
                ((params_.prune_min_observations > 0 && step.index - r.first_step >= win &&
                  r.n_acc < static_cast<size_t>(params_.prune_min_observations)) ||
                 (params_.quality_min_ratio > 0 &&
                  r.attempts >= static_cast<size_t>(params_.quality_min_attempts) &&
                  static_cast<double>(r.hits) <
                      params_.quality_min_ratio * static_cast<double>(r.attempts)));
            const bool forgotten =
                params_.forget_lost_steps > 0 && r.key < 0 && !r.has_filter &&
                step.index - r.last_seen > static_cast<size_t>(params_.forget_lost_steps);
            if (weak)
            {
                weak_keys.push_back(r.key);
                ++pruned_;
            }
            if (weak || forgotten)
                it = records_.erase(it);
            else
                ++it;
        }
        main_.removeLandmarks(weak_keys);
    }
    if (params_.evict_when_full && params_.max_landmarks > 0)
    {
        // Landmarks found again may have pushed the map over its bound.
        const size_t cap_l = static_cast<size_t>(params_.max_landmarks);
        const size_t n = filterLandmarks();
        if (n > cap_l) evictForRoom(n - cap_l, seen, step);
    }
    main_.checkHealth("after landmark management");
    t_assoc_s_ += t_assoc;
    t_filter_s_ += std::chrono::duration<double>(Clock::now() - t0).count() - t_assoc;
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
            e.located = r.parked;  // a parked landmark is a (frozen) map point
        }
        if (p.size() == 0) continue;
        e.first_step = r.first_step;
        e.last_seen_step = r.last_seen;
        e.has_old_place = r.has_old_place && r.p_old.size() == dim_;
        if (e.has_old_place) e.p_old.head(dim_) = r.p_old;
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
    s.landmarks_pruned = pruned_;
    s.landmarks_evicted = evicted_;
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
