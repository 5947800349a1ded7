#include <dekf/backend/Association.h>
#include <dekf/backend/ChangeDetection.h>

#include <stdexcept>

namespace dekf::backend
{
using core::LandmarkId;

void Associator::configure(const BackendParams& p)
{
    kind_ = p.association == "nn"           ? Association::NearestNeighbour
            : p.association == "descriptor" ? Association::Descriptor
                                            : Association::Jcbb;
    alternatives_ = p.moved_object_search;
    mahalanobis_.configure(p, kind_ == Association::Jcbb);
    descriptor_.configure(p);
}

StepAssociation Associator::associate(const core::Step& step, LandmarkMap& map) const
{
    const size_t M = step.observations.size();
    StepAssociation a;
    auto& ids = a.ids;
    ids.resize(M);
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
    if (!any_without) return a;
    // Descriptor mode: observations without ID associated by appearance (docs/backend.md).
    a.by_descriptor = kind_ == Association::Descriptor ||
                      (any_desc && map.model() == core::ObservationModel::Point3D);
    if (a.by_descriptor && map.model() != core::ObservationModel::Point3D)
        throw std::runtime_error(step.source +
                                 ": descriptor association needs Point3D observations");
    std::vector<double> distance;
    const auto assoc =
        a.by_descriptor
            ? descriptor_.associate(step, map, distance, alternatives_ ? &a.alternatives : nullptr)
            : mahalanobis_.associate(step, map, distance);
    for (size_t i = 0; i < M; ++i)
        if (ids[i] == core::kNoId) ids[i] = assoc[i];
    if (a.by_descriptor) a.distance = std::move(distance);
    return a;
}

StepObservations sortObservations(const core::Step& step, const StepAssociation& a,
                                  LandmarkMap& map, ChangeDetector& detector,
                                  const InnovationGates& gates, core::BackendStats& stats,
                                  std::vector<LandmarkId>& assoc)
{
    StepObservations out;
    for (size_t i = 0; i < step.observations.size(); ++i)
    {
        const LandmarkId id = a.ids[i];
        if (id == kAmbiguous) continue;
        const auto& z = step.observations[i];
        if (a.by_descriptor && id == core::kNoId)
        {
            out.new_candidates.push_back(i);
            continue;
        }
        if (!out.seen.insert(id).second) continue;  // one observation per landmark and step
        assoc[i] = id;
        auto it = map.records().find(id);
        if (it == map.records().end())
        {
            out.fresh.emplace_back(id, i);
            continue;
        }
        LandmarkRecord& r = it->second;
        ++stats.observations_matched;
        r.last_seen = step.index;
        r.last_R = z.R;
        r.miss = 0;
        r.weak_miss = 0;
        ++r.n_obs;
        if (r.ignored)
        {
            assoc[i] = core::kNoId;
            continue;
        }
        if (r.parked)
        {
            // Found again: back into the main filter when within the gate of its parked place
            // (robot, parked and observation covariances); otherwise a candidate move, judged
            // like a main-filter landmark failing its gate (ChangeDetector::countParkedIngoing).
            if (map.withinFrozenGate(r.last_p, r.last_P, z, step.T_robot_sensor, gates[3]))
                out.unpark.emplace_back(id, i);
            else
            {
                assoc[i] = core::kNoId;
                out.parked_moved.emplace_back(id, i);
            }
            continue;
        }
        if (r.lost)
        {
            if (detector.refoundConfirmed(id, r, z, step, map))
                out.refound.emplace_back(id, i);
            else
                assoc[i] = core::kNoId;
            continue;
        }
        if (r.has_filter)
        {
            out.dynamic.emplace_back(id, i);
            continue;
        }
        out.statics.push_back(StaticObservation{
            id, i, map.filter().predict(r.key, map.model(), step.T_robot_sensor, z.R), {}});
    }
    return out;
}

}  // namespace dekf::backend
