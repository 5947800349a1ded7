// Issue 5 (what must hold): the RGB-D ground-truth evaluation on synthetic inputs: map
// contamination counting, landmark truth by ray casting the simulated scene, and change
// detection precision / recall on hand-made events.
#include <dekf/app/RgbdEvaluation.h>
#include <dekf/core/Config.h>
#include <dekf/simulation/rgbd/RgbdScenario.h>
#include <dekf/simulation/rgbd/RgbdSimulator.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <memory>

namespace fs = std::filesystem;
using namespace dekf;

namespace
{
sim::GtObjectBox box(double x, double y, double base_z, double yaw_deg, double sx, double sy,
                     double sz)
{
    sim::GtObjectBox b;
    b.x_m = x;
    b.y_m = y;
    b.base_z_m = base_z;
    b.yaw_deg = yaw_deg;
    b.size_x_m = sx;
    b.size_y_m = sy;
    b.size_z_m = sz;
    return b;
}
}  // namespace

TEST(RgbdEvaluation, ContaminationCountsPointsInsideChangedVolumesOnce)
{
    // Box A: [0.5, 1.5] x [0.5, 1.5] x [0, 1]; box B: 2 m x 0.4 m rotated by 90 deg at (3, 3),
    // i.e. x in [2.8, 3.2], y in [2, 4], z in [0.2, 0.7].
    app::ChangedVolume a, b, a_again;
    a.box = box(1, 1, 0, 0, 1, 1, 1);
    b.box = box(3, 3, 0.2, 90, 2, 0.4, 0.5);
    a_again.box = a.box;  // the same place twice (old place of one move, new place of another)
    const std::vector<Eigen::Vector3f> pts = {
        {1.0f, 1.0f, 0.5f},     // A
        {0.505f, 1.0f, 0.5f},   // A, inside the 1 cm margin
        {0.48f, 1.0f, 0.5f},    // outside A (2 cm off)
        {1.0f, 1.0f, 0.01f},    // A's floor band: not counted
        {1.0f, 1.0f, 0.03f},    // A, above the band
        {3.0f, 3.9f, 0.5f},     // B (long side along y after the rotation)
        {3.9f, 3.0f, 0.5f},     // not B: the long side is not along x
        {3.0f, 3.0f, 0.21f},    // B's floor band (base 0.2): not counted
        {5.0f, 5.0f, 0.5f},     // nowhere
        {1.49f, 0.51f, 1.005f}  // A corner, inside the margin
    };
    const auto c = app::countContamination(pts, {a, b, a_again}, 0.01, 0.02);
    EXPECT_EQ(c.points, 10u);
    EXPECT_EQ(c.inside, 5u);
    EXPECT_DOUBLE_EQ(c.fraction(), 0.5);

    // A refinement (the object's parts) can only remove points.
    a.refine = [](const Eigen::Vector3d& p) { return p.x() > 0.9; };
    const auto r = app::countContamination(pts, {a, b}, 0.01, 0.02);
    EXPECT_EQ(r.inside, 4u);  // (1, 1, 0.5), (1, 1, 0.03), the corner, B
    EXPECT_TRUE(std::isnan(app::countContamination({}, {a}, 0.01, 0.02).fraction()));
}

