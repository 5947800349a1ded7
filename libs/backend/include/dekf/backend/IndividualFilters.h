#pragma once
/// \file IndividualFilters.h
/// Individual filters (method.md section 2, second factor): one EKF per dynamic landmark over
/// (robot | landmark). Approximation (DynamicEkfBackend.h): the robot part is overwritten from
/// the main filter before each use and the robot-landmark cross covariance reset to zero, so
/// an update refines the landmark only.

#include <dekf/backend/BackendParams.h>
#include <dekf/backend/LandmarkMap.h>
#include <dekf/backend/StepObservations.h>

#include <vector>

namespace dekf::backend
{
class ChangeDetector;

/// Robot part of r's filter from the main filter; cross covariance zero.
void syncIndividual(LandmarkRecord& r, const EkfSlam& main, int dim);
/// Starts r's filter at the landmark observed as z (inverse model from the main robot).
void initIndividual(LandmarkRecord& r, const LandmarkMap& map, const core::LandmarkObservation& z,
                    const core::Step& step);
/// Individual-filter prediction of the observation: z_hat, H = [H_x H_l], S.
void predictIndividual(const LandmarkRecord& r, const LandmarkMap& map, const core::Step& step,
                       const Eigen::MatrixXd& R, Eigen::VectorXd& z_hat, Eigen::MatrixXd& H,
                       Eigen::MatrixXd& S);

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
