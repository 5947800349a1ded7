// Issue 12, item 6: the change-detection phase in isolation (evidence counting, rigid groups,
// pose confirmation, the relative-consistency core, the verdicts) and the expected-set
// strategies (field of view, depth image).
#include "phase_fixtures.h"

#include <dekf/backend/ChangeDetection.h>
#include <dekf/backend/MainUpdate.h>
#include <dekf/backend/VisibilityEvidence.h>
#include <gtest/gtest.h>

#include <algorithm>

using namespace dekf;
using namespace dekf::backend;
using namespace dekf::backend::test;

namespace
{
constexpr auto kRB = core::ObservationModel::RangeBearing2D;
constexpr auto k3D = core::ObservationModel::Point3D;

/// Adds the observation `z` (sigma per axis) of map landmark `id` to the step, and the landmark
/// with its prediction to `statics`.
void observeStatic(LandmarkMap& map, core::Step& step, std::vector<StaticObservation>& statics,
                   core::LandmarkId id, const Eigen::VectorXd& z, double sigma)
{
    step.observations.push_back(makeObs(z, sigma));
    statics.push_back({id,
                       step.observations.size() - 1,
                       map.filter().predict(map.at(id).key, map.model(), step.T_robot_sensor,
                                            step.observations.back().R),
                       {}});
}
}  // namespace

TEST(PhaseChangeDetection, AgreeingEvidenceCountsOnlyAgreeingPositions)
{
    LandmarkRecord r;
    const double agree = 0.15;
    EXPECT_EQ(agreeingEvidence(r, Eigen::Vector3d(1, 0, 0), agree), 1);
    EXPECT_EQ(agreeingEvidence(r, Eigen::Vector3d(1.1, 0, 0), agree), 2);
    EXPECT_NEAR(r.ev_p[0], 1.05, 1e-12);  // running mean
    EXPECT_EQ(agreeingEvidence(r, Eigen::Vector3d(1.0, 0.1, 0), agree), 3);
    // A position far from the running mean restarts the count there.
    EXPECT_EQ(agreeingEvidence(r, Eigen::Vector3d(3, 0, 0), agree), 1);
    EXPECT_EQ(r.ev_p, Eigen::VectorXd(Eigen::Vector3d(3, 0, 0)));
}

TEST(PhaseChangeDetection, StrongMissesMakeALandmarkOutgoing)
{
    BackendParams p;  // outgoing_evidence_steps = 5, no weak misses
    LandmarkRecord r;
    for (int k = 1; k < p.outgoing_evidence_steps; ++k) EXPECT_FALSE(countMiss(r, 2, p)) << k;
    EXPECT_TRUE(countMiss(r, 2, p));
    // A weak miss (surface still there) breaks the strong streak.
    LandmarkRecord s;
    for (int k = 0; k < 10; ++k) EXPECT_FALSE(countMiss(s, k % 2 ? 1 : 2, p)) << k;
}

TEST(PhaseChangeDetection, WeakMissesCountOnlyForReliableLandmarks)
{
    BackendParams p;
    p.outgoing_weak_steps = 3;
    p.outgoing_weak_min_hit_ratio = 0.5;
    p.quality_min_attempts = 10;
    LandmarkRecord reliable;
    reliable.attempts = 20;
    reliable.hits = 15;
    EXPECT_FALSE(countMiss(reliable, 1, p));
    EXPECT_FALSE(countMiss(reliable, 1, p));
    EXPECT_TRUE(countMiss(reliable, 1, p));
    EXPECT_EQ(reliable.weak_miss, 0);
    LandmarkRecord unreliable;  // found in 5 of 20 views
    unreliable.attempts = 20;
    unreliable.hits = 5;
    for (int k = 0; k < 6; ++k) EXPECT_FALSE(countMiss(unreliable, 1, p)) << k;
}