TEST(RgbdEvaluation, DetectionPrecisionAndRecallOnHandMadeEvents)
{
    using core::LandmarkState;
    // Object 10 moved at frame 20, object 11 removed at frame 30.
    std::vector<sim::GtMove> moves(2);
    moves[0].frame = 20;
    moves[0].object_id = 10;
    moves[0].action = "move";
    moves[1].frame = 30;
    moves[1].object_id = 11;
    moves[1].action = "remove";
    std::vector<app::MoveVisibility> vis(2);
    vis[0].old_place_frames = 10;
    vis[0].new_place_frames = 10;
    vis[1].old_place_frames = 2;  // < 5: its outgoing detection is not expected
    std::map<core::LandmarkId, app::LandmarkTruthTrack> tracks;
    auto track = [&](core::LandmarkId id, uint16_t label, size_t first)
    {
        app::LandmarkTruthTrack t;
        t.label = label;
        t.first_frame = first;
        tracks[id] = t;
    };
    track(1, 10, 5);   // on object 10 before its move
    track(2, 10, 50);  // on object 10, first seen after the move
    track(3, 3, 0);    // on a wall
    track(4, 11, 2);   // on object 11 before its removal
    std::vector<size_t> step_frame(100);
    for (size_t i = 0; i < step_frame.size(); ++i) step_frame[i] = i;
    auto ev = [](size_t step, core::LandmarkId id, LandmarkState to)
    {
        core::StateEvent e;
        e.step = step;
        e.id = id;
        e.from = LandmarkState::Existing;
        e.to = to;
        return e;
    };
    const std::vector<core::StateEvent> events = {
        ev(25, 1, LandmarkState::Outgoing),  // correct
        ev(10, 1, LandmarkState::Outgoing),  // wrong: before the move
        ev(60, 2, LandmarkState::Outgoing),  // wrong: first seen after the move
        ev(40, 3, LandmarkState::Outgoing),  // wrong: wall
        ev(35, 4, LandmarkState::Outgoing),  // correct (removed)
        ev(30, 1, LandmarkState::Ingoing),   // correct
        ev(40, 4, LandmarkState::Ingoing),   // wrong: removed, not moved
        ev(41, 9, LandmarkState::Ingoing),   // wrong: unknown landmark
        ev(42, 1, LandmarkState::Existing),  // not a detection
    };
    const auto d = app::evaluateRgbdDetections(tracks, moves, vis, events, step_frame, 5);
    EXPECT_EQ(d.outgoing.correct, 2u);
    EXPECT_EQ(d.outgoing.wrong, 3u);
    EXPECT_DOUBLE_EQ(d.outgoing.precision(), 0.4);
    EXPECT_EQ(d.outgoing.expected, 1u);
    EXPECT_EQ(d.outgoing.found, 1u);
    EXPECT_DOUBLE_EQ(d.outgoing.recall(), 1.0);
    EXPECT_EQ(d.ingoing.correct, 1u);
    EXPECT_EQ(d.ingoing.wrong, 2u);
    EXPECT_EQ(d.ingoing.expected, 1u);
    EXPECT_EQ(d.ingoing.found, 1u);
    EXPECT_EQ(d.moved_objects, 2u);
    EXPECT_EQ(d.moved_landmarks, 2u);  // 1 and 4
    EXPECT_EQ(d.moved_landmarks_outgoing, 2u);
    EXPECT_EQ(d.moved_landmarks_ingoing, 1u);

    // Without the ingoing event the move is missed; not seen at the new place: not expected.
    std::vector<core::StateEvent> no_in(events.begin(), events.begin() + 5);
    auto m = app::evaluateRgbdDetections(tracks, moves, vis, no_in, step_frame, 5);
    EXPECT_EQ(m.ingoing.expected, 1u);
    EXPECT_EQ(m.ingoing.found, 0u);
    EXPECT_DOUBLE_EQ(m.ingoing.recall(), 0.0);
    EXPECT_TRUE(std::isnan(m.ingoing.precision()));
    vis[0].new_place_frames = 4;
    m = app::evaluateRgbdDetections(tracks, moves, vis, no_in, step_frame, 5);
    EXPECT_EQ(m.ingoing.expected, 0u);
    EXPECT_TRUE(std::isnan(m.ingoing.recall()));
}

namespace
{
/// Hand-made input of the per-object tests: object 10 moved at frame 20 with landmarks
/// 100..109 mapped before (all eligible at the old place, 100..103 at the new place), and a
/// wall (label 3) with landmarks 200..209; every landmark re-observed.
struct ObjectCase
{
    std::vector<sim::GtMove> moves;
    std::vector<app::MoveVisibility> vis;
    std::map<core::LandmarkId, app::LandmarkTruthTrack> tracks;
    std::vector<size_t> step_frame;
    std::vector<core::StateEvent> events;
    ObjectCase()
    {
        moves.resize(1);
        moves[0].frame = 20;
        moves[0].object_id = 10;
        moves[0].action = "move";
        vis.resize(1);
        vis[0].old_place_frames = 10;
        vis[0].new_place_frames = 10;
        vis[0].reobservable_landmarks = 4;
        for (core::LandmarkId id = 100; id < 110; ++id)
        {
            add(id, 10, 5);
            vis[0].old_place_landmarks.push_back(id);
            if (id < 104) vis[0].new_place_landmarks.push_back(id);
        }
        for (core::LandmarkId id = 200; id < 210; ++id) add(id, 3, 0);
        step_frame.resize(100);
        for (size_t i = 0; i < step_frame.size(); ++i) step_frame[i] = i;
    }
    void add(core::LandmarkId id, uint16_t label, size_t first)
    {
        app::LandmarkTruthTrack t;
        t.label = label;
        t.first_frame = first;
        t.n_total = 5;
        tracks[id] = t;
    }
    /// Events of kind `to` at step `step` on landmarks first .. first + n - 1.
    void events_on(core::LandmarkId first, size_t n, core::LandmarkState to, size_t step)
    {
        for (core::LandmarkId id = first; id < first + static_cast<core::LandmarkId>(n); ++id)
        {
            core::StateEvent e;
            e.step = step;
            e.id = id;
            e.from = core::LandmarkState::Existing;
            e.to = to;
            events.push_back(e);
        }
    }
    app::RgbdDetection run(const std::map<uint16_t, size_t>& untracked = {}) const
    {
        return app::evaluateRgbdDetections(tracks, moves, vis, events, step_frame, 5, {}, 3,
                                           untracked);
    }
};
}  // namespace

