// Issue 5: the RGB-D side of the backend on a synthetic 3-D world (rgbd_world.h): descriptor
// association with the position gate, occlusion-aware outgoing, landmark management.
#include "rgbd_world.h"

#include <dekf/backend/DynamicEkfBackend.h>
#include <dekf/core/Config.h>
#include <gtest/gtest.h>

#include <cstdio>
#include <cstdlib>
#include <map>
#include <set>

using namespace dekf;
using namespace dekf::backend;
using core::LandmarkState;

namespace
{
// One lap is 314 steps: object A is mapped in laps 1-2, moved out of view in lap 2 (step 434),
// its old place seen at ~470 (outgoing), its new place at ~575 (ingoing).
constexpr size_t kChangeStep = 434;
constexpr int kSteps = 700;

const std::string kRgbdIni = std::string(DEKF_SOURCE_DIR) + "/config/rgbd.ini";

/// The shipped [backend] section of config/rgbd.ini, with the overrides this world needs.
BackendParams rgbdParams()
{
    const auto cfg = core::Config::fromFile(kRgbdIni);
    BackendParams p;
    p.load(cfg, "backend");
    // The world's start pose (rgbd_world.h: on the circle of radius 2.5 m, heading +y); the
    // rawlogs of the pipeline start at the origin instead.
    p.initial_x_m = 2.5;
    p.initial_theta_deg = 90;
    // Retire sooner than the shipped 150 frames: object A leaves the view at step 434 and the run
    // ends at 700, so with 150 no individual filter would be retired inside the run and the
    // retirement check (filters_after_peak_min < peak_filters) could not be tested.
    p.dynamic_retire_steps = 60;
    return p;
}

struct Result
{
    double max_err_m = 0, rms_err_m = 0, final_err_m = 0;
    double out_recall = 0, out_precision = 0, in_recall = 0, in_precision = 0;
    size_t out_events = 0, in_events = 0, false_out_static = 0, false_in_static = 0;
    size_t restored = 0;  ///< outgoing landmarks that returned to the map as static (existing)
    /// Dynamic (ingoing) landmarks that rejoined the main filter (dynamic_rejoin_observations):
    /// of the moved object, of anything else; the largest distance of a rejoined landmark of the
    /// moved object, static at the end, from its true (new) place.
    size_t rejoined = 0, rejoined_wrong = 0, rejoined_static_at_end = 0;
    double rejoined_err_max_m = 0;
    size_t occluded_tracks = 0, occluded_false_out = 0;
    size_t max_filter_landmarks = 0, pruned = 0;
    size_t peak_filters = 0, filters_after_peak_min = 1000;
    double ms_per_step = 0;
};

Result run(const rgbdsim::WorldConfig& wc, const BackendParams& p, uint32_t seed,
           bool strip_rgbd = false)
{
    rgbdsim::RgbdWorld w(wc, seed);
    DynamicEkfBackend be;
    be.setParams(p);
    std::map<core::LandmarkId, int> truth_of;  // backend id -> world landmark (-1 clutter)
    std::map<core::LandmarkId, size_t> created;
    std::set<core::LandmarkId> out_ids, in_ids, rejoined_ids;
    std::map<int, int> hidden_run;  // world landmark -> consecutive occluded steps
    std::set<int> occluded_long;
    Result res;
    double se = 0;
    bool peak_passed = false;
    for (size_t k = 0; k < static_cast<size_t>(wc.steps); ++k)
    {
        if (k == kChangeStep) w.change();
        core::Step s = w.next(k);
        if (strip_rgbd) s.rgbd.reset();
        be.process(s);
        const auto assoc = be.associations();
        EXPECT_EQ(assoc.size(), s.observations.size());
        for (size_t i = 0; i < assoc.size(); ++i)
            if (assoc[i] != core::kNoId && !truth_of.count(assoc[i]))
            {
                truth_of[assoc[i]] = w.last_truth[i];
                created[assoc[i]] = k;
            }
        for (const auto& e : be.takeEvents())
        {
            if (e.to == LandmarkState::Outgoing) out_ids.insert(e.id);
            if (e.to == LandmarkState::Ingoing) in_ids.insert(e.id);
            if (e.from == LandmarkState::Outgoing && e.to == LandmarkState::Existing)
                ++res.restored;
            if (e.from == LandmarkState::Ingoing && e.to == LandmarkState::Existing)
                rejoined_ids.insert(e.id);
            if (std::getenv("DEKF_DEBUG") && e.to != LandmarkState::New &&
                e.to != LandmarkState::Existing)
                std::printf("event step %zu id %lld -> %s truth %d obj %d\n", k,
                            static_cast<long long>(e.id), core::toString(e.to),
                            truth_of.count(e.id) ? truth_of[e.id] : -9,
                            truth_of.count(e.id) && truth_of[e.id] >= 0
                                ? w.lms[static_cast<size_t>(truth_of[e.id])].object
                                : -9);
        }
        std::set<int> hid(w.hidden_log.back().begin(), w.hidden_log.back().end());
        for (auto it = hidden_run.begin(); it != hidden_run.end();)
            it = hid.count(it->first) ? std::next(it) : hidden_run.erase(it);
        for (int j : hid)
            if (++hidden_run[j] >= p.outgoing_evidence_steps && !w.isMovedOrRemoved(j))
                occluded_long.insert(j);
        const double err = (be.robot().x.head<2>() - w.x_true.head<2>()).norm();
        res.max_err_m = std::max(res.max_err_m, err);
        se += err * err;
        res.final_err_m = err;
        res.max_filter_landmarks = std::max(
            res.max_filter_landmarks, be.mainFilter().numLandmarks() + be.individualFilters());
        const size_t nf = be.individualFilters();
        if (nf >= res.peak_filters && !peak_passed)
            res.peak_filters = nf;
        else if (nf < res.peak_filters)
            peak_passed = true;
        if (peak_passed) res.filters_after_peak_min = std::min(res.filters_after_peak_min, nf);
    }
    res.rms_err_m = std::sqrt(se / wc.steps);
    // Detection figures, by world landmark (several backend ids may map to one).
    std::set<int> moved_mapped, changed_mapped, out_true, in_true;
    for (const auto& [id, t] : truth_of)
    {
        if (t < 0 || created[id] >= kChangeStep) continue;
        if (w.lms[t].object == w.objectA()) moved_mapped.insert(t);
        if (w.isMovedOrRemoved(t)) changed_mapped.insert(t);
    }
    for (auto id : out_ids)
    {
        const int t = truth_of.count(id) ? truth_of[id] : -1;
        if (w.isMovedOrRemoved(t))
            out_true.insert(t);
        else
        {
            ++res.false_out_static;
            if (occluded_long.count(t)) ++res.occluded_false_out;
        }
    }
    size_t in_ok = 0;
    for (auto id : in_ids)
    {
        const int t = truth_of.count(id) ? truth_of[id] : -1;
        if (t >= 0 && w.lms[t].object == w.objectA())
            ++in_ok, in_true.insert(t);
        else
            ++res.false_in_static;
    }
    if (std::getenv("DEKF_DEBUG"))
        for (int t : changed_mapped)
            if (!out_true.count(t))
                std::printf("changed %d (object %d) without outgoing\n", t, w.lms[t].object);
    for (auto id : rejoined_ids)
    {
        const int t = truth_of.count(id) ? truth_of[id] : -1;
        if (t >= 0 && w.lms[t].object == w.objectA())
            ++res.rejoined;
        else
            ++res.rejoined_wrong;
    }
    for (const auto& l : be.landmarks())
    {
        if (!rejoined_ids.count(l.id) || l.cls != core::LandmarkClass::Static) continue;
        const int t = truth_of.count(l.id) ? truth_of[l.id] : -1;
        if (t < 0 || w.lms[t].object != w.objectA()) continue;
        ++res.rejoined_static_at_end;
        res.rejoined_err_max_m = std::max(res.rejoined_err_max_m, (l.p_world - w.lms[t].p).norm());
    }
    res.out_events = out_ids.size();
    res.in_events = in_ids.size();
    res.out_recall = changed_mapped.empty() ? 0 : double(out_true.size()) / changed_mapped.size();
    res.in_recall = moved_mapped.empty() ? 0 : double(in_true.size()) / moved_mapped.size();
    res.out_precision =
        out_ids.empty() ? 0 : double(out_ids.size() - res.false_out_static) / out_ids.size();
    res.in_precision = in_ids.empty() ? 0 : double(in_ok) / in_ids.size();
    res.occluded_tracks = occluded_long.size();
    res.pruned = be.prunedLandmarks();
    const auto st = be.stageSeconds();
    res.ms_per_step = 1e3 * (st.at("association") + st.at("filter")) / wc.steps;
    std::printf(
        "rgbd world seed %u: robot error max %.3f rms %.3f final %.3f m; outgoing recall %.2f "
        "precision %.2f (%zu events, %zu static); ingoing recall %.2f precision %.2f (%zu "
        "events); occluded static tracks %zu, outgoing among them %zu; map max %zu, pruned "
        "%zu; individual filters peak %zu, later min %zu; rejoined %zu (other %zu, static at "
        "the end %zu, max error %.3f m); %.2f ms/step\n",
        seed, res.max_err_m, res.rms_err_m, res.final_err_m, res.out_recall, res.out_precision,
        res.out_events, res.false_out_static, res.in_recall, res.in_precision, res.in_events,
        res.occluded_tracks, res.occluded_false_out, res.max_filter_landmarks, res.pruned,
        res.peak_filters, res.filters_after_peak_min, res.rejoined, res.rejoined_wrong,
        res.rejoined_static_at_end, res.rejoined_err_max_m, res.ms_per_step);
    return res;
}

}  // namespace

