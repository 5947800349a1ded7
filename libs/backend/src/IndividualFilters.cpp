#include <dekf/backend/ChangeDetection.h>
#include <dekf/backend/IndividualFilters.h>

#include <Eigen/Cholesky>
#include <string>

namespace dekf::backend
{
using core::LandmarkState;

void syncIndividual(LandmarkRecord& r, const EkfSlam& main, int dim)
{
    // Approximation: the robot part comes from the main filter each step, and the
    // robot-landmark cross covariance of the individual filter is reset to zero. Under se3 the
    // robot part is the error state about the main filter's pose: zero.
    const int pd = main.poseDim();
    if (main.poseKind() == PoseKind::Planar)
        r.xf.head<kPoseDim>() = main.robotMean();
    else
        r.xf.head(pd).setZero();
    r.Pf.topLeftCorner(pd, pd) = main.robotCovariance();
    r.Pf.topRightCorner(pd, dim).setZero();
    r.Pf.bottomLeftCorner(dim, pd).setZero();
}

void initIndividual(LandmarkRecord& r, const LandmarkMap& map, const core::LandmarkObservation& z,
                    const core::Step& step)
{
    const EkfSlam& main = map.filter();
    const int dim = map.dim();
    const int pd = main.poseDim();
    Eigen::MatrixXd G_x, G_z;
    const Eigen::VectorXd l =
        main.observeInverse(map.model(), z.z, step.T_robot_sensor, &G_x, &G_z);
    r.xf.resize(pd + dim);
    r.Pf.setZero(pd + dim, pd + dim);
    r.xf.tail(dim) = l;
    if (main.poseKind() == PoseKind::Planar)
        r.Pf.bottomRightCorner(dim, dim) =
            G_x * main.robotCov() * G_x.transpose() + G_z * z.R * G_z.transpose();
    else
        r.Pf.bottomRightCorner(dim, dim) =
            G_x * main.robotCovariance() * G_x.transpose() + G_z * z.R * G_z.transpose();
    syncIndividual(r, main, dim);
    r.has_filter = true;
    r.lost = false;
    r.mismatch = 0;
    r.miss = 0;
}

void predictIndividual(const LandmarkRecord& r, const LandmarkMap& map, const core::Step& step,
                       const Eigen::MatrixXd& R, Eigen::VectorXd& z_hat, Eigen::MatrixXd& H,
                       Eigen::MatrixXd& S)
{
    const int dim = map.dim();
    const EkfSlam& main = map.filter();
    const int pd = main.poseDim();
    Eigen::MatrixXd H_x, H_l;
    if (main.poseKind() == PoseKind::Planar)
        z_hat = predictObservation(map.model(), r.xf.head<kPoseDim>(), r.xf.tail(dim),
                                   step.T_robot_sensor, &H_x, &H_l);
    else  // the robot part is zero after the sync: the main filter's pose
        z_hat = main.observe(map.model(), r.xf.tail(dim), step.T_robot_sensor, &H_x, &H_l);
    H.resize(dim, pd + dim);
    H << H_x, H_l;
    S = H * r.Pf * H.transpose() + R;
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
    const Eigen::MatrixXd PHt = r.Pf * H.transpose();
    const Eigen::MatrixXd K = llt.solve(PHt.transpose()).transpose();
    r.xf += K * nu;
    r.Pf -= K * S * K.transpose();
    r.Pf = 0.5 * (r.Pf + r.Pf.transpose()).eval();
    // Only the landmark part is kept: the robot part is overwritten at the next sync.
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
        syncIndividual(r, map.filter(), map.dim());
        const auto& z = step.observations[i];
        const bool updated = updateOne(r, z, step, map, detector, stats);
        if (!updated && r.state != LandmarkState::Ingoing) assoc[i] = core::kNoId;
        if (updated)
        {
            ++r.n_acc;
            if (a.by_descriptor && !z.descriptor.empty()) learnDescriptor(r, z.descriptor, p_);
        }
    }
}

void IndividualFilters::retire(const core::Step& step, LandmarkMap& map) const
{
    if (p_.dynamic_retire_steps <= 0) return;
    const int dim = map.dim();
    for (auto& [id, r] : map.records())
        if (r.has_filter && step.index - r.last_seen > static_cast<size_t>(p_.dynamic_retire_steps))
        {
            r.last_p = r.xf.tail(dim);
            r.last_P = r.Pf.bottomRightCorner(dim, dim);
            r.has_filter = false;
            r.lost = true;
        }
}

}  // namespace dekf::backend
