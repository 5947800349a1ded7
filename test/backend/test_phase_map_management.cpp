// Issue 12, item 6: the map-management phase in isolation (selection over the image grid,
// the cap on the update, new-landmark budget, eviction, pruning, forgetting).
#include "phase_fixtures.h"

#include <dekf/backend/MapManagement.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <array>

using namespace dekf;
using namespace dekf::backend;
using namespace dekf::backend::test;

namespace
{
constexpr auto k3D = core::ObservationModel::Point3D;

/// A step without depth image, observations at pixels (u, v) with responses: the grid spans
/// the candidates' pixel extent.
core::Step pixelStep(const std::vector<std::array<double, 3>>& uvr)
{
    auto step = makeStep(k3D);
    for (const auto& [u, v, resp] : uvr)
    {
        auto o = makeObs(Eigen::Vector3d(0, 0, 2), 0.01);
        o.u_px = u;
        o.v_px = v;
        o.response = resp;
        step.observations.push_back(o);
    }
    return step;
}
}  // namespace

TEST(PhaseMapManagement, SpreadSelectPrefersOtherCellsOverTheStrongestCluster)
{
    // Five strong observations in one grid cell (top-left), two weak ones elsewhere.
    const auto step = pixelStep({{10, 10, 9},
                                 {12, 11, 8},
                                 {14, 12, 7},
                                 {16, 13, 6},
                                 {18, 14, 5},
                                 {400, 300, 1},
                                 {600, 20, 0.5}});
    const std::vector<size_t> cand = {0, 1, 2, 3, 4, 5, 6};
    // Cap 3: the strongest of the cluster and the best of each other cell (sorted indices).
    EXPECT_EQ(spreadSelect(step, cand, 3), (std::vector<size_t>{0, 5, 6}));
    // Cap 4: the second round takes the cluster's next strongest.
    EXPECT_EQ(spreadSelect(step, cand, 4), (std::vector<size_t>{0, 1, 5, 6}));
    // Within the cap: all, unchanged.
    EXPECT_EQ(spreadSelect(step, {4, 2}, 5), (std::vector<size_t>{4, 2}));
    EXPECT_EQ(kSelectionGridX * kSelectionGridY, 48);
}

TEST(PhaseMapManagement, CapSelectsPassingAndFailingSeparately)
{
    const auto step = pixelStep({{10, 10, 9}, {12, 11, 8}, {400, 300, 1}, {600, 20, 0.5}});
    std::vector<StaticObservation> statics;
    for (size_t k = 0; k < 4; ++k) statics.push_back({static_cast<core::LandmarkId>(k), k, {}, {}});
    StaticGate gate;
    gate.pass = {true, true, true, false};
    gate.active.assign(4, true);
    gate.n_pass = 3;
    selectForUpdate(step, statics, 2, gate);
    // Passing: 3 > cap 2, spread: obs 0 and obs 2; failing: 1 <= cap, kept.
    EXPECT_EQ(gate.active, (std::vector<bool>{true, false, true, true}));
    EXPECT_EQ(gate.act, (std::vector<size_t>{0, 2, 3}));
    EXPECT_EQ(gate.n_pass, 2u);
}

namespace
{
/// A map of `n` 3-D landmarks in the main filter (ids 1..n) created at step 0.
LandmarkMap filledMap(int n, const core::Step& step)
{
    auto map = makeMap(k3D);
    for (int k = 1; k <= n; ++k)
    {
        auto& r = addLandmark(map, k, makeObs(Eigen::Vector3d(0.1 * k, 0, 2), 0.01), step);
        r.first_step = 0;
        r.n_acc = static_cast<size_t>(k);  // landmark k accepted k times
    }
    return map;
}
}  // namespace

