// Static dense map "static_map" (issue 5, Mapping): surface accuracy, free space, dynamic
// object exclusion at the old and new place, removal of an object that turns dynamic late;
// the worker thread ([mapping] async): same map as without, failures, shutdown.
#include <dekf/mapping/StaticMap.h>
#include <gtest/gtest.h>
#include <octomap/OcTree.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>

#include "SyntheticScene.h"

using namespace dekf;
using namespace dekf::mapping;
using namespace dekf::mapping::test;

namespace
{
constexpr int kW = 320, kH = 240;
constexpr core::LandmarkId kBoxId = 7;

std::string freshDir(const std::string& name)
{
    static int counter = 0;
    const auto d = std::filesystem::temp_directory_path() /
                   ("dekf_map_test_" + name + "_" + std::to_string(::getpid()) + "_" +
                    std::to_string(counter++));
    std::filesystem::remove_all(d);
    std::filesystem::create_directories(d);
    return d.string();
}

/// Robot poses: a sweep in front of the wall, looking at it from varying angles.
Eigen::Vector3d poseAt(int k, int n)
{
    const double s = n > 1 ? static_cast<double>(k) / (n - 1) : 0.0;
    return {0.2 + 0.6 * s, -0.8 + 1.6 * s, mrpt::DEG2RAD(20.0 - 40.0 * s)};
}

/// Observations at up to `max_obs` pixels of label `lab` (a coarse grid over the image).
void observePixels(const std::vector<uint8_t>& labels, uint8_t lab, core::LandmarkId id,
                   core::Step& step, FakeBackend& be, int max_obs = 6)
{
    for (int v = 8; v < kH && static_cast<int>(step.observations.size()) < max_obs; v += 24)
        for (int u = 8; u < kW && static_cast<int>(step.observations.size()) < max_obs; u += 24)
            if (labels[static_cast<size_t>(v) * kW + u] == lab)
            {
                core::LandmarkObservation o;
                o.u_px = u;
                o.v_px = v;
                step.observations.push_back(o);
                be.assoc.push_back(id);
            }
}

core::LandmarkEstimate landmark(core::LandmarkId id, const Eigen::Vector3d& p, bool dynamic)
{
    core::LandmarkEstimate l;
    l.id = id;
    l.p_world = p;
    l.cls = dynamic ? core::LandmarkClass::Dynamic : core::LandmarkClass::Static;
    return l;
}

/// Feeds frame k of scene `sc` at pose poseAt(k, n) with landmarks `lms`; when `observe`,
/// the box pixels are observations associated with kBoxId.
void feed(StaticMap& map, FakeBackend& be, const Scene& sc, int k, int n,
          const std::vector<core::LandmarkEstimate>& lms, bool observe)
{
    std::vector<uint8_t> labels;
    const Eigen::Vector3d r = poseAt(k, n);
    core::Step step;
    step.index = static_cast<size_t>(k);
    step.source = "synthetic frame " + std::to_string(k);
    step.rgbd = renderFrame(sc, r, kW, kH, 100u + static_cast<uint32_t>(k), &labels);
    be.robot_est.x = r;
    be.lms = lms;
    be.assoc.clear();
    if (observe) observePixels(labels, kBox, kBoxId, step, be);
    map.update(step, be);
}

struct Counts
{
    size_t total = 0, in_box = 0, near_surface = 0;
};

Counts count(const core::MapPoints& m, const Scene& sc, const std::vector<Box>& boxes)
{
    Counts c;
    c.total = m.xyz.size();
    for (const auto& q : m.xyz)
    {
        const Eigen::Vector3d p = q.cast<double>();
        if (sc.surfaceDistance(p) <= 0.02) ++c.near_surface;
        // inside a box grown by 1 cm, ignoring the floor band and the wall surface behind it
        if (p.z() < 0.02 || p.x() > sc.wall_x - 0.02) continue;
        for (const auto& b : boxes)
            if (b.contains(p, 0.01))
            {
                ++c.in_box;
                break;
            }
    }
    return c;
}

size_t countInRegion(const core::MapPoints& m, const Eigen::Vector3d& lo, const Eigen::Vector3d& hi)
{
    size_t n = 0;
    for (const auto& q : m.xyz)
        if ((q.cast<double>().array() >= lo.array()).all() &&
            (q.cast<double>().array() <= hi.array()).all())
            ++n;
    return n;
}

constexpr int kFrames = 24;
}  // namespace