TEST(RgbdEvaluation, ObjectFoundOutgoingWhenMostOfItsLandmarksGotCorrectEvents)
{
    using core::LandmarkState;
    // 6 of the 10 eligible landmarks: found; only events on the changed object: precision 1.
    ObjectCase six;
    six.events_on(100, 6, LandmarkState::Outgoing, 30);
    const auto d6 = six.run();
    EXPECT_EQ(d6.outgoing_objects.expected, 1u);
    EXPECT_EQ(d6.outgoing_objects.found, 1u);
    EXPECT_EQ(d6.outgoing_objects.declared, 1u);
    EXPECT_EQ(d6.outgoing_objects.declared_wrong, 0u);
    EXPECT_DOUBLE_EQ(d6.outgoing_objects.precision(), 1.0);
    EXPECT_DOUBLE_EQ(d6.outgoing_objects.recall(), 1.0);
    EXPECT_EQ(d6.false_dynamic_objects, 0u);
    // The per-move recall of before ("one landmark is enough") is unchanged.
    EXPECT_EQ(d6.outgoing.found, 1u);

    // 4 of 10, and 5 of 10 (half is not most): not found, nothing declared.
    for (size_t n : {4u, 5u})
    {
        ObjectCase few;
        few.events_on(100, n, LandmarkState::Outgoing, 30);
        const auto d = few.run();
        EXPECT_EQ(d.outgoing_objects.expected, 1u) << n;
        EXPECT_EQ(d.outgoing_objects.found, 0u) << n;
        EXPECT_EQ(d.outgoing_objects.declared, 0u) << n;
        EXPECT_DOUBLE_EQ(d.outgoing_objects.recall(), 0.0) << n;
        EXPECT_TRUE(std::isnan(d.outgoing_objects.precision())) << n;
        EXPECT_EQ(d.outgoing.found, 1u) << n;  // per move: found by one landmark
    }

    // Events before the move are wrong: they do not make the object found.
    ObjectCase early;
    early.events_on(100, 8, LandmarkState::Outgoing, 10);
    const auto de = early.run();
    EXPECT_EQ(de.outgoing_objects.found, 0u);
    // ... but most of its re-observed landmarks got a wrong event: a wrong declaration of a
    // changed object (not a false dynamic object: the object does change).
    EXPECT_EQ(de.outgoing_objects.declared, 1u);
    EXPECT_EQ(de.outgoing_objects.declared_wrong, 1u);
    EXPECT_DOUBLE_EQ(de.outgoing_objects.precision(), 0.0);
    EXPECT_EQ(de.false_dynamic_objects, 0u);

    // Fewer eligible landmarks than rgbd_min_reobservable_landmarks (3): not expected, but
    // a declaration when both got events.
    ObjectCase two;
    two.vis[0].old_place_landmarks = {100, 101};
    two.events_on(100, 2, LandmarkState::Outgoing, 30);
    const auto d2 = two.run();
    EXPECT_EQ(d2.outgoing_objects.expected, 0u);
    EXPECT_EQ(d2.outgoing_objects.declared, 1u);
    EXPECT_DOUBLE_EQ(d2.outgoing_objects.precision(), 1.0);
    EXPECT_TRUE(std::isnan(d2.outgoing_objects.recall()));
}