TEST(PhaseMapManagement, EvictionParksTheLeastConfirmedUnseenLandmarks)
{
    BackendParams p;
    p.prune_window_steps = 5;
    MapManager m;
    m.configure(p);
    auto step = makeStep(k3D, 0);
    auto map = filledMap(5, step);
    step.index = 10;
    EXPECT_EQ(m.evictForRoom(2, {1}, step, map), 2u);  // 1 was seen: 2 and 3 go
    EXPECT_TRUE(map.at(2).parked && map.at(3).parked);
    EXPECT_EQ(map.at(2).key, -1);
    EXPECT_EQ(map.at(2).last_p.size(), 3);
    EXPECT_FALSE(map.at(1).parked);
    EXPECT_EQ(map.filter().numLandmarks(), 3u);
    EXPECT_EQ(m.evicted(), 2u);
    // Landmarks seen within prune_window_steps are not evicted.
    step.index = 3;
    auto fresh = filledMap(3, makeStep(k3D, 0));
    for (auto& [id, r] : fresh.records()) r.last_seen = 1;
    EXPECT_EQ(m.evictForRoom(3, {}, step, fresh), 0u);
}

TEST(PhaseMapManagement, PruningRemovesWeakLandmarksAfterTheWindow)
{
    BackendParams p;
    p.prune_min_observations = 3;
    p.prune_window_steps = 5;
    MapManager m;
    m.configure(p);
    auto step = makeStep(k3D, 0);
    auto map = filledMap(4, step);
    step.index = 4;  // within the window: nothing pruned
    m.pruneAndForget(step, map);
    EXPECT_EQ(map.records().size(), 4u);
    step.index = 5;
    m.pruneAndForget(step, map);  // landmarks 1 and 2 (n_acc 1, 2 < 3) go
    EXPECT_EQ(map.records().size(), 2u);
    EXPECT_EQ(map.records().count(1), 0u);
    EXPECT_EQ(map.filter().numLandmarks(), 2u);
    EXPECT_EQ(m.pruned(), 2u);
}

TEST(PhaseMapManagement, ForgettingDropsLongLostLandmarks)
{
    BackendParams p;
    p.forget_lost_steps = 10;
    MapManager m;
    m.configure(p);
    auto step = makeStep(k3D, 0);
    auto map = filledMap(2, step);
    map.declareOutgoing(map.at(1), step);
    step.index = 10;
    m.pruneAndForget(step, map);
    EXPECT_EQ(map.records().count(1), 1u);
    step.index = 11;
    m.pruneAndForget(step, map);
    EXPECT_EQ(map.records().count(1), 0u);
    EXPECT_EQ(map.records().count(2), 1u);  // in the filter: never forgotten
    EXPECT_EQ(m.pruned(), 0u);
}

TEST(PhaseMapManagement, NewLandmarksOnlyAsManyAsTheStepNeeds)
{
    BackendParams p;
    p.target_matched_per_step = 4;
    p.max_landmarks = 4;
    MapManager m;
    m.configure(p);
    auto step = pixelStep({{10, 10, 3}, {300, 200, 2}, {600, 400, 1}});
    auto map = filledMap(2, makeStep(k3D, 0));
    StepObservations obs;
    obs.new_candidates = {0, 1, 2};
    std::vector<core::LandmarkId> assoc(step.observations.size(), core::kNoId);
    // 1 matched: 3 wanted, but room for 2 only (bound 4, 2 held).
    m.selectNew(step, 1, obs, map, assoc);
    ASSERT_EQ(obs.fresh.size(), 2u);
    EXPECT_EQ(obs.fresh[0],
              (std::pair<core::LandmarkId, size_t>{LandmarkMap::kFirstInternalId, 0}));
    EXPECT_EQ(assoc[1], LandmarkMap::kFirstInternalId + 1);
    core::BackendStats stats;
    m.createNew(obs.fresh, step, map, stats);
    EXPECT_EQ(map.filter().numLandmarks(), 4u);
    EXPECT_EQ(stats.landmarks_created, 2u);
    const auto events = map.takeEvents();
    ASSERT_EQ(events.size(), 2u);
    EXPECT_EQ(events[0].to, core::LandmarkState::New);
    // Enough matched: none.
    StepObservations enough;
    enough.new_candidates = {0, 1, 2};
    m.selectNew(step, 4, enough, map, assoc);
    EXPECT_TRUE(enough.fresh.empty());
}