TEST(StaticMap, CloudLiesOnTrueSurfaces)
{
    Scene sc;
    StaticMap map;
    FakeBackend be;
    for (int k = 0; k < kFrames; ++k) feed(map, be, sc, k, kFrames, {}, false);
    const auto m = map.currentPoints();
    const auto c = count(m, sc, {sc.box});
    ASSERT_GT(c.total, 5000u);
    const double share = static_cast<double>(c.near_surface) / c.total;
    std::printf("surface accuracy: %zu points, %.4f within 2 cm, %zu keyframes of %d\n", c.total,
                share, map.stats().keyframes, kFrames);
    EXPECT_GE(share, 0.99);
    EXPECT_GT(c.in_box, 500u);  // the box is mapped when nothing is dynamic
    EXPECT_LT(map.stats().keyframes, static_cast<size_t>(kFrames));
    EXPECT_GE(map.stats().structure_planes, 1u);
}

TEST(StaticMap, FreeSpaceIsCarvedInTheOctree)
{
    Scene sc;
    sc.has_box = false;
    for (const int ray_stride : {1, 2})
    {
        StaticMap map;
        StaticMapParams p;
        p.octomap_ray_stride = ray_stride;
        map.setParams(p);
        FakeBackend be;
        for (int k = 0; k < kFrames; ++k) feed(map, be, sc, k, kFrames, {}, false);
        const std::string dir = freshDir("free");
        map.write(dir);
        octomap::OcTree tree(0.1);
        ASSERT_TRUE(tree.readBinary(dir + "/map_static.bt"));
        EXPECT_NEAR(tree.getResolution(), map.params().octomap_resolution_m, 1e-9);
        // Rays from the first camera to the wall: cells before it free, the wall occupied.
        const mrpt::poses::CPose3D T_wc =
            mrpt::poses::CPose3D(poseAt(0, kFrames).x(), poseAt(0, kFrames).y(), 0,
                                 poseAt(0, kFrames).z(), 0, 0) +
            robotCamera();
        const octomap::point3d o(T_wc.x(), T_wc.y(), T_wc.z());
        size_t checked = 0, free_cells = 0, occupied = 0, wall_hits = 0;
        for (const float y : {-0.8f, -0.4f, 0.0f, 0.4f})
        {
            const octomap::point3d wall(sc.wall_x, y, 0.6f);
            octomap::KeyRay ray;
            ASSERT_TRUE(tree.computeRayKeys(o, wall, ray));
            for (const auto& k : ray)
            {
                const auto c = tree.keyToCoord(k);
                if ((c - o).norm() < 0.6 || c.x() > sc.wall_x - 0.15) continue;
                ++checked;
                const auto* node = tree.search(k);
                if (node && !tree.isNodeOccupied(node)) ++free_cells;
                if (node && tree.isNodeOccupied(node)) ++occupied;
            }
            const auto* hit = tree.search(octomap::point3d(sc.wall_x + 0.01f, y, 0.6f));
            if (hit && tree.isNodeOccupied(hit)) ++wall_hits;
        }
        ASSERT_GT(checked, 80u);
        std::printf(
            "free space (ray stride %d): %zu of %zu cells before the wall free, %zu "
            "occupied\n",
            ray_stride, free_cells, checked, occupied);
        EXPECT_GE(static_cast<double>(free_cells) / checked, ray_stride == 1 ? 0.95 : 0.85);
        EXPECT_EQ(occupied, 0u);
        EXPECT_EQ(wall_hits, 4u);
    }
}

