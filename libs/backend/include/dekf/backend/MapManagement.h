#pragma once
/// \file MapManagement.h
/// Map management phase: which observations the step uses when it has more than it needs
/// (selection spread over the image grid, strongest response first), which unmatched
/// observations become landmarks (target_matched_per_step, max_new_per_step, max_landmarks),
/// eviction to make room (parking), re-entry of parked landmarks, pruning of weak and
/// unreliable landmarks, and forgetting of long-lost ones.

#include <dekf/backend/BackendParams.h>
#include <dekf/backend/LandmarkMap.h>
#include <dekf/backend/StepObservations.h>
#include <dekf/backend/VisibilityEvidence.h>

#include <set>
#include <vector>

namespace dekf::backend
{
/// Selection grid over the image: 8 x 6 cells are square on a 4:3 image (80 px on VGA), a
/// few times the spacing of the detector's strongest keypoints, so that a cap keeps the
/// observations spread over the whole view rather than on the most textured object.
constexpr int kSelectionGridX = 8;
constexpr int kSelectionGridY = 6;

/// At most `cap` of the observations `cand` (indices into step.observations): round robin over
/// the grid cells of their pixels, the strongest response first in each round; the result is
/// sorted. Observations without a pixel share the first cell; the image size is the depth
/// image's, else the observations' extent.
std::vector<size_t> spreadSelect(const core::Step& step, const std::vector<size_t>& cand,
                                 size_t cap);

/// max_updates_per_step (`cap` > 0): the passing and the failing observations each chosen by
/// spreadSelect; the others are left out of the update and of the core test (gate.active,
/// gate.act and gate.n_pass updated).
void selectForUpdate(const core::Step& step, const std::vector<StaticObservation>& statics,
                     size_t cap, StaticGate& gate);

class MapManager
{
   public:
    void configure(const BackendParams& p) { p_ = p; }

    /// Observations left out by the cap: not reported as used; those within the gate still
    /// confirm their landmark (pruning counts acceptances by the gate, not updates).
    void confirmLeftOut(const std::vector<StaticObservation>& statics, const StaticGate& gate,
                        LandmarkMap& map, const VisibilityEvidence& vis,
                        std::vector<core::LandmarkId>& assoc) const;
    /// Parked landmarks observed within the gate of their place re-enter the main filter.
    void unpark(const ObservationList& unpark, const core::Step& step, LandmarkMap& map) const;
    /// Descriptor association: the unmatched observations that become landmarks (appended to
    /// obs.fresh with new IDs): as many as the step needs (`n_matched`: observations matched
    /// and within their gate), bounded per step and by the map size, spread and strongest first.
    void selectNew(const core::Step& step, size_t n_matched, StepObservations& obs,
                   LandmarkMap& map, std::vector<core::LandmarkId>& assoc);
    /// Records and main-filter landmarks (one joint addition) for the new landmarks.
    void createNew(const ObservationList& fresh, const core::Step& step, LandmarkMap& map,
                   core::BackendStats& stats) const;
    /// Pruning (fewer than prune_min_observations acceptances in prune_window_steps, or a
    /// match quality under quality_min_ratio) and forgetting (lost for forget_lost_steps).
    void pruneAndForget(const core::Step& step, LandmarkMap& map);
    /// Landmarks found again may have pushed the map over max_landmarks: evicts the excess.
    void enforceBound(const std::set<core::LandmarkId>& seen, const core::Step& step,
                      LandmarkMap& map);
    /// Parks up to `count` static landmarks not seen at this step (fewest acceptances, then
    /// unseen the longest, at least prune_window_steps); returns how many.
    size_t evictForRoom(size_t count, const std::set<core::LandmarkId>& seen,
                        const core::Step& step, LandmarkMap& map);

    size_t pruned() const { return pruned_; }
    size_t evicted() const { return evicted_; }

   private:
    BackendParams p_;
    size_t pruned_ = 0;
    size_t evicted_ = 0;
};

}  // namespace dekf::backend
