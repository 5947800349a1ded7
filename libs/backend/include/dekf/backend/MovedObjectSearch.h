#pragma once
/// \file MovedObjectSearch.h
/// Finding a moved object again by its shape, not landmark by landmark (issue 12, ingoing per
/// object). Seen again at its new place, an object's landmarks rarely win the association's
/// ratio test: its faces are seen from another side and distance, and the room's other surfaces
/// offer look-alikes as near in descriptor space. What singles the object out is that its
/// landmarks moved together: one rigid, upright move (a yaw about the vertical and a translation)
/// carries many of the map landmarks among the observations' appearance alternatives onto the
/// observations. The search looks for that move among the (observation, landmark) candidate
/// pairs; a move found again in several frames makes its landmarks ingoing.

#include <dekf/backend/LandmarkMap.h>
#include <dekf/backend/StepObservations.h>
#include <dekf/core/Types.h>

#include <Eigen/Core>
#include <cstddef>
#include <vector>

namespace dekf::backend
{
class VisibilityEvidence;

/// One candidate pair: an observation (world point from the current robot estimate) and a map
/// landmark of similar appearance somewhere else.
struct MoveCandidate
{
    size_t step = 0;                                  ///< step of the observation
    size_t obs = 0;                                   ///< index into that step's observations
    core::LandmarkId id = core::kNoId;                ///< the landmark
    Eigen::Vector3d p_obs = Eigen::Vector3d::Zero();  ///< observed point, world
    Eigen::Vector3d p_map = Eigen::Vector3d::Zero();  ///< landmark's place, world
    Eigen::Matrix3d S = Eigen::Matrix3d::Identity();  ///< observation + landmark covariance
};

/// An upright rigid move: p_new = Rz(yaw) p_old + t, and the candidates it explains.
struct RigidMove
{
    double yaw = 0;
    Eigen::Vector3d t = Eigen::Vector3d::Zero();
    std::vector<size_t> inliers;  ///< indices into the candidates (one per observation, landmark)
};

struct RigidMoveParams
{
    /// Chi-square bound (3 DoF) of a candidate's residual under the move (its S).
    double inlier_gate2 = 16.27;
    /// The landmarks of one body lie within this distance of each other (m).
    double extent_m = 1.5;
    /// Fewest candidates a move must explain.
    size_t min_inliers = 3;
};

/// Pairs closer than this in the plane (m) fix no yaw: they seed translation-only hypotheses.
constexpr double kMinYawBaselineM = 0.1;
/// Moves searched per step, each without the candidates of the ones before: a frame rarely shows
/// more than a couple of moved objects, and each round is a full search.
constexpr size_t kMaxMovesPerStep = 3;

/// The rigid upright move explaining most candidates (ties: the smaller summed residual, then
/// the first hypothesis in candidate order), empty when none explains min_inliers; one candidate
/// per landmark and per observation (step, index). Hypotheses
/// come from every candidate (translation only) and every pair of candidates within extent_m of
/// each other whose landmarks keep their distance and height difference; deterministic.
RigidMove findRigidMove(const std::vector<MoveCandidate>& c, const RigidMoveParams& p);

/// The phase: per step, candidate pairs from the association's alternatives, pooled over the
/// last ingoing_group_window_steps steps (a landmark found at its place leaves the pool), and
/// the rigid moves among them (several objects: each move's candidates are taken out before the
/// next search). A move whose candidates come from evidence_steps different steps is confirmed:
/// the landmarks it explains with this step's observations become ingoing.
class MovedObjectSearch
{
   public:
    void configure(const BackendParams& p, double gate2_3dof);
    /// Runs when the frame's pose consensus confirms the filter's pose (`pose_confirmed`), after
    /// the main update's acceptance (`assoc`: the landmark each observation updated there);
    /// adds (landmark, observation) pairs to obs.ingoing (landmarks of the main filter or
    /// parked) and obs.refound (landmarks already outgoing), none twice, and takes their
    /// observations out of the new-landmark candidates.
    void search(const core::Step& step, const StepAssociation& a,
                const std::vector<core::LandmarkId>& assoc, bool pose_confirmed,
                StepObservations& obs, LandmarkMap& map, const VisibilityEvidence& vis);

   private:
    BackendParams p_;
    RigidMoveParams rp_;
    std::vector<MoveCandidate> pool_;  ///< candidates of the window's steps
};

}  // namespace dekf::backend