TEST(StaticMap, DynamicBoxIsKeptOutAtOldAndNewPlace)
{
    // Frames 0..11: box at A (against the wall), its landmark static. Frames 12..23: box at B,
    // the landmark dynamic with its old place at A and its new place at B, observed.
    Scene at_a, at_b;
    at_b.box.lo = {1.9, 0.5, 0.0};
    at_b.box.hi = {2.3, 1.0, 0.45};
    const Eigen::Vector3d p_a(2.6, 0.0, 0.3), p_b(1.9, 0.75, 0.25);  // front face points
    auto run = [&](bool exclude)
    {
        auto map = std::make_unique<StaticMap>();
        StaticMapParams p;
        p.exclude_dynamic = exclude;
        map->setParams(p);
        FakeBackend be;
        for (int k = 0; k < kFrames; ++k)
        {
            if (k < kFrames / 2)
                feed(*map, be, at_a, k, kFrames, {landmark(kBoxId, p_a, false)}, false);
            else
            {
                auto l = landmark(kBoxId, p_b, true);
                l.has_old_place = true;
                l.p_old = p_a;
                feed(*map, be, at_b, k, kFrames, {l}, true);
            }
        }
        map->write(freshDir("dyn"));
        return map;
    };
    const auto with = run(true);
    const auto without = run(false);
    const auto mw = with->staticPoints(), mo = without->staticPoints();
    const auto cw = count(mw, at_a, {at_a.box, at_b.box});
    const auto co = count(mo, at_a, {at_a.box, at_b.box});
    // Points on floor and walls (outside both boxes grown by 5 cm) that stay.
    auto outside = [&](const core::MapPoints& m)
    {
        size_t n = 0;
        for (const auto& q : m.xyz)
            if (!at_a.box.contains(q.cast<double>(), 0.05) &&
                !at_b.box.contains(q.cast<double>(), 0.05))
                ++n;
        return n;
    };
    const double stay = static_cast<double>(outside(mw)) / outside(mo);
    // The wall behind the old place, seen after the box left, must stay.
    const Eigen::Vector3d wlo(2.97, -0.2, 0.05), whi(3.03, 0.2, 0.45);
    const size_t wall_w = countInRegion(mw, wlo, whi), wall_o = countInRegion(mo, wlo, whi);
    std::printf(
        "dynamic box: in boxes %zu of %zu points with exclusion, %zu of %zu without; "
        "structure kept %.4f; wall behind old place %zu vs %zu; removed %zu voxels, "
        "excluded %zu points\n",
        cw.in_box, cw.total, co.in_box, co.total, stay, wall_w, wall_o,
        with->stats().voxels_removed, with->stats().points_excluded);
    ASSERT_GT(co.in_box, 500u);
    EXPECT_LE(cw.in_box, co.in_box / 100);
    EXPECT_LE(static_cast<double>(cw.in_box) / cw.total, 0.01);
    EXPECT_GE(stay, 0.95);
    EXPECT_GT(wall_o, 50u);
    EXPECT_GE(static_cast<double>(wall_w), 0.8 * wall_o);
}

TEST(StaticMap, LandmarkTurningDynamicLateRemovesMappedObject)
{
    Scene sc;
    StaticMap map;
    FakeBackend be;
    const Eigen::Vector3d p_box(2.6, 0.05, 0.3);
    for (int k = 0; k < kFrames; ++k)
        feed(map, be, sc, k, kFrames, {landmark(kBoxId, p_box, false)}, false);
    const auto before = count(map.currentPoints(), sc, {sc.box});
    ASSERT_GT(before.in_box, 500u);
    // The backend now reports the landmark as dynamic (it left: new place unknown).
    auto l = landmark(kBoxId, p_box, true);
    l.located = false;
    l.has_old_place = true;
    l.p_old = p_box;
    // One more (non-key) frame reports it; the removal happens at the next keyframe or write().
    feed(map, be, sc, kFrames - 1, kFrames, {l}, false);
    const std::string dir = freshDir("late");
    map.write(dir);
    const auto after = count(map.staticPoints(), sc, {sc.box});
    std::printf("late dynamic: box points %zu -> %zu, total %zu -> %zu\n", before.in_box,
                after.in_box, before.total, after.total);
    EXPECT_LE(after.in_box, before.in_box / 50);
    EXPECT_GE(static_cast<double>(after.total), 0.8 * before.total);
    // The octree no longer holds the box as occupied.
    octomap::OcTree tree(0.1);
    ASSERT_TRUE(tree.readBinary(dir + "/map_static.bt"));
    size_t occupied = 0, cells = 0;
    for (double x = sc.box.lo.x() + 0.02; x < sc.box.lo.x() + 0.1; x += 0.04)
        for (double y = sc.box.lo.y() + 0.05; y < sc.box.hi.y() - 0.05; y += 0.04)
            for (double z = 0.08; z < sc.box.hi.z() - 0.04; z += 0.04)
            {
                ++cells;
                const auto* n = tree.search(x, y, z);
                if (n && tree.isNodeOccupied(n)) ++occupied;
            }
    EXPECT_LE(occupied, cells / 20) << occupied << " of " << cells;
}