TEST(PhaseChangeDetection, RigidGroupNeedsMutuallyConsistentPartners)
{
    BackendParams p;
    p.ingoing_group_window_steps = 10;
    RigidGroups g;
    g.configure(p);
    const Eigen::Vector3d t(0.5, 0.3, 0);  // the object moved by t
    const Eigen::Vector3d a(1, 1, 0.5), b(1.3, 1, 0.5), c(1, 1.2, 0.7), d(1.1, 1.1, 0.6);
    EXPECT_TRUE(g.confirms(1, a, a + t, 0, 1, 3, false));  // min_group 1: alone
    EXPECT_FALSE(g.confirms(1, a, a + t, 0, 3, 3, false));
    EXPECT_FALSE(g.confirms(2, b, b + t, 0, 3, 3, false));
    // Landmark 4 moved elsewhere: not a partner of the others.
    EXPECT_FALSE(g.confirms(4, d, d + Eigen::Vector3d(-1, 0, 0), 1, 3, 3, false));
    EXPECT_TRUE(g.confirms(3, c, c + t, 1, 3, 3, false));
    // The pending moves expire after the window.
    EXPECT_FALSE(g.confirms(5, a, a + t, 20, 2, 3, false));
    // The floor is room structure and never moves (LandmarkMap::onFloor says which is).
    EXPECT_FALSE(g.confirms(6, a, a + t, 0, 1, 3, true));
}

TEST(PhaseChangeDetection, OnTheFloorIsWithinTheLandmarksOwnHeightGate)
{
    BackendParams p;
    p.gate_probability = 0.999;  // gate 3.29 sigma (1 DoF)
    p.static_floor_band_m = 0.05;
    EXPECT_TRUE(onFloor(0.004, 0.0015 * 0.0015, p));   // a floor landmark: 2.7 sigma
    EXPECT_TRUE(onFloor(-0.003, 0.001 * 0.001, p));    // below the floor is the floor too
    EXPECT_FALSE(onFloor(0.006, 0.0015 * 0.0015, p));  // 4 sigma above it
    EXPECT_FALSE(onFloor(0.03, 0.002 * 0.002, p));     // a shelf's bottom board
    // A poorly known height does not make a landmark far up the floor: the band bounds the gate.
    EXPECT_FALSE(onFloor(0.08, 0.05 * 0.05, p));
    EXPECT_TRUE(onFloor(0.04, 0.05 * 0.05, p));
    p.static_floor_band_m = 0;  // no floor test
    EXPECT_FALSE(onFloor(0.0, 0.01, p));
}

TEST(PhaseChangeDetection, PoseConfirmationNeedsARecentUpdate)
{
    BackendParams p;
    p.pose_confirmation_steps = 2;
    PoseConfirmation c;
    EXPECT_FALSE(c.confirmed(false, 0, p));
    EXPECT_FALSE(c.confirmed(true, 1, p));  // the first update confirms from the next step on
    EXPECT_TRUE(c.confirmed(false, 2, p));
    EXPECT_TRUE(c.confirmed(false, 3, p));
    EXPECT_FALSE(c.confirmed(false, 4, p));
    EXPECT_TRUE(c.confirmed(true, 5, p));
    p.relative_consistency = false;
    PoseConfirmation off;
    EXPECT_TRUE(off.confirmed(false, 0, p));
}

namespace
{
/// Four range-bearing landmarks around the origin; observations of them all, the one of
/// landmark 3 displaced by `shift_m` (it moved).
struct CoreWorld
{
    LandmarkMap map = makeMap(kRB);
    core::Step step = makeStep(kRB, 1);
    std::vector<StaticObservation> statics;
    explicit CoreWorld(double shift_m)
    {
        const std::vector<Eigen::Vector2d> z0 = {{4, 0.3}, {6, -0.8}, {5, 1.5}, {7, 2.5}};
        for (size_t k = 0; k < z0.size(); ++k)
            addLandmark(map, static_cast<core::LandmarkId>(k + 1), makeObs(z0[k], 0.01), step);
        for (size_t k = 0; k < z0.size(); ++k)
        {
            Eigen::Vector2d z = z0[k];
            if (k == 2) z[0] += shift_m;
            observeStatic(map, step, statics, static_cast<core::LandmarkId>(k + 1), z, 0.01);
        }
    }
};
}  // namespace