TEST(RgbdEvaluation, ObjectFoundIngoingWhenMostOfItsReobservableLandmarksGotCorrectEvents)
{
    using core::LandmarkState;
    ObjectCase three;  // 3 of the 4 re-observable landmarks at the new place
    three.events_on(100, 3, LandmarkState::Ingoing, 40);
    const auto d3 = three.run();
    EXPECT_EQ(d3.ingoing_objects.expected, 1u);
    EXPECT_EQ(d3.ingoing_objects.found, 1u);
    EXPECT_DOUBLE_EQ(d3.ingoing_objects.precision(), 1.0);
    ObjectCase two;  // 2 of 4: half, not found
    two.events_on(100, 2, LandmarkState::Ingoing, 40);
    const auto d2 = two.run();
    EXPECT_EQ(d2.ingoing_objects.found, 0u);
    EXPECT_EQ(d2.ingoing_objects.declared, 0u);
    // Events on landmarks that were not re-observable do not count towards the rule.
    ObjectCase others;
    others.events_on(104, 6, LandmarkState::Ingoing, 40);
    EXPECT_EQ(others.run().ingoing_objects.found, 0u);
    // Not at the new place: not correct, not found.
    ObjectCase off = three;
    const auto d_off = app::evaluateRgbdDetections(
        off.tracks, off.moves, off.vis, off.events, off.step_frame, 5,
        [](core::LandmarkId, size_t) { return false; }, 3);
    EXPECT_EQ(d_off.ingoing_objects.found, 0u);
}

TEST(RgbdEvaluation, UnchangedWallDeclaredByMostOfItsLandmarksIsOneFalseDynamicObject)
{
    using core::LandmarkState;
    ObjectCase wall;
    wall.events_on(100, 6, LandmarkState::Outgoing, 30);  // the moved object: right
    wall.events_on(200, 6, LandmarkState::Outgoing, 30);  // 6 of the wall's 10: declared
    wall.events_on(200, 7, LandmarkState::Ingoing, 50);   // and ingoing: still one surface
    const auto d = wall.run();
    EXPECT_EQ(d.false_dynamic_objects, 1u);
    EXPECT_EQ(d.outgoing_objects.declared, 2u);
    EXPECT_EQ(d.outgoing_objects.declared_wrong, 1u);
    EXPECT_DOUBLE_EQ(d.outgoing_objects.precision(), 0.5);
    EXPECT_EQ(d.ingoing_objects.declared_wrong, 1u);
    EXPECT_DOUBLE_EQ(d.ingoing_objects.precision(), 0.0);

    // 5 of 10 is not most; neither are 6 when 5 more re-observed wall landmarks were dropped
    // from the tracks (6 of 15).
    ObjectCase half;
    half.events_on(200, 5, LandmarkState::Outgoing, 30);
    EXPECT_EQ(half.run().false_dynamic_objects, 0u);
    ObjectCase untracked;
    untracked.events_on(200, 6, LandmarkState::Outgoing, 30);
    EXPECT_EQ(untracked.run().false_dynamic_objects, 1u);
    EXPECT_EQ(untracked.run({{3, 5}}).false_dynamic_objects, 0u);
    // Landmarks seen once are not re-observed: 6 wall landmarks with events of 6 re-observed.
    ObjectCase once;
    for (core::LandmarkId id = 206; id < 210; ++id) once.tracks[id].n_total = 1;
    once.events_on(200, 4, LandmarkState::Outgoing, 30);  // 4 of the 6 re-observed
    EXPECT_EQ(once.run().false_dynamic_objects, 1u);
    // No events at all: nothing declared, precision undefined.
    const auto none = ObjectCase().run();
    EXPECT_EQ(none.false_dynamic_objects, 0u);
    EXPECT_EQ(none.outgoing_objects.declared, 0u);
    EXPECT_TRUE(std::isnan(none.outgoing_objects.precision()));
    EXPECT_DOUBLE_EQ(none.outgoing_objects.recall(), 0.0);
}

TEST(RgbdEvaluation, EvaluationKeysAreValidated)
{
    app::EvaluationParams p;
    const auto bad = core::Config::fromText("[evaluation]\nrgbd_min_label_share = 2\n", "e.ini");
    try
    {
        p.load(bad, "evaluation");
        FAIL() << "no error";
    }
    catch (const core::ConfigError& e)
    {
        EXPECT_NE(std::string(e.what()).find("[evaluation] rgbd_min_label_share = '2'"),
                  std::string::npos)
            << e.what();
    }
    const auto depth = core::Config::fromText(
        "[evaluation]\nrgbd_min_view_depth_m = 3\nrgbd_max_view_depth_m = 2\n", "e.ini");
    EXPECT_THROW(p.load(depth, "evaluation"), core::ConfigError);
}

