#include <dekf/backend/ChangeDetection.h>
#include <dekf/backend/IndividualFilters.h>
#include <dekf/backend/MainUpdate.h>

#include <Eigen/Cholesky>
#include <string>

namespace dekf::backend
{
using core::LandmarkState;

void initIndividual(LandmarkRecord& r, LandmarkMap& map, const core::LandmarkObservation& z,
                    const core::Step& step)
{
    map.startIndividual(r, z, step);
    r.mismatch = 0;
    r.miss = 0;
    r.settle = 0;
}

bool IndividualFilters::updateOne(LandmarkRecord& r, const core::LandmarkObservation& z,
                                  const core::Step& step, LandmarkMap& map,
                                  ChangeDetector& detector, core::BackendStats& stats) const
{
    const int dim = map.dim();
    EkfSlam& main = map.filter();
    const auto pred = main.predict(r.fkey, map.model(), step.T_robot_sensor, z.R);
    const Eigen::VectorXd nu = innovation(map.model(), z.z, pred.z_hat);
    // The variance the update adds to the landmark (landmark_view_wander_m), in the gate too.
    const double q = landmarkWanderVariance(r, map, step, pred.z_hat, p_.landmark_view_wander_m,
                                            p_.observation_decorrelation_m);
    const Eigen::LLT<Eigen::MatrixXd> llt(innovationCovarianceWith(pred, q));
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
        const Eigen::VectorXd l = main.landmarkMean(r.fkey);
        const bool group =
            z.descriptor.empty() ||
            detector.groupConfirms(r.id, l, r.ev_p, step.index, p_.ingoing_min_group, dim,
                                   map.onFloor(l, main.landmarkCov(r.fkey), p_));
        if (count >= p_.evidence_steps && group)
        {
            // Moved again: restart its filter at the new place.
            initIndividual(r, map, z, step);
            map.setState(r, LandmarkState::Ingoing, step);
        }
        return false;
    }
    r.mismatch = 0;
    // Correlated re-observations, as for the main filter's landmarks (MainUpdate.h).
    const double f =
        takeDecorrelationFactor(r, map, step, pred.z_hat, p_.observation_decorrelation_m);
    if (q > 0) main.addLandmarkVariance(r.fkey, q);
    if (f == 1.0 && q == 0)
        main.considerUpdate(r.fkey, pred, nu);
    else
        main.considerUpdate(r.fkey, main.predict(r.fkey, map.model(), step.T_robot_sensor, f * z.R),
                            nu);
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