TEST(PhaseChangeDetection, ConsistentCoreLeavesTheMovedLandmarkOut)
{
    CoreWorld still(0.0);
    EXPECT_EQ(consistentCore(still.step, still.statics, still.map, 0.999),
              (std::vector<size_t>{0, 1, 2, 3}));
    CoreWorld moved(1.0);
    EXPECT_EQ(consistentCore(moved.step, moved.statics, moved.map, 0.999),
              (std::vector<size_t>{0, 1, 3}));
}

// core_bearing_test: a landmark moved on a circle about another keeps their distance, so the
// distance test alone takes the pair as consistent; its direction does not agree with the map
// given the robot's heading, so with the bearing test the pair is no core.
TEST(PhaseChangeDetection, ConsistentCoreWithTheBearingTestLeavesAChanceDistanceOut)
{
    auto world = [](double turn_rad)
    {
        CoreWorld w(0.0);
        const Eigen::Vector2d z1(4, 0.3), z2(6, -0.8);
        const Eigen::Vector2d p1 = z1[0] * Eigen::Vector2d(std::cos(z1[1]), std::sin(z1[1]));
        const Eigen::Vector2d p2 = z2[0] * Eigen::Vector2d(std::cos(z2[1]), std::sin(z2[1]));
        const Eigen::Vector2d q2 = p1 + Eigen::Rotation2Dd(turn_rad) * (p2 - p1);
        w.statics.clear();
        observeStatic(w.map, w.step, w.statics, 1, z1, 0.01);
        observeStatic(w.map, w.step, w.statics, 2,
                      Eigen::Vector2d(q2.norm(), std::atan2(q2.y(), q2.x())), 0.01);
        return w;
    };
    const CoreWorld still = world(0.0), moved = world(M_PI / 2);
    EXPECT_EQ(consistentCore(still.step, still.statics, still.map, 0.999, true),
              (std::vector<size_t>{0, 1}));
    EXPECT_EQ(consistentCore(moved.step, moved.statics, moved.map, 0.999, false),
              (std::vector<size_t>{0, 1}));
    EXPECT_EQ(consistentCore(moved.step, moved.statics, moved.map, 0.999, true).size(), 1u);
}

TEST(PhaseChangeDetection, VerdictsByPolicy)
{
    BackendParams p;
    InnovationGates gates;
    gates.set(p.gate_probability);
    CoreWorld w(1.0);
    StaticGate gate = gateStatics(w.step, w.statics, w.map, gates);
    ASSERT_EQ(gate.pass, (std::vector<bool>{true, true, false, true}));
    ChangeDetector d;
    d.configure(p, gates, Policy::Dynamic);
    auto v = d.judge(w.step, w.statics, gate, w.map);
    EXPECT_TRUE(v[0].accept && v[1].accept && v[3].accept);
    EXPECT_FALSE(v[2].accept);
    EXPECT_TRUE(v[2].evidence);
    d.configure(p, gates, Policy::Gated);  // a gate failure is an outlier, no evidence
    v = d.judge(w.step, w.statics, gate, w.map);
    EXPECT_FALSE(v[2].accept);
    EXPECT_FALSE(v[2].evidence);
    d.configure(p, gates, Policy::Naive);  // everything updates
    v = d.judge(w.step, w.statics, gate, w.map);
    EXPECT_TRUE(v[2].accept);
}

