#pragma once
/// \file ChangeDetection.h
/// Change detection (landmark state analysis, method.md section 3): which observations of
/// static landmarks are evidence of a move (the individual gate, and the relative-consistency
/// core that tells a drifted robot from a moved landmark), the evidence counters (ingoing,
/// outgoing, re-found), the rigid-group test of descriptor moves and the pose confirmation of
/// misses. The expected set itself (what counts as a miss) is VisibilityEvidence's.

#include <dekf/backend/BackendParams.h>
#include <dekf/backend/LandmarkMap.h>
#include <dekf/backend/PoseConsensus.h>
#include <dekf/backend/StepObservations.h>
#include <dekf/backend/VisibilityEvidence.h>

#include <map>
#include <vector>

namespace dekf::backend
{
/// Relative-consistency core: indices (into `obs`) of the largest set of observations whose
/// pairwise distances agree with the map's (a test independent of the robot pose; exhaustive up
/// to kExhaustiveCoreSize observations, greedy above). `gate_probability` sets the 1-D
/// chi-square bound of each pair. With `bearing_test` (planar range-bearing), a pair must also
/// agree in direction given the robot's heading and its variance (backend core_bearing_test).
std::vector<size_t> consistentCore(const core::Step& step,
                                   const std::vector<StaticObservation>& obs,
                                   const LandmarkMap& map, double gate_probability,
                                   bool bearing_test = false);
/// Observations up to which the core is searched exhaustively (2^12 subsets).
constexpr size_t kExhaustiveCoreSize = 12;

/// Position-agreeing evidence of a landmark observed at `p_world` outside its gate: the count
/// of consecutive agreeing observations, restarting at 1 when `p_world` is farther than
/// `agreement_m` from their running mean (r.ev_p).
int agreeingEvidence(LandmarkRecord& r, const Eigen::VectorXd& p_world, double agreement_m);

/// One miss of a landmark expected in view (evidence `ev`: 1 its surface is still there, 2 the
/// depth is farther). True when it makes the landmark outgoing: outgoing_evidence_steps strong
/// misses in a row, or outgoing_weak_steps misses of either kind by a landmark reliably found
/// before the streak.
bool countMiss(LandmarkRecord& r, int ev, const BackendParams& p);

/// Moves of descriptor-associated landmarks come in rigid groups (ingoing_min_group): pending
/// moves of the last ingoing_group_window_steps steps, and the clique test on them.
/// Room structure: a landmark on the floor (world z = 0, the robot's ground plane) never moves.
/// On the floor: its height below the chi-square gate (1 DoF, gate_probability) of its own
/// height variance `var_z`, and below static_floor_band_m (0: no floor test). A floor landmark's
/// height is its estimation error; a box's bottom edge 3 cm up, known to a few millimetres, is
/// not the floor.
bool onFloor(double z, double var_z, const BackendParams& p);

class RigidGroups
{
   public:
    void configure(const BackendParams& p) { p_ = p; }
    /// Records the move of landmark `id` from `p_old` to `p_new` at `step`; true when it has at
    /// least min_group - 1 rigid partners and its old place is not on the floor
    /// (`old_on_floor`: LandmarkMap::onFloor).
    bool confirms(core::LandmarkId id, const Eigen::VectorXd& p_old, const Eigen::VectorXd& p_new,
                  size_t step, int min_group, int dim, bool old_on_floor);

   private:
    struct PendingMove
    {
        Eigen::VectorXd p_old, p_new;
        size_t step = 0;
    };
    BackendParams p_;
    std::map<core::LandmarkId, PendingMove> pending_moves_;
};

/// A miss counts only while the robot pose is confirmed (relative_consistency): an observation
/// updated the main filter at most pose_confirmation_steps steps ago.
class PoseConfirmation
{
   public:
    /// Called once a step after the update (`updated`: an observation updated the main
    /// filter); whether misses count at this step.
    bool confirmed(bool updated, size_t step, const BackendParams& p);

   private:
    size_t last_confirmed_step_ = 0;
    bool has_confirmed_ = false;
};

class ChangeDetector
{
   public:
    void configure(const BackendParams& p, const InnovationGates& gates, Policy policy);
    /// Landmark state analysis runs (every policy but naive and gated).
    bool analyses() const { return analyse_; }