TEST(StaticMap, EmptyOldPlaceDoesNotEraseTheWall)
{
    // No box ever; a dynamic landmark's old place floats 20 cm in front of the wall.
    Scene sc;
    sc.has_box = false;
    StaticMap map;
    FakeBackend be;
    auto l = landmark(kBoxId, {1.0, 1.0, 1.0}, true);
    l.located = false;
    l.has_old_place = true;
    l.p_old = {2.8, 0.0, 0.6};
    for (int k = 0; k < kFrames; ++k) feed(map, be, sc, k, kFrames, {l}, false);
    EXPECT_EQ(map.stats().points_excluded, 0u);
    EXPECT_EQ(map.stats().voxels_removed, 0u);
}

TEST(StaticMap, SameInputSameMap)
{
    Scene sc;
    auto run = [&]
    {
        StaticMap map;
        FakeBackend be;
        auto l = landmark(kBoxId, {2.6, 0.0, 0.3}, true);
        for (int k = 0; k < 10; ++k) feed(map, be, sc, k, 10, {l}, true);
        return map.currentPoints();
    };
    const auto a = run(), b = run();
    ASSERT_EQ(a.xyz.size(), b.xyz.size());
    for (size_t i = 0; i < a.xyz.size(); ++i)
    {
        ASSERT_EQ(a.xyz[i], b.xyz[i]) << i;
        ASSERT_EQ(a.bgr[i], b.bgr[i]) << i;
    }
}

// ---------------------------------------------------------------------------------------------
// Worker thread ([mapping] async): same result, bounded queue, failures, shutdown.
namespace
{
/// The dynamic-box run of DynamicBoxIsKeptOutAtOldAndNewPlace (removal at both places and
/// frame segmentation), with `p`; returns the written map.
core::MapPoints runDynamicBox(const StaticMapParams& p, StaticMap::Stats* st = nullptr)
{
    Scene at_a, at_b;
    at_b.box.lo = {1.9, 0.5, 0.0};
    at_b.box.hi = {2.3, 1.0, 0.45};
    StaticMap map;
    map.setParams(p);
    FakeBackend be;
    for (int k = 0; k < kFrames; ++k)
    {
        auto l = landmark(
            kBoxId,
            k < kFrames / 2 ? Eigen::Vector3d(2.6, 0.0, 0.3) : Eigen::Vector3d(1.9, 0.75, 0.25),
            k >= kFrames / 2);
        l.has_old_place = k >= kFrames / 2;
        l.p_old = {2.6, 0.0, 0.3};
        feed(map, be, k < kFrames / 2 ? at_a : at_b, k, kFrames, {l}, k >= kFrames / 2);
    }
    map.write(freshDir("async"));
    if (st) *st = map.stats();
    return map.staticPoints();
}
}  // namespace