TEST(PhaseChangeDetection, IngoingAfterEvidenceSteps)
{
    BackendParams p;  // evidence_steps = 3
    InnovationGates gates;
    gates.set(p.gate_probability);
    ChangeDetector d;
    d.configure(p, gates, Policy::Dynamic);
    FieldOfViewEvidence vis;
    vis.configure(p);
    for (int k = 1; k <= p.evidence_steps; ++k)
    {
        CoreWorld w(1.0);
        w.map.at(3).mismatch = k - 1;  // earlier steps' evidence
        StepObservations obs;
        obs.statics = w.statics;
        StaticGate gate = gateStatics(w.step, obs.statics, w.map, gates);
        const auto v = d.judge(w.step, obs.statics, gate, w.map);
        d.countIngoing(w.step, StepAssociation{}, v, gate, obs, w.map, vis);
        if (k < p.evidence_steps)
            EXPECT_TRUE(obs.ingoing.empty()) << k;
        else
            EXPECT_EQ(obs.ingoing, (ObservationList{{3, 2}}));
    }
}

TEST(PhaseVisibilityEvidence, FieldOfViewMissesDeclareOutgoing)
{
    BackendParams p;  // outgoing_evidence_steps = 5
    FieldOfViewEvidence vis;
    vis.configure(p);
    auto map = makeMap(kRB);
    auto step = makeStep(kRB);
    step.fov.max_range_m = 10.0;
    step.fov.fov_h_rad = M_PI;
    addLandmark(map, 1, makeObs(Eigen::Vector2d(5, 0), 0.01), step);     // in view
    addLandmark(map, 2, makeObs(Eigen::Vector2d(5, M_PI), 0.01), step);  // behind
    addLandmark(map, 3, makeObs(Eigen::Vector2d(5, 0.3), 0.01), step);   // in view, seen
    for (int k = 0; k < p.outgoing_evidence_steps; ++k)
    {
        step.index = static_cast<size_t>(k + 1);
        vis.beginStep(step, map);
        vis.outgoing(step, map, {3}, true);
    }
    EXPECT_EQ(map.at(1).state, core::LandmarkState::Outgoing);
    EXPECT_TRUE(map.at(1).lost);
    EXPECT_EQ(map.at(2).miss, 0);
    EXPECT_EQ(map.at(3).miss, 0);
    EXPECT_EQ(map.filter().numLandmarks(), 2u);
    // gated: no analysis at all.
    auto map2 = makeMap(kRB);
    addLandmark(map2, 1, makeObs(Eigen::Vector2d(5, 0), 0.01), step);
    vis.outgoing(step, map2, {}, false);
    EXPECT_EQ(map2.at(1).miss, 0);
}

namespace
{
/// A 64 x 48 depth image of a wall at `wall_m`, camera on the robot's origin looking along +x
/// (optical frame Z forward).
core::Step depthStep(double wall_m)
{
    auto step = makeStep(k3D);
    auto f = std::make_shared<core::RgbdFrame>();
    f->width = 64;
    f->height = 48;
    f->fx = f->fy = 50;
    f->cx = 32;
    f->cy = 24;
    f->T_robot_camera = mrpt::poses::CPose3D(0, 0, 0, -M_PI / 2, 0, -M_PI / 2);
    f->depth_m.assign(64 * 48, static_cast<float>(wall_m));
    step.T_robot_sensor = f->T_robot_camera;
    step.fov.max_range_m = 8.0;
    step.rgbd = f;
    return step;
}
}  // namespace

TEST(PhaseVisibilityEvidence, DepthImageTellsSurfaceGoneOccludedAndOutOfView)
{
    BackendParams p;
    DepthImageEvidence vis;
    vis.configure(p);
    auto map = makeMap(k3D);
    const auto step = depthStep(2.0);
    ASSERT_TRUE(DepthImageEvidence::usable(step, k3D));
    EXPECT_FALSE(DepthImageEvidence::usable(step, kRB));
    const Eigen::MatrixXd P = Eigen::Matrix3d::Identity() * 1e-6;
    const Eigen::MatrixXd R = Eigen::Matrix3d::Identity() * 1e-6;
    Vec3 uvz;
    // On the wall (2 m ahead, world x forward): its surface is there.
    EXPECT_EQ(vis.evidence(Eigen::Vector3d(2, 0, 0), P, R, step, map, &uvz), 1);
    EXPECT_NEAR(uvz[0], 32, 1e-6);
    EXPECT_NEAR(uvz[2], 2, 1e-9);
    // In front of the wall, the wall behind it: gone.
    EXPECT_EQ(vis.evidence(Eigen::Vector3d(1, 0, 0), P, R, step, map), 2);
    // Behind the wall: occluded, no evidence.
    EXPECT_EQ(vis.evidence(Eigen::Vector3d(3, 0, 0), P, R, step, map), 0);
    // Outside the image (far to the side) or behind the camera: not in view.
    EXPECT_EQ(vis.evidence(Eigen::Vector3d(2, 5, 0), P, R, step, map), -1);
    EXPECT_EQ(vis.evidence(Eigen::Vector3d(-2, 0, 0), P, R, step, map), -1);
}

