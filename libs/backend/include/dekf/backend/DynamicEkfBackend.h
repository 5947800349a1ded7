#pragma once
/// \file DynamicEkfBackend.h
/// Dynamic EKF SLAM (method.md sections 2 and 3): the main EKF over the robot and the static
/// landmarks, landmark state analysis (new / existing / ingoing / outgoing) and one individual
/// EKF per dynamic landmark. The paper's baselines are policies of the same code path.
///
/// A step is a sequence of phases, each in its own unit (docs/backend.md, code map):
///   prediction (Prediction.h) -> association (Association.h) -> main-filter update
///   (MainUpdate.h, with the selection of MapManagement.h and the verdicts of
///   ChangeDetection.h) -> outgoing analysis (VisibilityEvidence.h) -> individual filters
///   (IndividualFilters.h) -> map management (MapManagement.h).
/// The range-bearing and RGB-D variants differ in two strategies: the association of
/// observations without ID (MahalanobisAssociation, DescriptorAssociation) and the expected
/// set (FieldOfViewEvidence, DepthImageEvidence), chosen per step from what it carries.
///
/// Approximations (also in docs/backend.md):
///  - An individual filter is a consider landmark of the main filter (IndividualFilters.h):
///    its own observations refine it alone (Schmidt update), so a dynamic landmark never
///    informs the robot pose or the static map, while its cross covariances stay those of one
///    joint filter.
///  - Removing a landmark from the main filter (when it turns dynamic) is marginalisation:
///    what its earlier observations told about the robot and the other landmarks is kept.
///  - The state analysis needs `evidence_steps` consecutive steps of the same evidence (a gate
///    failure for ingoing, an expected but missing observation for outgoing) before it acts.
///  - EKF SLAM is overconfident after long drift (Bailey et al. 2006): at a loop closure every
///    old landmark fails its individual gate. The relative-consistency core (pairwise landmark
///    distances, independent of the robot pose) keeps that from being read as landmarks moving.

#include <dekf/backend/Association.h>
#include <dekf/backend/BackendParams.h>
#include <dekf/backend/ChangeDetection.h>
#include <dekf/backend/EkfSlam.h>
#include <dekf/backend/IndividualFilters.h>
#include <dekf/backend/LandmarkMap.h>
#include <dekf/backend/MapManagement.h>
#include <dekf/backend/MovedObjectSearch.h>
#include <dekf/backend/Prediction.h>
#include <dekf/backend/VisibilityEvidence.h>
#include <dekf/core/Stages.h>

#include <string>
#include <vector>

namespace dekf::backend
{
class DynamicEkfBackend : public core::Backend
{
   public:
    DynamicEkfBackend();

    void configure(const core::Config& cfg, const std::string& section) override;
    void setParams(const BackendParams& p);
    const BackendParams& params() const { return params_; }

    void process(const core::Step& step) override;
    core::RobotEstimate robot() const override;
    std::vector<core::LandmarkEstimate> landmarks() const override;
    std::vector<core::LandmarkEstimate> landmarksOfClass(core::LandmarkClass cls) const override;
    std::vector<core::StateEvent> takeEvents() override;
    core::BackendStats stats() const override;
    std::string policy() const override { return toString(policy_); }
    std::vector<core::LandmarkId> associations() const override { return assoc_; }
    core::StageSeconds stageSeconds() const override;

    const EkfSlam& mainFilter() const { return map_.filter(); }
    /// Landmarks removed by pruning so far.
    size_t prunedLandmarks() const { return manager_.pruned(); }
    /// Landmarks removed to make room under max_landmarks (evict_when_full).
    size_t evictedLandmarks() const { return manager_.evicted(); }
    /// Individual filters (dynamic landmarks currently tracked).
    size_t individualFilters() const
    {
        size_t n = 0;
        for (const auto& [id, r] : map_.records()) n += r.has_filter;
        return n;
    }

   private:
    void initialise(const core::Step& step);
    /// The landmarks' estimates, of class *only when only is set.
    std::vector<core::LandmarkEstimate> estimates(const core::LandmarkClass* only) const;

    BackendParams params_;
    Policy policy_ = Policy::Dynamic;
    InnovationGates gates_;
    bool initialised_ = false;
    LandmarkMap map_;
    PoseKind pose_kind_ = PoseKind::Planar;
    Se3Prediction se3_prediction_;
    // The phases (each configured from params_).
    Associator associator_;
    ChangeDetector detector_;
    MovedObjectSearch moved_;
    FieldOfViewEvidence fov_evidence_;
    DepthImageEvidence depth_evidence_;
    IndividualFilters individual_;
    MapManager manager_;

    core::BackendStats stats_;
    std::vector<core::LandmarkId> assoc_;
    double t_assoc_s_ = 0, t_filter_s_ = 0;
};

}  // namespace dekf::backend
