#pragma once
// Tiny hand-made maps for the unit tests of the backend's phases (no simulator).
#include <dekf/backend/LandmarkMap.h>
#include <dekf/backend/Models.h>

#include <string>
#include <vector>

namespace dekf::backend::test
{
/// A step of `model` at index `index` with the sensor at the robot's origin.
inline core::Step makeStep(core::ObservationModel model, size_t index = 0)
{
    core::Step s;
    s.index = index;
    s.source = "phase test step " + std::to_string(index);
    s.model = model;
    s.fov.max_range_m = 20.0;
    s.fov.fov_h_rad = 2 * M_PI;
    return s;
}

/// An observation z (covariance sigma^2 I).
inline core::LandmarkObservation makeObs(const Eigen::VectorXd& z, double sigma,
                                         core::LandmarkId id = core::kNoId)
{
    core::LandmarkObservation o;
    o.id = id;
    o.z = z;
    o.R = Eigen::MatrixXd::Identity(z.size(), z.size()) * sigma * sigma;
    return o;
}

/// A map whose robot sits at (0, 0, 0) with a small covariance.
inline LandmarkMap makeMap(core::ObservationModel model, Policy policy = Policy::Dynamic)
{
    LandmarkMap map;
    map.setPolicy(policy);
    map.reset(model, Vec3::Zero(), Mat3::Identity() * 1e-6);
    return map;
}

/// Adds landmark `id` to the main filter from observation z (from the map's robot).
inline LandmarkRecord& addLandmark(LandmarkMap& map, core::LandmarkId id,
                                   const core::LandmarkObservation& z, const core::Step& step)
{
    LandmarkRecord& r = map.records()[id];
    r.id = id;
    r.last_R = z.R;
    map.addToMain(r, z, step);
    return r;
}

}  // namespace dekf::backend::test