TEST(StaticMap, WorkerThreadGivesTheSameMap)
{
    StaticMapParams sync;
    sync.async = false;
    StaticMap::Stats s_sync, s_async, s_q1;
    const auto a = runDynamicBox(sync, &s_sync);
    StaticMapParams async;
    ASSERT_TRUE(async.async);  // the default
    const auto b = runDynamicBox(async, &s_async);
    async.async_max_queued_keyframes = 1;  // update() waits for the worker at every keyframe
    const auto c = runDynamicBox(async, &s_q1);
    ASSERT_GT(a.xyz.size(), 10000u);
    ASSERT_EQ(a.xyz.size(), b.xyz.size());
    ASSERT_EQ(a.xyz.size(), c.xyz.size());
    for (size_t i = 0; i < a.xyz.size(); ++i)
    {
        ASSERT_EQ(a.xyz[i], b.xyz[i]) << i;
        ASSERT_EQ(a.bgr[i], b.bgr[i]) << i;
        ASSERT_EQ(a.xyz[i], c.xyz[i]) << i;
    }
    for (const auto* s : {&s_async, &s_q1})
    {
        EXPECT_EQ(s->frames, s_sync.frames);
        EXPECT_EQ(s->keyframes, s_sync.keyframes);
        EXPECT_EQ(s->voxels, s_sync.voxels);
        EXPECT_EQ(s->points_integrated, s_sync.points_integrated);
        EXPECT_EQ(s->points_excluded, s_sync.points_excluded);
        EXPECT_EQ(s->voxels_removed, s_sync.voxels_removed);
    }
    EXPECT_GT(s_sync.voxels_removed, 0u);
    EXPECT_GT(s_sync.points_excluded, 0u);
}

TEST(StaticMap, WorkerReportsItsTimeAndQueriesWait)
{
    Scene sc;
    StaticMap map;
    FakeBackend be;
    for (int k = 0; k < 8; ++k) feed(map, be, sc, k, 8, {}, false);
    // A query right after update() sees every queued keyframe.
    const auto st = map.stats();
    EXPECT_EQ(st.frames, 8u);
    EXPECT_GE(st.keyframes, 4u);
    EXPECT_GT(map.currentPoints().xyz.size(), 5000u);
    const auto sec = map.stageSeconds();
    for (const char* k :
         {"integration", "segmentation", "export", "map_insert", "map_octomap", "map_planes",
          "map_segment", "map_remove", "map_change", "map_worker_cpu", "map_queue_wait"})
        EXPECT_TRUE(sec.count(k)) << k;
    EXPECT_GT(sec.at("map_worker_cpu"), 0.0);
    EXPECT_GT(sec.at("map_octomap"), 0.0);
}

TEST(StaticMap, WorkerFailureIsThrownByTheNextCall)
{
    for (const bool async : {true, false})
    {
        Scene sc;
        StaticMap map;
        StaticMapParams p;
        p.async = async;
        p.keyframe_every_n_frames = 1;
        map.setParams(p);
        map.failAtKeyframeForTest(3, "injected failure");
        FakeBackend be;
        std::string what;
        int thrown_at = -1;
        for (int k = 0; k < 12 && thrown_at < 0; ++k)
        {
            try
            {
                feed(map, be, sc, k, 12, {}, false);
            }
            catch (const std::runtime_error& e)
            {
                what = e.what();
                thrown_at = k;
            }
        }
        if (thrown_at < 0)
        {
            // the queue may still hold the failing keyframe: write() throws it
            try
            {
                map.write(freshDir("fail"));
            }
            catch (const std::runtime_error& e)
            {
                what = e.what();
            }
        }
        EXPECT_NE(what.find("injected failure"), std::string::npos) << async << ": " << what;
        // the step that failed: keyframe 3 is frame 2
        EXPECT_NE(what.find("synthetic frame 2"), std::string::npos) << async << ": " << what;
        if (!async)
        {
            EXPECT_EQ(thrown_at, 2);
        }
        // sticky: the map is incomplete, nothing is written
        const std::string dir = freshDir("fail");
        EXPECT_THROW(map.write(dir), std::runtime_error);
        EXPECT_FALSE(std::filesystem::exists(dir + "/map_static.pcd"));
        EXPECT_THROW(feed(map, be, sc, 0, 12, {}, false), std::runtime_error);
        // setParams starts afresh
        map.setParams(p);
        EXPECT_NO_THROW(feed(map, be, sc, 0, 12, {}, false));
    }
}