TEST(RgbdBackend, MovedAndRemovedObjectsDetectedStaticOnesKept)
{
    rgbdsim::WorldConfig wc;
    wc.steps = kSteps;
    wc.clutter_per_step = 2;
    for (uint32_t seed : {1u, 2u})
    {
        const Result r = run(wc, rgbdParams(), seed);
        EXPECT_GE(r.out_recall, 0.9) << seed;
        EXPECT_GE(r.out_precision, 0.9) << seed;
        EXPECT_GE(r.in_recall, 0.9) << seed;
        EXPECT_GE(r.in_precision, 0.9) << seed;
        // Static landmarks missed at random 30 % of the time, or hidden behind a pillar, stay.
        EXPECT_LE(r.false_out_static, 1u) << seed;
        EXPECT_GT(r.occluded_tracks, 10u) << seed;  // the scene does exercise occlusion
        EXPECT_EQ(r.occluded_false_out, 0u) << seed;
        EXPECT_LT(r.max_err_m, 0.15) << seed;
        EXPECT_LT(r.final_err_m, 0.10) << seed;
        EXPECT_LE(r.max_filter_landmarks, 400u);
        // Clutter (2 random features per step, seen once) is pruned.
        EXPECT_GT(r.pruned, static_cast<size_t>(wc.steps));
        // The moved object's individual filters are retired while it is out of view.
        EXPECT_GE(r.peak_filters, 8u) << seed;
        EXPECT_LT(r.filters_after_peak_min, r.peak_filters) << seed;
    }
}