namespace
{
/// The small test scene (config/sim/rgbd_test.ini at 2 frames/s: 84 QVGA frames), simulated
/// once per process.
struct SimulatedRoom
{
    std::string rawlog;
    std::unique_ptr<sim::RgbdScene> scene;
    sim::CameraParams camera;
    sim::RgbdGroundTruth gt;
};

const SimulatedRoom& room()
{
    static std::unique_ptr<SimulatedRoom> r;
    if (r) return *r;
    r = std::make_unique<SimulatedRoom>();
    const std::string d =
        std::string(DEKF_BIN_DIR) + "/../test_out/apps_rgbd_eval/room_" + std::to_string(getpid());
    fs::remove_all(d);
    fs::create_directories(d);
    r->rawlog = d + "/room.rawlog";
    const auto cfg = core::Config::fromFile(
        std::string(DEKF_SOURCE_DIR) + "/config/sim/rgbd_test.ini", {"camera.frame_rate_hz=2"});
    sim::simulateRgbd(cfg, r->rawlog, 7);
    // The scene as the evaluator rebuilds it, from the file the simulator wrote.
    const auto sc = sim::RgbdScenario::load(
        core::Config::fromFile(sim::RgbdOutputPaths::fromRawlog(r->rawlog).gt_scene_ini));
    r->scene = std::make_unique<sim::RgbdScene>(sc.room, sc.objects);
    r->camera = sc.camera;
    r->gt = sim::RgbdGroundTruth::load(r->rawlog);
    return *r;
}

void setObjects(sim::RgbdScene& scene, const sim::RgbdGroundTruth& gt, double t)
{
    for (const auto& b : gt.objectsAt(t + 1e-6))
    {
        sim::ObjectPose p;
        p.x = b.x_m;
        p.y = b.y_m;
        p.base_z = b.base_z_m;
        p.yaw = b.yaw_deg * M_PI / 180;
        p.present = b.present;
        scene.setObjectPose(b.object_id - sim::label::kFirstObject, p);
    }
}

/// Pixel of world point `p` in frame k, if in the image and not hidden.
bool project(const SimulatedRoom& r, size_t k, const Eigen::Vector3d& p, double& u, double& v)
{
    const auto& c = r.gt.camera[k];
    const Eigen::Vector3d pc = c.q.toRotationMatrix().transpose() * (p - c.p);
    if (pc.z() < 0.3) return false;
    const auto cam = sim::pinholeFrom(r.camera);
    u = cam.fx * pc.x() / pc.z() + cam.cx;
    v = cam.fy * pc.y() / pc.z() + cam.cy;
    if (u < 1 || v < 1 || u > cam.width - 2 || v > cam.height - 2) return false;
    sim::SurfaceHit hit;
    if (!r.scene->castRay(c.p, p - c.p, hit)) return false;
    return std::abs(hit.t - 1.0f) * (p - c.p).norm() < 2e-3;  // nothing in front of it
}

/// The RGB-D frame of the observations: the scene camera's intrinsics, no images.
std::shared_ptr<core::RgbdFrame> frameOf(const sim::PinholeModel& cam)
{
    auto frame = std::make_shared<core::RgbdFrame>();
    frame->width = cam.width;
    frame->height = cam.height;
    frame->fx = cam.fx;
    frame->fy = cam.fy;
    frame->cx = cam.cx;
    frame->cy = cam.cy;
    return frame;
}

/// Step k at ground-truth frame k's time, without observations; `scene` as it is then.
core::Step stepAt(const SimulatedRoom& r, sim::RgbdScene& scene, size_t k,
                  const std::shared_ptr<core::RgbdFrame>& f)
{
    setObjects(scene, r.gt, r.gt.frames[k].time_s);
    core::Step step;
    step.index = k;
    step.stamp = mrpt::Clock::fromDouble(r.gt.frames[k].time_s);
    step.rgbd = f;
    return step;
}

/// The step's record with the true (planar) robot pose of frame k.
app::StepRecord trueRecord(const SimulatedRoom& r, size_t k, const core::Step& step)
{
    app::StepRecord rec;
    rec.t = core::toSeconds(step.stamp);
    rec.index = k;
    const auto& g = r.gt.robot[k];
    rec.robot.x = Eigen::Vector3d(g.p.x(), g.p.y(), g.yaw());
    return rec;
}
}  // namespace