TEST(StaticMap, WorkerStopsWhenTheRunIsAborted)
{
    // Keyframes still queued when the map is destroyed (an exception elsewhere ends the run):
    // the destructor joins the worker without processing them all, and does not hang.
    Scene sc;
    std::vector<std::shared_ptr<core::RgbdFrame>> frames;
    for (int k = 0; k < 6; ++k)
        frames.push_back(renderFrame(sc, poseAt(k, 6), kW, kH, 7u + static_cast<uint32_t>(k)));
    try
    {
        StaticMap map;
        StaticMapParams p;
        p.keyframe_every_n_frames = 1;
        map.setParams(p);
        FakeBackend be;
        for (int k = 0; k < 6; ++k)
        {
            core::Step step;
            step.index = static_cast<size_t>(k);
            step.rgbd = frames[static_cast<size_t>(k)];
            be.robot_est.x = poseAt(k, 6);
            map.update(step, be);
        }
        throw std::runtime_error("aborted");
    }
    catch (const std::runtime_error& e)
    {
        EXPECT_STREQ(e.what(), "aborted");
    }
    StaticMap idle;  // never used: no thread to join
}

TEST(StaticMap, ConfigAndBadInput)
{
    // The shipped pipeline config's [mapping] section.
    const std::string ini = std::string(DEKF_SOURCE_DIR) + "/config/rgbd.ini";
    auto cfg = core::Config::fromFile(ini);
    auto mp = core::mappingRegistry().create("static_map", "test");
    mp->configure(cfg, "mapping");
    for (const auto& sec : cfg.sections())  // the other stages' sections are not read here
        if (sec != "mapping") cfg.markSectionUsed(sec);
    EXPECT_NO_THROW(cfg.checkAllUsed());
    // every key of [mapping] is a member
    StaticMapParams defaults;
    auto* sm = dynamic_cast<StaticMap*>(mp.get());
    ASSERT_NE(sm, nullptr);
    EXPECT_EQ(sm->params().voxel_size_m, defaults.voxel_size_m);

    auto bad = core::Config::fromFile(ini, {"mapping.voxel_size_m=-1"});
    try
    {
        StaticMap m;
        m.configure(bad, "mapping");
        FAIL() << "no error";
    }
    catch (const core::ConfigError& e)
    {
        EXPECT_NE(std::string(e.what()).find("voxel_size_m"), std::string::npos) << e.what();
    }
    // Non-RGB-D steps are ignored; malformed frames throw naming the step.
    StaticMap m;
    FakeBackend be;
    core::Step s;
    s.source = "x.rawlog record 3";
    EXPECT_NO_THROW(m.update(s, be));
    auto f = std::make_shared<core::RgbdFrame>();
    f->width = 4;
    f->height = 4;
    f->fx = f->fy = 1;
    s.rgbd = f;
    try
    {
        m.update(s, be);
        FAIL() << "no error";
    }
    catch (const std::runtime_error& e)
    {
        EXPECT_NE(std::string(e.what()).find("record 3"), std::string::npos) << e.what();
    }
    // Unwritable output folder: a clear error.
    EXPECT_THROW(m.write("/nonexistent_dekf_folder/x"), std::runtime_error);
}

TEST(StaticMap, VoxelMapStaysWithinItsBound)
{
    Scene sc;
    StaticMap map;
    StaticMapParams p;
    p.max_map_voxels = 5000;
    map.setParams(p);
    FakeBackend be;
    for (int k = 0; k < 8; ++k) feed(map, be, sc, k, 8, {}, false);
    EXPECT_LE(map.stats().voxels, 5000u);
    EXPECT_GT(map.stats().voxels_dropped, 0u);
    StaticMapParams bad;
    bad.voxel_size_m = 0;
    EXPECT_THROW(map.setParams(bad), std::invalid_argument);
}

// ---------------------------------------------------------------------------------------------
// Geometric change detection (issue 5: objects that moved without a re-identified landmark).
namespace
{
/// Two sweeps (before and after a change) of a static scene, no dynamic landmarks.
std::unique_ptr<StaticMap> runTwoSweeps(const Scene& before, const Scene& after, bool detect)
{
    auto map = std::make_unique<StaticMap>();
    StaticMapParams p;
    p.detect_appeared = detect;
    p.detect_vanished = detect;
    map->setParams(p);
    FakeBackend be;
    for (int phase = 0; phase < 2; ++phase)
        for (int k = 0; k < kFrames; ++k)
        {
            // the second sweep goes back along the first one (other noise)
            const int kk = phase == 0 ? k : kFrames - 1 - k;
            core::Step step;
            step.index = static_cast<size_t>(phase * kFrames + k);
            step.source = "synthetic frame " + std::to_string(step.index);
            const Eigen::Vector3d r = poseAt(kk, kFrames);
            step.rgbd = renderFrame(phase == 0 ? before : after, r, kW, kH,
                                    100u + static_cast<uint32_t>(step.index));
            be.robot_est.x = r;
            map->update(step, be);
        }
    map->write(freshDir("change"));
    return map;
}

Scene freeStandingBox(bool present)
{
    Scene sc;
    sc.has_box = present;
    sc.box.lo = {1.8, -0.3, 0.0};
    sc.box.hi = {2.2, 0.2, 0.4};
    return sc;
}
}  // namespace