// Issue 14, item 1, on the RGB-D side: with dynamic_rejoin_observations the moved object's
// landmarks, seen again and again at their new place, rejoin the main filter as static
// landmarks there; nothing else rejoins, and change detection and the robot are as without it.
TEST(RgbdBackend, SettledMovedObjectRejoinsTheMapAtItsNewPlace)
{
    rgbdsim::WorldConfig wc;
    wc.steps = kSteps;
    wc.clutter_per_step = 2;
    BackendParams p = rgbdParams();
    p.dynamic_rejoin_observations = 10;
    for (uint32_t seed : {1u, 2u})
    {
        const Result base = run(wc, rgbdParams(), seed);
        const Result r = run(wc, p, seed);
        EXPECT_EQ(base.rejoined + base.rejoined_wrong, 0u) << seed;  // 0: never (the paper)
        // Most of the moved object's ingoing landmarks rejoin, and only those.
        EXPECT_GE(r.rejoined, 5u) << seed;
        EXPECT_GE(double(r.rejoined), 0.5 * double(r.in_events)) << seed;
        EXPECT_EQ(r.rejoined_wrong, 0u) << seed;
        EXPECT_EQ(r.rejoined_static_at_end, r.rejoined) << seed;  // it does not move again
        EXPECT_LT(r.rejoined_err_max_m, 0.10) << seed;  // at the new place, not the old one
        EXPECT_GE(r.in_recall, 0.9) << seed;
        EXPECT_GE(r.out_precision, 0.9) << seed;
        EXPECT_LT(r.max_err_m, 0.15) << seed;
        EXPECT_LT(r.final_err_m, 0.10) << seed;
    }
}

TEST(RgbdBackend, WithoutDepthImageOccludedLandmarksTurnOutgoing)
{
    // The fallback (Visibility model, no depth image) on the same scene: pillars hide static
    // landmarks and some are declared outgoing; the depth test is what keeps them.
    rgbdsim::WorldConfig wc;
    const Result r = run(wc, rgbdParams(), 1, /*strip_rgbd=*/true);
    EXPECT_GT(r.false_out_static, 0u);
    // Seen again at their old place when the pillar no longer hides them, they return to the
    // map as static landmarks instead of being declared moved (ingoing).
    EXPECT_GT(r.restored, 0u);
    EXPECT_LE(r.false_in_static, 1u);
}

TEST(RgbdBackend, WrongDescriptorMatchesDoNotBreakTheFilter)
{
    rgbdsim::WorldConfig wc;
    wc.steps = kSteps;
    wc.wrong_desc_prob = 0.04;
    const Result r = run(wc, rgbdParams(), 3);
    EXPECT_LT(r.max_err_m, 0.15);
    EXPECT_LT(r.final_err_m, 0.10);
    EXPECT_GE(r.out_recall, 0.9);
    EXPECT_GE(r.in_recall, 0.9);
    EXPECT_GE(r.in_precision, 0.9);
    EXPECT_GE(r.out_precision, 0.9);
}

