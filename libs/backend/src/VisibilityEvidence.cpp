#include <dekf/backend/IndividualFilters.h>
#include <dekf/backend/VisibilityEvidence.h>

#include <algorithm>
#include <cmath>

namespace dekf::backend
{
namespace
{
/// The cheap pre-test on the landmark's mean (before the exact test with its covariance)
/// widens the field of view by these, so that it only skips landmarks far outside the view:
/// range x 1.5 + 1 m and both angles + 0.5 rad are wider than the sigma margins of
/// expectedVisible at the covariances of a running filter.
constexpr double kPretestRangeFactor = 1.5;
constexpr double kPretestRangeMarginM = 1.0;
constexpr double kPretestAngleMarginRad = 0.5;
}  // namespace

void VisibilityEvidence::outgoing(const core::Step& step, LandmarkMap& map,
                                  const std::set<core::LandmarkId>& seen, bool analyse)
{
    for (auto& [id, r] : map.records())
    {
        if (seen.count(id) || r.ignored || r.lost) continue;
        if (r.key < 0 && !r.has_filter && !(r.parked && checksParked())) continue;
        judgeMissing(id, r, step, map, analyse);
    }
    endOutgoing(step, map);
}

void FieldOfViewEvidence::judgeMissing(core::LandmarkId, LandmarkRecord& r, const core::Step& step,
                                       LandmarkMap& map, bool analyse)
{
    if (!analyse) return;
    const core::ObservationModel model = map.model();
    const EkfSlam& main = map.filter();
    // Cheap test on the mean first: most of the map is far outside the sensor's view.
    {
        const Eigen::VectorXd l = main.landmarkMean(r.key >= 0 ? r.key : r.fkey);
        const Eigen::VectorXd z0 = main.observe(model, l, step.T_robot_sensor, nullptr, nullptr);
        core::SensorFieldOfView wide = step.fov;
        wide.max_range_m = kPretestRangeFactor * wide.max_range_m + kPretestRangeMarginM;
        wide.fov_h_rad = std::min(2 * M_PI, wide.fov_h_rad + kPretestAngleMarginRad);
        wide.fov_v_rad = std::min(M_PI, wide.fov_v_rad + kPretestAngleMarginRad);
        if (!insideFieldOfView(model, z0, wide))
        {
            r.miss = 0;
            return;
        }
    }
    // A static landmark, or an individual filter's consider landmark.
    const auto p = main.predict(r.key >= 0 ? r.key : r.fkey, model, step.T_robot_sensor, r.last_R);
    if (expectedVisible(model, p.z_hat, p.S, step.fov, p_.visibility))
    {
        if (++r.miss >= p_.outgoing_evidence_steps) map.declareOutgoing(r, step);
    }
    else
        r.miss = 0;
}

}  // namespace dekf::backend