TEST(StaticMap, AppearedBoxIsExcludedWithoutLandmarks)
{
    const Scene empty = freeStandingBox(false), with_box = freeStandingBox(true);
    const auto on = runTwoSweeps(empty, with_box, true);
    const auto off = runTwoSweeps(empty, with_box, false);
    const auto c_on = count(on->staticPoints(), with_box, {with_box.box});
    const auto c_off = count(off->staticPoints(), with_box, {with_box.box});
    std::printf(
        "appeared box: %zu of %zu points in the box with detection, %zu of %zu without; "
        "%zu seeds, %zu voxels excluded\n",
        c_on.in_box, c_on.total, c_off.in_box, c_off.total, on->stats().change_seeds,
        on->stats().voxels_changed);
    ASSERT_GT(c_off.in_box, 300u);
    EXPECT_LE(c_on.in_box, c_off.in_box / 20);
    // floor and walls stay (the box's contact rim may go)
    EXPECT_GE(static_cast<double>(c_on.total - c_on.in_box), 0.97 * (c_off.total - c_off.in_box));
}

TEST(StaticMap, VanishedBoxIsDroppedFromTheCloud)
{
    const Scene with_box = freeStandingBox(true), empty = freeStandingBox(false);
    const auto on = runTwoSweeps(with_box, empty, true);
    const auto off = runTwoSweeps(with_box, empty, false);
    const auto c_on = count(on->staticPoints(), with_box, {with_box.box});
    const auto c_off = count(off->staticPoints(), with_box, {with_box.box});
    std::printf(
        "vanished box: %zu of %zu points in the box with detection, %zu of %zu without; "
        "%zu voxels dropped\n",
        c_on.in_box, c_on.total, c_off.in_box, c_off.total, on->stats().voxels_vanished);
    ASSERT_GT(c_off.in_box, 300u);
    EXPECT_LE(c_on.in_box, c_off.in_box / 10);
}

TEST(StaticMap, StaticSceneKeepsItsPointsWithChangeDetection)
{
    const Scene sc = freeStandingBox(true);
    const auto on = runTwoSweeps(sc, sc, true);
    const auto off = runTwoSweeps(sc, sc, false);
    const size_t n_on = on->staticPoints().xyz.size(), n_off = off->staticPoints().xyz.size();
    std::printf("static scene: %zu points with detection, %zu without (%zu seeds, %zu vanished)\n",
                n_on, n_off, on->stats().change_seeds, on->stats().voxels_vanished);
    ASSERT_GT(n_off, 10000u);
    EXPECT_GE(static_cast<double>(n_on), 0.99 * n_off);
}

TEST(StaticMap, ChangeDetectionKeysAreValidated)
{
    const std::string ini = std::string(DEKF_SOURCE_DIR) + "/config/rgbd.ini";
    for (const std::string bad :
         {"mapping.change_min_keyframes=0", "mapping.appear_free_max_probability=0.7",
          "mapping.vanish_margin_m=0", "mapping.appear_margin_cells=9", "mapping.async=maybe",
          "mapping.async_max_queued_keyframes=0"})
    {
        auto cfg = core::Config::fromFile(ini, {bad});
        StaticMap m;
        try
        {
            m.configure(cfg, "mapping");
            ADD_FAILURE() << "no error for " << bad;
        }
        catch (const core::ConfigError& e)
        {
            const std::string key = bad.substr(8, bad.find('=') - 8);
            EXPECT_NE(std::string(e.what()).find(key), std::string::npos) << e.what();
        }
    }
}
