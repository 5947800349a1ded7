#pragma once
/// \file IndividualFilters.h
/// Individual filters (method.md section 2, second factor): one filter per dynamic landmark
/// over (robot | landmark), in consider (Schmidt) form. The landmark is held in the main
/// filter's state as a consider landmark (EkfSlam::setConsider), with its full cross covariance
/// to the robot and the static landmarks:
/// - the robot's predictions and the static landmarks' updates move it through its
///   correlations, as in one joint filter;
/// - its own observations update it alone (EkfSlam::considerUpdate): the robot's and the map's
///   uncertainty is carried into them but never reduced by them, so nothing about a dynamic
///   landmark flows into the robot or the static map, and nothing the robot knows is counted
///   twice.

#include <dekf/backend/BackendParams.h>
#include <dekf/backend/LandmarkMap.h>
#include <dekf/backend/StepObservations.h>

#include <vector>

namespace dekf::backend
{
class ChangeDetector;

/// Starts (or restarts) r's filter at the landmark observed as z (inverse model from the main
/// robot, with its cross covariances).
void initIndividual(LandmarkRecord& r, LandmarkMap& map, const core::LandmarkObservation& z,
                    const core::Step& step);
class IndividualFilters
{
   public:
    void configure(const BackendParams& p, const InnovationGates& gates)
    {
        p_ = p;
        gates_ = gates;
    }
    /// Updates the filters of the observed dynamic landmarks (in order). An observation outside
    /// the gate is evidence that the landmark moved again (enough of it restarts the filter at
    /// the new place); observations not used are cleared from `assoc`.
    void update(const ObservationList& dynamic, const core::Step& step, const StepAssociation& a,
                LandmarkMap& map, ChangeDetector& detector, core::BackendStats& stats,
                std::vector<core::LandmarkId>& assoc) const;
    /// dynamic_retire_steps > 0: filters of landmarks unseen for longer are retired (lost).
    void retire(const core::Step& step, LandmarkMap& map) const;

   private:
    /// One observation z of dynamic landmark r: true when it updated the filter.
    bool updateOne(LandmarkRecord& r, const core::LandmarkObservation& z, const core::Step& step,
                   LandmarkMap& map, ChangeDetector& detector, core::BackendStats& stats) const;

    BackendParams p_;
    InnovationGates gates_;
};

}  // namespace dekf::backend