namespace
{
/// Ten landmarks of 3-D points 2-4 m ahead; the step observes them from the map's robot with
/// `shift_all` added to every observation (the filter's pose is that far off: drift) and
/// `shift_moved` added to the last `n_moved` (an object carried away).
struct ConsensusWorld
{
    LandmarkMap map = makeMap(k3D);
    core::Step step = makeStep(k3D, 1);
    std::vector<StaticObservation> statics;
    ConsensusWorld(const Eigen::Vector3d& shift_all, const Eigen::Vector3d& shift_moved,
                   size_t n_moved)
    {
        std::vector<Eigen::Vector3d> pts;
        for (int k = 0; k < 10; ++k)
            pts.emplace_back(2.0 + 0.2 * k, -1.5 + 0.33 * k, 0.1 + 0.15 * (k % 4));
        for (size_t k = 0; k < pts.size(); ++k)
            addLandmark(map, static_cast<core::LandmarkId>(k + 1), makeObs(pts[k], 0.005), step);
        for (size_t k = 0; k < pts.size(); ++k)
        {
            Eigen::Vector3d z = pts[k] + shift_all;
            if (k + n_moved >= pts.size()) z += shift_moved;
            observeStatic(map, step, statics, static_cast<core::LandmarkId>(k + 1), z, 0.005);
        }
    }
};
}  // namespace

TEST(PhaseChangeDetection, PoseConsensusMakesAMovedMinorityEvidenceAndDriftNot)
{
    BackendParams p;
    // As config/rgbd.ini: without the consensus every gate failure below would be evidence.
    p.relative_consistency = false;
    InnovationGates gates;
    gates.set(p.gate_probability);
    ChangeDetector d;
    d.configure(p, gates, Policy::Dynamic);

    // An object (3 of 10 landmarks) carried 0.5 m: only its landmarks are evidence.
    ConsensusWorld moved(Eigen::Vector3d::Zero(), Eigen::Vector3d(0.5, 0.2, 0), 3);
    StaticGate gate = gateStatics(moved.step, moved.statics, moved.map, gates);
    auto v = d.judge(moved.step, moved.statics, gate, moved.map);
    EXPECT_TRUE(d.consensusConfirms());
    for (size_t k = 0; k < v.size(); ++k)
    {
        EXPECT_EQ(v[k].accept, k < 7) << k;
        EXPECT_EQ(v[k].evidence, k >= 7) << k;
    }

    // The filter's pose 0.3 m off (every landmark fails its gate by the same rigid error): the
    // majority says the robot is elsewhere, so no failure is evidence of a move.
    ConsensusWorld drift(Eigen::Vector3d(-0.3, 0.1, 0), Eigen::Vector3d::Zero(), 0);
    gate = gateStatics(drift.step, drift.statics, drift.map, gates);
    ASSERT_EQ(gate.n_pass, 0u);
    v = d.judge(drift.step, drift.statics, gate, drift.map);
    EXPECT_TRUE(d.consensus().confirmed);
    EXPECT_FALSE(d.consensusConfirms());
    for (const auto& x : v) EXPECT_FALSE(x.evidence);

    // Drift and a moved object at once: still no evidence (the pose is not confirmed).
    ConsensusWorld both(Eigen::Vector3d(-0.3, 0.1, 0), Eigen::Vector3d(0.5, 0.2, 0), 3);
    gate = gateStatics(both.step, both.statics, both.map, gates);
    v = d.judge(both.step, both.statics, gate, both.map);
    for (const auto& x : v) EXPECT_FALSE(x.evidence);
    size_t inliers = 0;
    for (size_t k = 0; k < 7; ++k) inliers += d.consensus().inlier[k];
    EXPECT_EQ(inliers, 7u);
    EXPECT_FALSE(d.consensus().inlier[8]);
}

