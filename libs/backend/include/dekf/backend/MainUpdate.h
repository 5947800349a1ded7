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
/// Innovations (into `statics`) and the gate: pass, all active, n_pass.
StaticGate gateStatics(const core::Step& step, std::vector<StaticObservation>& statics,
                       const LandmarkMap& map, const InnovationGates& gates);

/// The accepted observations' measurements (their predictions are moved out of `statics`), in
/// order, with the bookkeeping of their landmarks; the rejected ones count as gated and are
/// cleared from `assoc`.
std::vector<EkfSlam::Measurement> acceptStatics(const core::Step& step, const StepAssociation& a,
                                                const std::vector<StaticVerdict>& verdicts,
                                                const StaticGate& gate,
                                                std::vector<StaticObservation>& statics,
                                                LandmarkMap& map, const VisibilityEvidence& vis,
                                                const BackendParams& p, core::BackendStats& stats,
                                                std::vector<core::LandmarkId>& assoc);

/// The joint update with the accepted measurements, and the filter's health check.
void updateMainFilter(EkfSlam& filter, const std::vector<EkfSlam::Measurement>& accepted,
                      core::BackendStats& stats);

}  // namespace dekf::backend
