#pragma once
/// \file StepObservations.h
/// What the phases of DynamicEkfBackend::process hand to each other within one step: the
/// association, the observations sorted by what their landmark is, and the main filter's gate
/// and verdicts on the observations of its landmarks.

#include <dekf/backend/EkfSlam.h>
#include <dekf/core/Types.h>

#include <set>
#include <utility>
#include <vector>

namespace dekf::backend
{
/// Nearest landmarks by appearance kept per observation (StepAssociation::alternatives): the
/// right one among a couple of nearer look-alikes. In the trace of a moved shelf seen again
/// (random scene 6 of the tuning block) it was the nearest in 14 of the first 40
/// re-observations; more alternatives add look-alikes faster than right ones.
constexpr size_t kAppearanceAlternatives = 3;

/// Association phase: a landmark per observation.
struct StepAssociation
{
    /// Per observation: its landmark, a new landmark's ID, kNoId (descriptor association: a
    /// candidate for a new landmark) or kAmbiguous (neither used nor added).
    std::vector<core::LandmarkId> ids;
    /// Descriptor association: descriptor distance of each observation's match.
    std::vector<double> distance;
    /// The observations without ID were associated by appearance (descriptor association):
    /// evidence must agree in position and moves come in rigid groups.
    bool by_descriptor = false;
    /// Descriptor association: per observation its nearest landmarks by appearance (at most
    /// kAppearanceAlternatives, each within descriptor_max_distance, nearest first), whatever
    /// the association chose. The moved-object search (MovedObjectSearch.h) looks for a rigid
    /// move among them.
    std::vector<std::vector<std::pair<core::LandmarkId, double>>> alternatives;
};

/// An observation of a landmark of the main filter, with its prediction.
struct StaticObservation
{
    core::LandmarkId id;
    size_t obs;  ///< index into step.observations
    EkfSlam::Prediction pred;
    Eigen::VectorXd nu;  ///< innovation (set by the gate)
    /// Variance the update adds to the landmark before it (landmark_view_wander_m; set by the
    /// gate, which judges nu against it too).
    double wander_var = 0.0;
};

/// (landmark, observation index) pairs.
using ObservationList = std::vector<std::pair<core::LandmarkId, size_t>>;

/// The step's associated observations, by what their landmark is.
struct StepObservations
{
    std::vector<StaticObservation> statics;  ///< landmarks in the main filter
    ObservationList fresh;                   ///< new landmarks
    ObservationList dynamic;                 ///< dynamic landmarks (individual filters)
    ObservationList ingoing;                 ///< static landmarks found moved at this step
    ObservationList refound;                 ///< lost landmarks observed again
    ObservationList unpark;                  ///< parked landmarks, back into the filter
    /// Parked landmarks matched outside the gate of their place: evidence that they moved.
    ObservationList parked_moved;
    std::vector<size_t> new_candidates;  ///< descriptor association: unmatched
    std::set<core::LandmarkId> seen;     ///< landmarks observed at this step
};

/// The main filter's gate on `statics` (same indices).
struct StaticGate
{
    std::vector<bool> pass;    ///< within the individual chi-square gate
    std::vector<bool> active;  ///< taken into the update (max_updates_per_step)
    std::vector<size_t> act;   ///< indices of the active ones, in order
    size_t n_pass = 0;         ///< active and passing
};

/// What an active static observation does.
struct StaticVerdict
{
    bool accept = false;    ///< updates the main filter
    bool evidence = false;  ///< rejected, and evidence that its landmark moved
};

}  // namespace dekf::backend