TEST(RgbdBackend, MapBoundRespected)
{
    rgbdsim::WorldConfig wc;
    wc.steps = 300;
    auto p = rgbdParams();
    p.max_landmarks = 120;
    const Result r = run(wc, p, 4);
    EXPECT_LE(r.max_filter_landmarks, 120u);
    EXPECT_EQ(r.max_filter_landmarks, 120u);  // the world has more: the bound is reached
    EXPECT_LT(r.max_err_m, 0.2);
}

TEST(RgbdBackend, PruningOffKeepsClutter)
{
    rgbdsim::WorldConfig wc;
    wc.steps = 150;
    wc.clutter_per_step = 2;
    auto p = rgbdParams();
    p.prune_min_observations = 0;
    p.quality_min_ratio = 0;  // both removal rules off (the quality rule also removes clutter)
    const Result r = run(wc, p, 5);
    EXPECT_EQ(r.pruned, 0u);
    EXPECT_GT(r.max_filter_landmarks, 250u);  // every clutter feature stays in the filter
}

TEST(RgbdBackend, LandmarkEstimatesCarryOldPlaceAndSteps)
{
    rgbdsim::WorldConfig wc;
    wc.steps = 600;
    rgbdsim::RgbdWorld w(wc, 1);
    DynamicEkfBackend be;
    be.setParams(rgbdParams());
    for (size_t k = 0; k < 600; ++k)
    {
        if (k == kChangeStep) w.change();
        be.process(w.next(k));
    }
    size_t with_old = 0;
    for (const auto& l : be.landmarks())
    {
        EXPECT_LE(l.first_step, l.last_seen_step);
        EXPECT_LT(l.last_seen_step, 600u);
        if (l.has_old_place)
        {
            ++with_old;
            // Old place: the front of object A at y = -3.5 (or B at y = 3.6).
            EXPECT_NEAR(std::abs(l.p_old.y()), 3.55, 0.15);
        }
    }
    EXPECT_GE(with_old, 9u);
    const auto st = be.stageSeconds();
    EXPECT_GT(st.at("association"), 0.0);
    EXPECT_GT(st.at("filter"), 0.0);
}

TEST(RgbdBackend, ShippedConfigLoadsAndBadValuesThrow)
{
    const auto cfg = core::Config::fromFile(kRgbdIni);
    BackendParams p;
    p.load(cfg, "backend");
    for (const auto& s : cfg.sections())  // the other stages' sections are not read here
        if (s != "backend") cfg.markSectionUsed(s);
    EXPECT_NO_THROW(cfg.checkAllUsed());  // every [backend] key is a BackendParams member
    EXPECT_EQ(p.association, "descriptor");
    EXPECT_GT(p.max_updates_per_step, 0);
    const auto bad = core::Config::fromText("[backend]\ndescriptor_ratio = 1.5\n");
    EXPECT_THROW(p.load(bad, "backend"), core::ConfigError);
    const auto bad2 = core::Config::fromText("[backend]\nmax_landmarks = -1\n");
    EXPECT_THROW(p.load(bad2, "backend"), core::ConfigError);
    const auto bad3 = core::Config::fromText("[backend]\nrefound_min_group = -1\n");
    EXPECT_THROW(p.load(bad3, "backend"), core::ConfigError);
    const auto bad4 = core::Config::fromText("[backend]\noutgoing_weak_min_hit_ratio = 1.5\n");
    EXPECT_THROW(p.load(bad4, "backend"), core::ConfigError);
    const auto bad5 = core::Config::fromText("[backend]\noutgoing_weak_view_distance_m = -0.1\n");
    EXPECT_THROW(p.load(bad5, "backend"), core::ConfigError);
}

TEST(RgbdBackend, ObservationWithoutDescriptorOrIdThrows)
{
    auto p = rgbdParams();
    DynamicEkfBackend be;
    be.setParams(p);
    core::Step s;
    s.model = core::ObservationModel::Point3D;
    s.source = "x.rawlog record 3";
    core::LandmarkObservation o;
    o.z = Eigen::Vector3d(0, 0, 2);
    o.R = Eigen::Matrix3d::Identity() * 1e-4;
    s.observations.push_back(o);
    try
    {
        be.process(s);
        FAIL() << "no throw";
    }
    catch (const std::runtime_error& e)
    {
        EXPECT_NE(std::string(e.what()).find("x.rawlog record 3"), std::string::npos);
    }
}