namespace
{
/// Three 3-D landmarks mapped from a certain robot (anchors), then the robot's position grown
/// to 0.1 m per axis (an exploration), and a fourth landmark mapped from there (no anchor).
/// Observations of the landmarks `seen`; those in `new_view` had their last update from 0.5 m
/// aside (the step sees them from a new view), the others from where the robot is (a
/// repeated view).
struct AnchorWorld
{
    LandmarkMap map = makeMap(k3D);
    core::Step step = makeStep(k3D, 1);
    std::vector<StaticObservation> statics;
    std::vector<StaticVerdict> verdicts;
    StaticGate gate;
    AnchorWorld(const std::vector<core::LandmarkId>& seen,
                const std::vector<core::LandmarkId>& new_view)
    {
        const std::vector<Eigen::Vector3d> z0 = {
            {3, 0.5, 0.2}, {4, -1, 0.4}, {5, 1.5, 0.1}, {3, 2, 0}};
        core::Step first = makeStep(k3D, 0);
        for (core::LandmarkId id = 1; id <= 4; ++id)
        {
            if (id == 4) map.filter().predictIncrement(Vec3::Zero(), Mat3::Identity() * 0.01);
            auto& r = addLandmark(map, id, makeObs(z0[id - 1], 0.01), first);
            Eigen::Vector3d last = z0[id - 1];
            if (std::count(new_view.begin(), new_view.end(), id) > 0) last.y() += 0.5;
            setUpdatePoint(r, map, first, last);
        }
        for (core::LandmarkId id : seen)
        {
            observeStatic(map, step, statics, id, z0[id - 1], 0.01);
            verdicts.push_back({true, false});
            gate.pass.push_back(true);
            gate.active.push_back(true);
            gate.act.push_back(statics.size() - 1);
        }
        gate.n_pass = statics.size();
    }
    std::vector<bool> held(int quorum) const
    {
        BackendParams p;
        p.observation_decorrelation_m = 0.25;
        p.anchor_quorum = quorum;
        return heldAnchors(step, verdicts, gate, statics, map, p);
    }
};
}  // namespace

TEST(PhaseMainUpdate, ALoneAnchorFromANewViewIsHeldOutOfTheUpdate)
{
    using V = std::vector<bool>;
    // Landmark 1 from a new view beside the exploration's landmark 4: one anchor in the step.
    AnchorWorld lone({1, 4}, {1, 4});
    EXPECT_EQ(lone.held(0), (V{false, false}));  // off
    EXPECT_EQ(lone.held(1), (V{false, false}));
    EXPECT_EQ(lone.held(2), (V{true, false}));  // landmark 4 is no anchor: never held
    EXPECT_EQ(lone.held(3), (V{true, false}));
    // Seen again from the view of its last update, an anchor is not held (no new view).
    AnchorWorld repeated({1, 4}, {});
    EXPECT_EQ(repeated.held(3), (V{false, false}));
    // Three anchors agree: landmark 1's new view is used; the repeated views count as anchors.
    AnchorWorld quorum({1, 2, 3, 4}, {1});
    EXPECT_EQ(quorum.held(3), (V{false, false, false, false}));
    EXPECT_EQ(quorum.held(4), (V{true, false, false, false}));
    // A rejected observation of an anchor does not count.
    AnchorWorld rejected({1, 2, 3}, {1});
    rejected.verdicts[2].accept = false;
    EXPECT_EQ(rejected.held(3), (V{true, false, false}));
}