    /// Verdicts on the active static observations (same indices as `statics`): by policy,
    /// then for 3-D points the frame's pose consensus (PoseConsensus.h: a gate failure is
    /// evidence only when a majority of the frame's matches confirms the filter's pose and the
    /// observation is not one of them), for 2-D observations the relative-consistency core or
    /// the individual gate.
    std::vector<StaticVerdict> judge(const core::Step& step,
                                     const std::vector<StaticObservation>& statics,
                                     const StaticGate& gate, const LandmarkMap& map);
    /// Ingoing evidence of the rejected active observations (none where `vis` finds the old
    /// place still showing the landmark: a look-alike was matched); landmarks with enough of it
    /// join obs.ingoing.
    void countIngoing(const core::Step& step, const StepAssociation& a,
                      const std::vector<StaticVerdict>& verdicts, const StaticGate& gate,
                      StepObservations& obs, LandmarkMap& map, const VisibilityEvidence& vis);
    /// The same for parked landmarks matched outside the gate of their place (obs.parked_moved;
    /// descriptor association on 3-D points, while the frame's pose consensus confirms the
    /// filter's pose).
    void countParkedIngoing(const core::Step& step, const StepAssociation& a, StepObservations& obs,
                            LandmarkMap& map, const VisibilityEvidence& vis);
    /// Declares the landmarks of `ingoing` moved (in order) and reports their observations.
    void declareIngoing(const ObservationList& ingoing, const core::Step& step, LandmarkMap& map,
                        std::vector<core::LandmarkId>& assoc) const;
    /// Lost landmarks observed again: where and what they become (LandmarkMap::declareRefound).
    void declareRefound(const ObservationList& refound, const core::Step& step,
                        LandmarkMap& map) const;

    /// Gate-failing evidence of landmark r observed as z: consecutive steps (landmark IDs) or
    /// agreeing positions (descriptors; positions from the current robot estimate).
    int evidence(LandmarkRecord& r, const core::LandmarkObservation& z, const core::Step& step,
                 const LandmarkMap& map);
    /// RigidGroups::confirms with the map's dimension.
    bool groupConfirms(core::LandmarkId id, const Eigen::VectorXd& p_old,
                       const Eigen::VectorXd& p_new, size_t step, int min_group, int dim,
                       bool old_on_floor)
    {
        return groups_.confirms(id, p_old, p_new, step, min_group, dim, old_on_floor);
    }
    /// A lost landmark matched by observation z: found again once the matches agree in
    /// position over refound_evidence_steps steps with refound_min_group rigid partners (always
    /// with landmark IDs).
    bool refoundConfirmed(core::LandmarkId id, LandmarkRecord& r,
                          const core::LandmarkObservation& z, const core::Step& step,
                          const LandmarkMap& map);
    /// Whether misses count at this step: PoseConfirmation::confirmed. (Requiring the pose
    /// consensus here too was measured worse: docs/backend.md, issue 12.)
    bool poseConfirmed(bool updated, size_t step) { return pose_.confirmed(updated, step, p_); }
    /// The pose consensus of the last judge() on 3-D points (empty otherwise).
    const PoseConsensus& consensus() const { return consensus_; }
    /// True when the consensus of the last judge() confirms the filter's robot pose.
    bool consensusConfirms() const { return consensus_confirms_; }

   private:
    /// A landmark (place `l`, covariance `P_l`) observed as z outside its gate: no evidence
    /// while its place still shows its surface (ingoing_old_place_check); otherwise true once
    /// the agreeing observations reach evidence_steps and, with `rigid`, the move has its rigid
    /// partners.
    bool moveConfirmed(core::LandmarkId id, LandmarkRecord& r, const core::LandmarkObservation& z,
                       const Eigen::VectorXd& l, const Eigen::MatrixXd& P_l, bool rigid,
                       const core::Step& step, const LandmarkMap& map,
                       const VisibilityEvidence& vis);

    BackendParams p_;
    InnovationGates gates_;
    Policy policy_ = Policy::Dynamic;
    bool analyse_ = true;
    RigidGroups groups_;
    PoseConfirmation pose_;
    /// 3-D points: the pose consensus decides (set by judge()).
    bool by_consensus_ = false;
    bool consensus_confirms_ = false;
    PoseConsensus consensus_;
    double pose_gate2_ = 0;  ///< chi-square bound (3 DoF) of consensus pose against the filter's
    double pose_gate2_se3_ = 0;  ///< the same, 6 DoF (pose = se3)
};

}  // namespace dekf::backend
