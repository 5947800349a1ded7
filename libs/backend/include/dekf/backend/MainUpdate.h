#pragma once
/// \file MainUpdate.h
/// Main-filter update phase: the individual chi-square gate on the observations of static
/// landmarks, the bookkeeping of the accepted ones (confirmation, descriptor views, state
/// Existing) and the joint EKF update (EkfSlam::update). Which observations are accepted is
/// ChangeDetector::judge's (policy, relative-consistency core).

#include <dekf/backend/BackendParams.h>
#include <dekf/backend/LandmarkMap.h>
#include <dekf/backend/StepObservations.h>
#include <dekf/backend/VisibilityEvidence.h>

#include <vector>

namespace dekf::backend
{
/// Largest noise inflation of a re-observation (observation_decorrelation_m): a landmark seen
/// from a standing robot still counts, as one observation per this many frames.
constexpr double kMaxDecorrelationInflation = 20.0;

/// A predicted observation as a point in the sensor frame (range-bearing in Cartesian form).
Eigen::Vector3d sensorPoint(core::ObservationModel m, const Eigen::VectorXd& z_hat);

/// Noise inflation of an observation whose sensor-to-landmark vector (world axes) is `now`,
/// when the landmark's last accepted update had it at `last` (observation_decorrelation_m).
/// 1 when `decorrelation_m` is 0 or there was no earlier update.
double decorrelationFactor(double decorrelation_m, const Eigen::Vector3d& now, bool has_last,
                           const Eigen::Vector3d& last);

/// An accepted observation of `r` with predicted observation `z_hat` at `step`: its
/// decorrelation factor against r's last update point, which then moves to it. The point is
/// the sensor-to-landmark vector in world axes, at the filter's current pose: the sensor's
/// displacement relative to the landmark, which a turn on the spot does not change.
double takeDecorrelationFactor(LandmarkRecord& r, const LandmarkMap& map, const core::Step& step,
                               const Eigen::VectorXd& z_hat, double decorrelation_m);
/// Variance added to a landmark before an update whose view changed by `view_change_m` since
/// its last one (BackendParams::landmark_view_wander_m).
double viewWanderVariance(double wander_m, double decorrelation_m, double view_change_m);
/// Observation `z` creates (or re-creates) `r`'s estimate: it is r's first update point.
void setUpdatePoint(LandmarkRecord& r, const LandmarkMap& map, const core::Step& step,
                    const Eigen::VectorXd& z);

/// The view change of observation (or prediction) z_hat of `r` since r's last update point
/// (0 without one); takeDecorrelationFactor's displacement, without moving the point.
double viewChange(const LandmarkRecord& r, const LandmarkMap& map, const core::Step& step,
                  const Eigen::VectorXd& z_hat);
/// viewWanderVariance of an update of `r` with prediction z_hat (0 when wander_m is 0).
double landmarkWanderVariance(const LandmarkRecord& r, const LandmarkMap& map,
                              const core::Step& step, const Eigen::VectorXd& z_hat, double wander_m,
                              double decorrelation_m);
/// p.S with `landmark_variance` added to the landmark's diagonal: S + q H_l H_l^T.
Eigen::MatrixXd innovationCovarianceWith(const EkfSlam::Prediction& p, double landmark_variance);

/// Innovations and wander variances (into `statics`) and the gate: pass, all active, n_pass.
/// With wander_m (landmark_view_wander_m) > 0 the gate's S includes the variance the update
/// will add to each landmark: what the landmark's point can be from this view.
StaticGate gateStatics(const core::Step& step, std::vector<StaticObservation>& statics,
                       const LandmarkMap& map, const InnovationGates& gates, double wander_m = 0.0,
                       double decorrelation_m = 0.0);

/// Per static observation: held out of the update by anchor_quorum (BackendParams), all false
/// when it is 0. Held are the accepted observations of anchors seen from a new view, in a step
/// with fewer than anchor_quorum accepted anchors.
std::vector<bool> heldAnchors(const core::Step& step, const std::vector<StaticVerdict>& verdicts,
                              const StaticGate& gate, const std::vector<StaticObservation>& statics,
                              const LandmarkMap& map, const BackendParams& p);

/// The accepted observations' measurements (their predictions are moved out of `statics`), in
/// order, with the bookkeeping of their landmarks; the rejected ones count as gated and are
/// cleared from `assoc`, as are the held ones (heldAnchors), counted as held.
std::vector<EkfSlam::Measurement> acceptStatics(const core::Step& step, const StepAssociation& a,
                                                const std::vector<StaticVerdict>& verdicts,
                                                const StaticGate& gate,
                                                std::vector<StaticObservation>& statics,
                                                LandmarkMap& map, const VisibilityEvidence& vis,
                                                const BackendParams& p, core::BackendStats& stats,
                                                std::vector<core::LandmarkId>& assoc);

/// The joint update with the accepted measurements (update_iterations linearisations), and
/// the filter's health check.
void updateMainFilter(EkfSlam& filter, const std::vector<EkfSlam::Measurement>& accepted,
                      const core::Step& step, core::ObservationModel model, int iterations,
                      core::BackendStats& stats);

}  // namespace dekf::backend