TEST(RgbdEvaluation, LandmarkTruthByRayCastIsTheTrueSurfacePoint)
{
    const auto& r = room();
    auto& scene = *r.scene;
    const auto cam = sim::pinholeFrom(r.camera);
    ASSERT_FALSE(r.gt.moves.empty());
    const auto& table_move = r.gt.moves.front();  // the table, moved first (rgbd_test.ini)
    ASSERT_EQ(table_move.action, "move");
    const size_t F = table_move.frame;

    // Landmark 1: a room surface point seen at the image centre of frame 0. Landmark 2: a point
    // on the moved object, picked in the first frame (before its move) that shows it.
    setObjects(scene, r.gt, r.gt.frames[0].time_s);
    auto castPixel = [&](size_t k, double u, double v, Eigen::Vector3d& p, uint16_t& label)
    {
        const auto& c = r.gt.camera[k];
        const Eigen::Vector3d d = c.q.toRotationMatrix() *
                                  Eigen::Vector3d((u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, 1);
        sim::SurfaceHit hit;
        if (!scene.castRay(c.p, d, hit)) return false;
        p = c.p + static_cast<double>(hit.t) * d;
        label = hit.label;
        return true;
    };
    Eigen::Vector3d P1, P2;
    uint16_t label1 = 0, label2 = 0;
    ASSERT_TRUE(castPixel(0, cam.cx, cam.cy, P1, label1));
    ASSERT_LT(label1, sim::label::kFirstObject);
    bool found = false;
    for (size_t k = 0; k < F && !found; ++k)
    {
        setObjects(scene, r.gt, r.gt.frames[k].time_s);
        for (int v = 20; v < cam.height - 20 && !found; v += 10)
            for (int u = 20; u < cam.width - 20 && !found; u += 10)
                found =
                    castPixel(k, u + 0.3, v + 0.6, P2, label2) && label2 == table_move.object_id;
    }
    ASSERT_TRUE(found) << "the moved object is never in view before its move";

    // Steps at the ground-truth frames with the true robot pose; observations at the exact
    // projections of the two points (the object's point moves with the object).
    app::EvaluationParams ep;
    app::RgbdEvaluator evaluator(r.rawlog, ep);
    ASSERT_TRUE(evaluator.hasScene());
    std::vector<app::StepRecord> steps;
    Eigen::Isometry3d T_old = Eigen::Isometry3d::Identity(), T_new = T_old;
    T_old.translation() =
        Eigen::Vector3d(table_move.from[0], table_move.from[1], table_move.from[2]);
    T_old.linear() = Eigen::AngleAxisd(table_move.from[3] * M_PI / 180, Eigen::Vector3d::UnitZ())
                         .toRotationMatrix();
    T_new.translation() = Eigen::Vector3d(table_move.to[0], table_move.to[1], table_move.to[2]);
    T_new.linear() = Eigen::AngleAxisd(table_move.to[3] * M_PI / 180, Eigen::Vector3d::UnitZ())
                         .toRotationMatrix();
    const Eigen::Vector3d P2_new = T_new * (T_old.inverse() * P2);
    size_t n1 = 0, n2 = 0;
    const auto frame = frameOf(cam);
    for (size_t k = 0; k < r.gt.frames.size(); ++k)
    {
        core::Step step = stepAt(r, scene, k, frame);
        std::vector<core::LandmarkId> assoc;
        double u = 0, v = 0;
        if (project(r, k, P1, u, v))
        {
            core::LandmarkObservation o;
            o.u_px = u;
            o.v_px = v;
            step.observations.push_back(o);
            assoc.push_back(1);
            ++n1;
        }
        if (project(r, k, k < F ? P2 : P2_new, u, v))
        {
            core::LandmarkObservation o;
            o.u_px = u;
            o.v_px = v;
            step.observations.push_back(o);
            assoc.push_back(2);
            ++n2;
        }
        core::LandmarkObservation unused;  // not associated: ignored
        unused.u_px = 5;
        unused.v_px = 5;
        step.observations.push_back(unused);
        assoc.push_back(core::kNoId);
        evaluator.observe(step, assoc);

        steps.push_back(trueRecord(r, k, step));
    }
    ASSERT_GE(n1, 2u);
    ASSERT_GE(n2, 2u);
    ASSERT_EQ(evaluator.tracks().at(1).label, label1);
    ASSERT_EQ(evaluator.tracks().at(2).label, label2);
    EXPECT_EQ(evaluator.tracks().at(1).n_on_label, n1);
    // One surface point seen many times: its true points coincide.
    EXPECT_LT(evaluator.tracks().at(1).spread(), 2e-3);
    EXPECT_LT(evaluator.tracks().at(2).spread(), 2e-3);

    std::vector<core::LandmarkEstimate> lms(2);
    lms[0].id = 1;
    lms[0].p_world = P1;
    lms[1].id = 2;
    lms[1].p_world = P2_new;  // where the object's point is at the end
    auto res = evaluator.finish(steps, lms, {}, {});
    EXPECT_EQ(res.landmarks_evaluated, 2u);
    EXPECT_LT(res.landmark_error_mean_m, 2e-3);
    EXPECT_LT(res.anchor_offset_m, 1e-6);
    EXPECT_LT(res.observations_off_label_share, 0.05);
    EXPECT_EQ(res.landmarks_spread_over_5cm, 0u);

    // The old place of the moved point is an error of the size of the move; a 10 cm offset of
    // the room point shows as 10 cm.
    lms[1].p_world = P2;
    lms[0].p_world = P1 + Eigen::Vector3d(0, 0, 0.1);
    res = evaluator.finish(steps, lms, {}, {});
    EXPECT_NEAR(res.landmark_error_mean_m, 0.5 * (0.1 + (P2_new - P2).norm()), 3e-3);
    EXPECT_GT((P2_new - P2).norm(), 0.02);

    // A map point on the moved object's old place counts as contamination, a wall point not.
    core::MapPoints map;
    const Eigen::Vector3d wall = P1;
    map.xyz = {P2.cast<float>(), P2_new.cast<float>(), wall.cast<float>(),
               (wall + Eigen::Vector3d(0.01, 0, 0)).cast<float>()};
    res = evaluator.finish(steps, lms, {}, map);
    EXPECT_EQ(res.contamination.points, 4u);
    EXPECT_EQ(res.contamination.inside, 2u);
}

TEST(RgbdEvaluation, LandmarkAndDepthConsistencyAgainstTheirCovariances)
{
    const auto& r = room();
    auto& scene = *r.scene;
    const auto cam = sim::pinholeFrom(r.camera);
    setObjects(scene, r.gt, r.gt.frames[0].time_s);
    // A room surface point at the image centre of frame 0.
    const auto& c0 = r.gt.camera[0];
    const Eigen::Vector3d d0 = c0.q.toRotationMatrix() * Eigen::Vector3d(0, 0, 1);
    sim::SurfaceHit hit;
    ASSERT_TRUE(scene.castRay(c0.p, d0, hit));
    ASSERT_LT(hit.label, sim::label::kFirstObject);
    const Eigen::Vector3d P = c0.p + static_cast<double>(hit.t) * d0;

    // Observations of P whose depth is off by exactly one sigma (alternating sign), sigma 1 cm:
    // every sample's depth NEES is 1.
    app::EvaluationParams ep;
    app::RgbdEvaluator evaluator(r.rawlog, ep);
    const auto frame = frameOf(cam);
    const double sigma = 0.01;
    std::vector<app::StepRecord> steps;
    size_t n = 0;
    double sum_dist = 0;
    for (size_t k = 0; k < r.gt.frames.size(); ++k)
    {
        core::Step step = stepAt(r, scene, k, frame);
        std::vector<core::LandmarkId> assoc;
        double u = 0, v = 0;
        if (project(r, k, P, u, v))
        {
            const auto& c = r.gt.camera[k];
            const double z = (c.q.toRotationMatrix().transpose() * (P - c.p)).z();
            const double d = z + (n % 2 ? sigma : -sigma);
            core::LandmarkObservation o;
            o.u_px = u;
            o.v_px = v;
            o.z = Eigen::Vector3d((u - cam.cx) / cam.fx * d, (v - cam.cy) / cam.fy * d, d);
            o.R = Eigen::Matrix3d::Identity() * 1e-6;
            o.R(2, 2) = sigma * sigma;
            step.observations.push_back(o);
            assoc.push_back(1);
            sum_dist += (P - c.p).norm();
            ++n;
        }
        evaluator.observe(step, assoc);
        // Landmark 1 as a dynamic landmark updated at this step, 10 cm off with a 5 cm sigma;
        // landmark 7, not updated at this step, is not recorded.
        std::vector<core::LandmarkEstimate> dyn(2);
        dyn[0].id = 1;
        dyn[0].cls = core::LandmarkClass::Dynamic;
        dyn[0].last_seen_step = assoc.empty() ? k + 1 : k;
        dyn[0].accepted = n;  // one more accepted observation per step that saw it
        dyn[0].p_world = P + Eigen::Vector3d(0, 0, 0.1);
        dyn[0].cov = Eigen::Matrix3d::Identity() * 0.05 * 0.05;
        dyn[1] = dyn[0];
        dyn[1].id = 7;
        dyn[1].last_seen_step = k + 1;
        evaluator.observeDynamic(step, dyn);
        // The same step again: associated but nothing more accepted (a gated observation):
        // not recorded twice.
        evaluator.observeDynamic(step, dyn);
        steps.push_back(trueRecord(r, k, step));
    }
    ASSERT_GE(n, 5u);

    // The landmark 10 cm off along z with a 5 cm sigma per axis: NEES (0.1 / 0.05)^2 = 4, in
    // the band of the mean distance it was seen from.
    std::vector<core::LandmarkEstimate> lms(1);
    lms[0].id = 1;
    lms[0].p_world = P + Eigen::Vector3d(0, 0, 0.1);
    lms[0].cov = Eigen::Matrix3d::Identity() * 0.05 * 0.05;
    const auto res = evaluator.finish(steps, lms, {}, {});
    EXPECT_EQ(res.landmark_nees.samples, 1u);
    EXPECT_NEAR(res.landmark_nees.neesMean(), 4.0, 0.2);
    EXPECT_NEAR(res.landmark_nees.errorRms(), 0.1, 3e-3);
    EXPECT_NEAR(res.landmark_nees.sigmaRms(), std::sqrt(3.0) * 0.05, 1e-9);
    const double mean_dist = sum_dist / static_cast<double>(n);
    size_t in_bins = 0;
    for (const auto& b : res.landmark_nees_by_distance)
    {
        const bool here = mean_dist >= b.from_m && mean_dist < b.to_m;
        EXPECT_EQ(b.samples, here ? 1u : 0u) << b.from_m << "-" << b.to_m;
        in_bins += b.samples;
    }
    EXPECT_EQ(in_bins, 1u);
    EXPECT_EQ(res.landmark_nees.over_99, 0u);

    size_t depth_samples = 0;
    for (const auto& b : res.observation_depth_by_distance)
    {
        if (!b.samples) continue;
        depth_samples += b.samples;
        EXPECT_NEAR(b.neesMean(), 1.0, 1e-3) << b.from_m << "-" << b.to_m;
        EXPECT_NEAR(b.errorRms(), sigma, 1e-5);
        EXPECT_NEAR(b.sigmaRms(), sigma, 1e-12);
        EXPECT_EQ(b.over_99, 0u);
    }
    EXPECT_EQ(depth_samples, n);

    // The dynamic landmark after each of its n updates: NEES 4 each; on a room surface, so
    // none on a changed object.
    EXPECT_EQ(res.dynamic_landmarks, 1u);
    EXPECT_EQ(res.dynamic_nees.samples, n);
    EXPECT_NEAR(res.dynamic_nees.neesMean(), 4.0, 0.2);
    EXPECT_NEAR(res.dynamic_nees_median, 4.0, 0.2);
    EXPECT_EQ(res.dynamic_nees_on_changed.samples, 0u);

    // 50 cm off: NEES 100, beyond the chi-square 99 % quantile (11.34).
    lms[0].p_world = P + Eigen::Vector3d(0, 0, 0.5);
    const auto far = evaluator.finish(steps, lms, {}, {});
    EXPECT_EQ(far.landmark_nees.over_99, 1u);
    EXPECT_NEAR(far.landmark_nees.overShare(), 1.0, 1e-12);
    EXPECT_NEAR(far.landmark_nees.neesMean(), 100.0, 2.0);

    // A landmark whose covariance is not positive definite is left out of the NEES.
    lms[0].cov.setZero();
    EXPECT_EQ(evaluator.finish(steps, lms, {}, {}).landmark_nees.samples, 0u);
}
