#include <dekf/backend/ChangeDetection.h>
#include <dekf/backend/IndividualFilters.h>

#include <Eigen/Cholesky>
#include <string>

namespace dekf::backend
{
using core::LandmarkState;

void syncIndividual(LandmarkRecord& r, const EkfSlam& main, int dim)
{
    if (r.fkey < 0) return;
    const int pd = main.poseDim();
    r.xf.resize(pd + dim);
    r.Pf.resize(pd + dim, pd + dim);
    if (main.poseKind() == PoseKind::Planar)
        r.xf.head<kPoseDim>() = main.robotMean();
    else
        r.xf.head(pd).setZero();  // the error state about the main filter's pose
    r.xf.tail(dim) = main.landmarkMean(r.fkey);
    r.Pf.topLeftCorner(pd, pd) = main.robotCovariance();
    r.Pf.topRightCorner(pd, dim) = main.robotLandmarkCov(r.fkey);
    r.Pf.bottomLeftCorner(dim, pd) = r.Pf.topRightCorner(pd, dim).transpose();
    r.Pf.bottomRightCorner(dim, dim) = main.landmarkCov(r.fkey);
}

void initIndividual(LandmarkRecord& r, LandmarkMap& map, const core::LandmarkObservation& z,
                    const core::Step& step)
{
    map.startIndividual(r, z, step);
    syncIndividual(r, map.filter(), map.dim());
    r.mismatch = 0;
    r.miss = 0;
    r.settle = 0;
}

void predictIndividual(const LandmarkRecord& r, const LandmarkMap& map, const core::Step& step,
                       const Eigen::MatrixXd& R, Eigen::VectorXd& z_hat, Eigen::MatrixXd& H,
                       Eigen::MatrixXd& S)
{
    // The main filter's prediction of its consider landmark: its Jacobians and S.
    const EkfSlam& main = map.filter();
    const auto p = main.predict(r.fkey, map.model(), step.T_robot_sensor, R);
    z_hat = p.z_hat;
    H.resize(p.H_x.rows(), p.H_x.cols() + p.H_l.cols());
    H << p.H_x, p.H_l;
    S = p.S;
}

bool IndividualFilters::updateOne(LandmarkRecord& r, const core::LandmarkObservation& z,
                                  const core::Step& step, LandmarkMap& map,
                                  ChangeDetector& detector, core::BackendStats& stats) const
{
    const int dim = map.dim();
    Eigen::VectorXd z_hat;
    Eigen::MatrixXd H, S;
    predictIndividual(r, map, step, z.R, z_hat, H, S);
    const Eigen::VectorXd nu = innovation(map.model(), z.z, z_hat);
    const Eigen::LLT<Eigen::MatrixXd> llt(S);
    if (llt.info() != Eigen::Success)
        throw NumericalError("individual filter of landmark " + std::to_string(r.id) +
                             ": S not SPD");
    const double d2 = nu.dot(llt.solve(nu));
    if (d2 > gates_[dim])
    {
        ++stats.observations_gated;
        const int count = detector.evidence(r, z, step, map);
        // Every agreeing observation joins the pending moves (a partner of a rigid group need
        // not have reached evidence_steps itself); the landmark itself must have.
        const bool group = z.descriptor.empty() ||
                           detector.groupConfirms(
                               r.id, r.xf.tail(dim), r.ev_p, step.index, p_.ingoing_min_group, dim,
                               map.onFloor(r.xf.tail(dim), r.Pf.bottomRightCorner(dim, dim), p_));
        if (count >= p_.evidence_steps && group)
        {
            // Moved again: restart its filter at the new place.
            initIndividual(r, map, z, step);
            map.setState(r, LandmarkState::Ingoing, step);
        }
        return false;
    }
    r.mismatch = 0;
    EkfSlam::Prediction pred;
    pred.key = r.fkey;
    pred.H_x = H.leftCols(map.filter().poseDim());
    pred.H_l = H.rightCols(dim);
    pred.S = S;
    map.filter().considerUpdate(r.fkey, pred, nu);
    syncIndividual(r, map.filter(), dim);
    return true;
}

void IndividualFilters::update(const ObservationList& dynamic, const core::Step& step,
                               const StepAssociation& a, LandmarkMap& map, ChangeDetector& detector,
                               core::BackendStats& stats,
                               std::vector<core::LandmarkId>& assoc) const
{
    for (const auto& [id, i] : dynamic)
    {
        LandmarkRecord& r = map.at(id);
        if (!r.has_filter) continue;  // rejoined earlier in this step
        syncIndividual(r, map.filter(), map.dim());
        const auto& z = step.observations[i];
        const bool updated = updateOne(r, z, step, map, detector, stats);
        if (!updated && r.state != LandmarkState::Ingoing) assoc[i] = core::kNoId;
        if (!updated)
        {
            r.settle = 0;  // not where its filter has it: not settled
            continue;
        }
        ++r.n_acc;
        if (a.by_descriptor && !z.descriptor.empty()) learnDescriptor(r, z.descriptor, p_);
        if (p_.dynamic_rejoin_observations > 0 && ++r.settle >= p_.dynamic_rejoin_observations)
            map.rejoin(r, step);
    }
}

void IndividualFilters::sync(LandmarkMap& map) const
{
    for (auto& [id, r] : map.records())
        if (r.has_filter) syncIndividual(r, map.filter(), map.dim());
}

void IndividualFilters::retire(const core::Step& step, LandmarkMap& map) const
{
    if (p_.dynamic_retire_steps <= 0) return;
    for (auto& [id, r] : map.records())
        if (r.has_filter && step.index - r.last_seen > static_cast<size_t>(p_.dynamic_retire_steps))
        {
            map.endIndividual(r);
            r.lost = true;
        }
}

}  // namespace dekf::backend
