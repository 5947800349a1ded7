/// Issue 5, frontend "rgbd" on the synthetic test scene: observations on the true surfaces,
/// odometry reproducing the true path, RgbdFrame contents, determinism.

#include "RgbdFrontendTestUtil.h"

#include <dekf/core/Stages.h>
#include <dekf/simulation/rgbd/RgbdGroundTruth.h>
#include <mrpt/math/CQuaternion.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <fstream>
#include <iterator>
#include <thread>

namespace dekf::frontend::test
{
namespace
{
mrpt::poses::CPose3D toPose(const core::StampedPose& s)
{
    const mrpt::math::CQuaternionDouble q(s.q.w(), s.q.x(), s.q.y(), s.q.z());
    return mrpt::poses::CPose3D(q, s.p.x(), s.p.y(), s.p.z());
}
}  // namespace

TEST(RgbdFrontendSim, ObservationsLieOnTheTrueSurfaces)
{
    const std::string dir = freshDir("surfaces");
    const std::string rawlog = simulate(dir);
    const auto gt = sim::RgbdGroundTruth::load(rawlog);
    const auto steps = runAll(rawlog);
    ASSERT_EQ(steps.size(), gt.camera.size());
    ASSERT_GT(steps.size(), 80u);

    // Noiseless depth of the same frames, from the simulator's renderer.
    const auto cfg = simConfig();
    sim::RgbdSimulator simulator(sim::RgbdScenario::load(cfg), 7);
    sim::RenderBuffers truth;

    size_t frames_with_30 = 0, checked = 0, within = 0;
    for (size_t k = 0; k < steps.size(); ++k)
    {
        const core::Step& s = steps[k];
        EXPECT_EQ(s.index, k);
        EXPECT_EQ(s.model, core::ObservationModel::Point3D);
        EXPECT_TRUE(s.sensed);
        EXPECT_TRUE(s.fov_from_source);
        EXPECT_NEAR(core::toSeconds(s.stamp), gt.camera[k].t, 1e-6);
        EXPECT_NE(s.source.find("room.rawlog record"), std::string::npos);
        if (s.observations.size() >= 30) ++frames_with_30;
        ASSERT_TRUE(s.rgbd);
        // The camera pose on the robot composed with the true robot pose is the true camera.
        const auto T_world_cam = toPose(gt.robot[k]) + s.T_robot_sensor;
        const auto T_gt = toPose(gt.camera[k]);
        // (the TUM files carry 9 decimals)
        ASSERT_LT((T_world_cam.asVectorVal() - T_gt.asVectorVal()).norm(), 1e-5) << s.source;
        if (k % 10 != 0) continue;
        simulator.renderFrame(k, truth);
        const auto& f = *s.rgbd;
        for (const auto& o : s.observations)
        {
            ASSERT_EQ(o.id, core::kNoId);
            ASSERT_EQ(o.z.size(), 3);
            ASSERT_EQ(o.descriptor.size(), 64u);
            // World point back through the true camera: the keypoint's pixel.
            double wx, wy, wz, cx, cy, cz;
            T_gt.composePoint(o.z[0], o.z[1], o.z[2], wx, wy, wz);
            T_gt.inverseComposePoint(wx, wy, wz, cx, cy, cz);
            ASSERT_NEAR(f.fx * cx / cz + f.cx, o.u_px, 1e-6);
            ASSERT_NEAR(f.fy * cy / cz + f.cy, o.v_px, 1e-6);
            // Its depth against the rendered depth at that pixel, within 3 sigma.
            const int u = static_cast<int>(std::lround(o.u_px));
            const int v = static_cast<int>(std::lround(o.v_px));
            const double d_true = truth.depth[static_cast<size_t>(v) * f.width + u];
            ++checked;
            if (std::abs(cz - d_true) <= 3.0 * std::sqrt(o.R(2, 2))) ++within;
        }
    }
    EXPECT_GE(frames_with_30, steps.size() * 9 / 10)
        << frames_with_30 << " of " << steps.size() << " frames with >= 30 observations";
    std::cout << within << " of " << checked << " points within 3 sigma of the true depth; "
              << frames_with_30 << " of " << steps.size() << " frames with >= 30 observations\n";
    ASSERT_GT(checked, 300u);
    EXPECT_GE(static_cast<double>(within) / checked, 0.95) << within << " of " << checked;
}

TEST(RgbdFrontendSim, WheelOdometryReproducesTheTruePath)
{
    // Without the simulator's wheel scale errors and slip, the ticks are the true wheel travel.
    const std::string dir = freshDir("odometry");
    const std::string rawlog =
        simulate(dir, {"odometry.left_scale_error=0", "odometry.right_scale_error=0",
                       "odometry.slip_sigma_per_sqrt_m=0"});
    const auto gt = sim::RgbdGroundTruth::load(rawlog);
    // Encoders with this robot's calibration (rgbd_test.ini: 10000 ticks/m, 0.35 m), odometry
    // alone.
    const auto steps = runAll(rawlog, {"frontend.motion=odometry", "frontend.odometry=encoders",
                                       "frontend.ticks_per_m=10000", "frontend.wheel_base_m=0.35"});
    ASSERT_GE(steps.size(), 30u);
    EXPECT_TRUE(steps[0].motions.empty());
    EXPECT_TRUE(steps[0].motion.reported);
    // Integrate method.md eq. 8 from the true first pose.
    double x = gt.robot[0].p.x(), y = gt.robot[0].p.y(), th = gt.robot[0].yaw();
    double max_err = 0;
    for (size_t k = 1; k < steps.size(); ++k)
    {
        ASSERT_EQ(steps[k].motions.size(), 1u) << steps[k].source;
        EXPECT_EQ(steps[k].motion.source, core::MotionSource::Odometry);
        const auto& m = steps[k].motions[0];
        ASSERT_EQ(m.kind, core::Motion::Kind::WheelTravel);
        EXPECT_DOUBLE_EQ(m.wheel_base_m, 0.35);
        EXPECT_GT(m.wheel_cov(0, 0), 0);
        const double ds = 0.5 * (m.ds_left_m + m.ds_right_m);
        const double dth = (m.ds_right_m - m.ds_left_m) / m.wheel_base_m;
        x += ds * std::cos(th + 0.5 * dth);
        y += ds * std::sin(th + 0.5 * dth);
        th += dth;
        max_err = std::max(max_err, std::hypot(x - gt.robot[k].p.x(), y - gt.robot[k].p.y()));
    }
    // The whole lap (about 9 m and four 90-degree turns) within 3 cm.
    EXPECT_LT(max_err, 0.03);
    const double travelled =
        std::hypot(gt.robot[20].p.x() - gt.robot[0].p.x(), gt.robot[20].p.y() - gt.robot[0].p.y());
    EXPECT_GT(travelled, 1.0);  // the check covers real motion

    // odometry = auto: increments of the pose the rawlog carries, with the per-metre noise.
    const auto pose_steps = runAll(rawlog, {"frontend.motion=odometry"});
    ASSERT_EQ(pose_steps.size(), steps.size());
    double px = gt.robot[0].p.x(), py = gt.robot[0].p.y(), pth = gt.robot[0].yaw();
    double pose_err = 0;
    for (size_t k = 1; k < pose_steps.size(); ++k)
    {
        ASSERT_EQ(pose_steps[k].motions.size(), 1u);
        const auto& m = pose_steps[k].motions[0];
        ASSERT_EQ(m.kind, core::Motion::Kind::PoseIncrement);
        ASSERT_TRUE(m.has_cov);
        // sigma_xy^2 = 0.03^2 d + 0.002^2 dt (config/rgbd.ini), d the path in this interval.
        const double d = std::hypot(m.delta.x(), m.delta.y());
        const double dt =
            core::toSeconds(pose_steps[k].stamp) - core::toSeconds(pose_steps[k - 1].stamp);
        EXPECT_NEAR(m.cov(0, 0), 0.03 * 0.03 * d + 0.002 * 0.002 * dt, 1e-6 + 0.02 * m.cov(0, 0))
            << k;
        px += std::cos(pth) * m.delta.x() - std::sin(pth) * m.delta.y();
        py += std::sin(pth) * m.delta.x() + std::cos(pth) * m.delta.y();
        pth += m.delta.z();
        pose_err = std::max(pose_err, std::hypot(px - gt.robot[k].p.x(), py - gt.robot[k].p.y()));
    }
    EXPECT_LT(pose_err, 0.03);
}

TEST(RgbdFrontendSim, RgbdFrameHoldsRawDepthAndColour)
{
    const std::string dir = freshDir("frame");
    const std::string rawlog = simulate(dir);
    std::vector<std::string> ov;
    if (const char* e = std::getenv("RGBD_TEST_SET")) ov = {std::string(e)};
    if (const char* e = std::getenv("RGBD_TEST_SET2")) ov.push_back(e);
    auto f = makeFrontend(frontendConfig(ov));
    f->open(rawlog);
    core::Step s;
    ASSERT_TRUE(f->next(s));
    ASSERT_TRUE(s.rgbd);
    const auto& fr = *s.rgbd;
    EXPECT_EQ(fr.width, 320);
    EXPECT_EQ(fr.height, 240);
    ASSERT_EQ(fr.depth_m.size(), 320u * 240u);
    ASSERT_EQ(fr.bgr.size(), 320u * 240u * 3u);
    EXPECT_EQ(fr.T_robot_camera.asVectorVal(), s.T_robot_sensor.asVectorVal());
    // Not gated to [depth] max_depth_m: far depths (up to the sensor's 5 m) remain.
    float mx = 0;
    size_t valid = 0;
    for (float d : fr.depth_m)
    {
        mx = std::max(mx, d);
        if (d > 0) ++valid;
    }
    EXPECT_GT(mx, 3.6f);
    EXPECT_LE(mx, 5.0f + 1e-3f);
    EXPECT_GT(valid, fr.depth_m.size() / 2);
    // Fov from the intrinsics (rgbd_test.ini: fx = 262.5 at 320 px: about 63 deg).
    EXPECT_NEAR(s.fov.fov_h_rad, 2 * std::atan(160.0 / fr.fx), 0.01);
    EXPECT_DOUBLE_EQ(s.fov.max_range_m, 3.5);
    // The frame describes points in the observations' descriptor space (backend appearance
    // test): at an observation's own keypoint the same descriptor; elsewhere a different one.
    ASSERT_TRUE(static_cast<bool>(fr.describe));
    ASSERT_GE(s.observations.size(), 10u);
    std::vector<core::RgbdFrame::ImagePoint> pts;
    for (size_t i = 0; i < 10; ++i)
        pts.push_back({s.observations[i].u_px, s.observations[i].v_px, s.observations[i].size_px});
    pts.push_back({s.observations[0].u_px + 4 * s.observations[0].size_px, s.observations[0].v_px,
                   s.observations[0].size_px});
    const auto d = fr.describe(pts);
    ASSERT_EQ(d.size(), pts.size());
    const auto l2 = [](const std::vector<float>& a, const std::vector<float>& b)
    {
        double s2 = 0;
        for (size_t j = 0; j < a.size(); ++j) s2 += (a[j] - b[j]) * (a[j] - b[j]);
        return std::sqrt(s2);
    };
    for (size_t i = 0; i < 10; ++i)
    {
        ASSERT_EQ(d[i].size(), s.observations[i].descriptor.size()) << i;
        EXPECT_LT(l2(d[i], s.observations[i].descriptor), 0.02) << i;
    }
    EXPECT_GT(l2(d[10], s.observations[0].descriptor), 0.1);
    // Stage times and progress.
    const auto t = f->stageSeconds();
    EXPECT_EQ(t.size(), 4u);
    EXPECT_EQ(t.count("visual_odometry"), 1u);
    EXPECT_GT(t.at("ingest"), 0.0);
    EXPECT_GT(t.at("features"), 0.0);
    EXPECT_GT(t.at("depth"), 0.0);
    EXPECT_GT(f->fractionRead(), 0.0);
    size_t n = 1, sum_detected = 0, sum_depth = 0, sum_distinct = 0, sum_kept = 0;
    do
    {
        const auto& c = f->lastFrameCounts();
        sum_detected += c.detected;
        sum_depth += c.with_depth;
        sum_distinct += c.distinct;
        sum_kept += c.kept;
        EXPECT_EQ(c.kept, s.observations.size());
        EXPECT_LE(c.kept, 300u);
    } while (f->next(s) && ++n);
    std::cout << "per frame: keypoints " << sum_detected / n << ", with depth " << sum_depth / n
              << ", distinct " << sum_distinct / n << ", kept " << sum_kept / n << "\n";
    EXPECT_GT(sum_kept / n, 50u);
    EXPECT_DOUBLE_EQ(f->fractionRead(), 1.0);
}

TEST(RgbdFrontendSim, ExternalImagesGiveTheSameObservations)
{
    const std::string dir_in = freshDir("inline");
    const std::string dir_ex = freshDir("external");
    const std::string in = simulate(dir_in);
    const std::string ex = simulate(dir_ex, {"output.image_storage=external"});
    const auto a = runAll(in);
    const auto b = runAll(ex);
    ASSERT_EQ(a.size(), b.size());
    for (size_t k = 0; k < a.size(); ++k) expectSameObservations(a[k], b[k]);

    // A missing image file: named, with the record.
    {
        std::vector<std::string> pngs;
        for (const auto& e : std::filesystem::directory_iterator(dir_ex + "/room_Images"))
            pngs.push_back(e.path().string());
        std::sort(pngs.begin(), pngs.end());
        ASSERT_EQ(pngs.size(), a.size());
        std::filesystem::rename(pngs[2], pngs[2] + ".bak");
        const std::string e = [&]
        {
            try
            {
                runAll(ex);
            }
            catch (const std::runtime_error& err)
            {
                return std::string(err.what());
            }
            return std::string();
        }();
        EXPECT_NE(e.find(pngs[2]), std::string::npos) << e;
        EXPECT_NE(e.find("record 5"), std::string::npos) << e;
        std::filesystem::rename(pngs[2] + ".bak", pngs[2]);
    }

    // Without the images folder: a clear message naming it.
    std::filesystem::rename(dir_ex + "/room_Images", dir_ex + "/moved_Images");
    auto f = makeFrontend(frontendConfig());
    f->open(ex);
    core::Step s;
    try
    {
        f->next(s);
        FAIL() << "expected an error for the missing images folder";
    }
    catch (const std::runtime_error& e)
    {
        const std::string msg = e.what();
        EXPECT_NE(msg.find(dir_ex + "/room_Images"), std::string::npos) << msg;
        EXPECT_NE(msg.find("does not exist"), std::string::npos) << msg;
        EXPECT_NE(msg.find("record 1"), std::string::npos) << msg;
    }
}

TEST(RgbdFrontendSim, DeterministicAndRegistered)
{
    const std::string dir = freshDir("determinism");
    const std::string rawlog = simulate(dir);
    ASSERT_TRUE(rgbdFrontendRegistered());
    ASSERT_TRUE(core::frontendRegistry().has("rgbd"));
    // Two OpenCV workers, then one (each frontend alone: OpenCV's count is process-wide and
    // does not change while another frontend is open).
    const auto b = runAll(rawlog, {"frontend.threads=2"});
    auto fe = core::frontendRegistry().create("rgbd", "test");
    const auto cfg = frontendConfig({"frontend.threads=1", "frontend.prefetch=false"});
    fe->configure(cfg, "frontend");
    fe->open(rawlog);
    EXPECT_EQ(cv::getNumThreads(), 1);
    core::Step s;
    size_t k = 0;
    while (fe->next(s))
    {
        ASSERT_LT(k, b.size());
        expectSameObservations(s, b[k++]);
    }
    EXPECT_EQ(k, b.size());
}

// A frontend reading on one thread while another thread keeps asking for other OpenCV worker
// counts, as the frontends of the other runs of dekf-experiment or a batch do when they open.
// Before OpenCvThreadsLease every open called cv::setNumThreads, and one called while another
// frontend was inside SURF's cv::parallel_for_ crashes or hangs OpenCV 4.6's TBB backend
// (dekf-experiment hung so with two jobs; without the lease this test crashes).
TEST(RgbdFrontendSim, OtherRunsOpeningNeverChangeOpenCvThreadsUnderAReadingFrontend)
{
    const int before = cv::getNumThreads();
    const std::string dir = freshDir("opencv_threads");
    const std::string rawlog = simulate(dir);
    auto fe = makeFrontend(frontendConfig({"frontend.threads=2", "frontend.prefetch=false"}));
    fe->open(rawlog);
    ASSERT_EQ(cv::getNumThreads(), 2);
    std::atomic<bool> done{false};
    std::atomic<size_t> refused{0}, changed{0};
    std::thread other(
        [&]
        {
            for (int k = 0; !done; ++k)
            {
                OpenCvThreadsLease lease;
                if (!lease.acquire(1 + (k % 3 == 0 ? 2 : 0))) ++refused;
                if (cv::getNumThreads() != 2) ++changed;
            }
        });
    size_t frames = 0;
    core::Step s;
    while (fe->next(s)) ++frames;
    done = true;
    other.join();
    EXPECT_GT(frames, 80u);
    EXPECT_GT(refused.load(), 0u);
    EXPECT_EQ(changed.load(), 0u);
    EXPECT_EQ(cv::getNumThreads(), 2);
    fe.reset();
    EXPECT_EQ(OpenCvThreadsLease::heldCount(), 0);
    cv::setNumThreads(before);
}

}  // namespace dekf::frontend::test

namespace dekf::frontend::test
{
// Issue 11: visual odometry alone (no SLAM) on the test room: every frame estimated, and the
// chained planar increments drift little per metre travelled.
TEST(RgbdFrontendSim, VisualOdometryAloneDriftsLittle)
{
    const std::string dir = freshDir("vo");
    const std::string rawlog = simulate(dir);
    const auto gt = sim::RgbdGroundTruth::load(rawlog);
    const auto steps = runAll(rawlog, {"frontend.motion=visual"});
    ASSERT_EQ(steps.size(), gt.robot.size());
    double x = gt.robot[0].p.x(), y = gt.robot[0].p.y(), th = gt.robot[0].yaw();
    double path = 0, max_err = 0, err = 0;
    size_t visual = 0;
    for (size_t k = 1; k < steps.size(); ++k)
    {
        const auto& m = steps[k].motion;
        ASSERT_TRUE(m.reported);
        ASSERT_TRUE(m.visual_tried);
        if (m.source == core::MotionSource::Visual) ++visual;
        ASSERT_EQ(steps[k].motions.size(), m.source == core::MotionSource::Visual ? 1u : 0u);
        if (!steps[k].motions.empty())
        {
            const auto& d = steps[k].motions[0].delta;
            x += std::cos(th) * d.x() - std::sin(th) * d.y();
            y += std::sin(th) * d.x() + std::cos(th) * d.y();
            th += d.z();
        }
        path += (gt.robot[k].p - gt.robot[k - 1].p).head<2>().norm();
        err = std::hypot(x - gt.robot[k].p.x(), y - gt.robot[k].p.y());
        max_err = std::max(max_err, err);
    }
    std::printf(
        "visual odometry alone: %zu of %zu frames, %.2f m path, final error %.3f m "
        "(%.2f %% of the path), largest %.3f m\n",
        visual, steps.size() - 1, path, err, 100 * err / path, max_err);
    EXPECT_EQ(visual, steps.size() - 1);
    EXPECT_GT(path, 8.0);
    EXPECT_LT(err / path, 0.01);
}
}  // namespace dekf::frontend::test

namespace dekf::frontend::test
{
// Issue 15, item 1: a cut RGB-D rawlog (gz, as the simulator writes it) gives the frames before
// the cut, the same as the whole file's, with and without the read-ahead thread, and says
// where it was cut; strict reading throws naming the record.
TEST(RgbdFrontendSim, CutRawlogGivesTheFramesBeforeTheCut)
{
    const std::string dir = freshDir("cut");
    const std::string rawlog = simulate(dir);
    const auto whole = runAll(rawlog, {"frontend.threads=1"});
    ASSERT_GT(whole.size(), 80u);
    const std::string cut = dir + "/cut.rawlog";
    {
        std::ifstream in(rawlog, std::ios::binary);
        const std::string bytes{std::istreambuf_iterator<char>(in),
                                std::istreambuf_iterator<char>()};
        std::ofstream(cut, std::ios::binary)
            .write(bytes.data(), static_cast<std::streamsize>(bytes.size() * 3 / 5));
    }
    for (const bool prefetch : {true, false})
    {
        SCOPED_TRACE(prefetch ? "prefetch" : "no prefetch");
        auto fe =
            makeFrontend(frontendConfig({"frontend.threads=1", std::string("frontend.prefetch=") +
                                                                   (prefetch ? "true" : "false")}));
        fe->open(cut);
        core::Step s;
        size_t k = 0;
        while (fe->next(s))
        {
            ASSERT_LT(k, whole.size());
            expectSameObservations(s, whole[k++]);
        }
        // The cut loses the frame it falls in, and perhaps the one waiting for its odometry.
        EXPECT_GT(k, whole.size() / 2);
        EXPECT_LT(k, whole.size() * 3 / 4);
        const auto damage = fe->inputDamage();
        ASSERT_EQ(damage.size(), 1u);
        EXPECT_EQ(damage[0].file, cut);
        EXPECT_FALSE(damage[0].resynchronised);
        EXPECT_NE(damage[0].what.find("truncated"), std::string::npos) << damage[0].what;
        EXPECT_GT(damage[0].record, 2 * k - 4);  // records: odometry and frame per step
    }
    auto strict = makeFrontend(frontendConfig({"frontend.threads=1"}));
    strict->setStrictInput(true);
    strict->open(cut);
    core::Step s;
    try
    {
        while (strict->next(s))
        {
        }
        ADD_FAILURE() << "strict reading of a cut rawlog did not throw";
    }
    catch (const std::exception& e)
    {
        EXPECT_NE(std::string(e.what()).find("cut.rawlog record "), std::string::npos) << e.what();
    }
}
}  // namespace dekf::frontend::test

namespace dekf::frontend::test
{
// Issue 15, item 3: the backend calls a frame's `describe` on its own thread while the
// frontend's read-ahead thread reads and detects the next frames with the same SURF object.
// The descriptors are those of a run without read-ahead, and a frame's own observations'
// descriptors are found again at their keypoints. scripts/tsan.sh runs this under
// ThreadSanitizer.
TEST(RgbdFrontendSim, DescribeOnAnotherThreadWhileTheNextFramesAreRead)
{
    const std::string dir = freshDir("describe_threads");
    const std::string rawlog = simulate(dir);
    auto describeAll = [&](bool prefetch)
    {
        auto fe =
            makeFrontend(frontendConfig({"frontend.threads=1", std::string("frontend.prefetch=") +
                                                                   (prefetch ? "true" : "false")}));
        fe->open(rawlog);
        std::vector<std::vector<std::vector<float>>> out;
        core::Step s;
        size_t self_matches = 0, points = 0;
        while (fe->next(s))
        {
            if (!s.rgbd || !s.rgbd->describe) continue;
            std::vector<core::RgbdFrame::ImagePoint> pts;
            for (const auto& o : s.observations)
                if (std::isfinite(o.u_px) && !o.descriptor.empty())
                    pts.push_back({o.u_px, o.v_px, o.size_px});
            // On a thread of its own, as the backend's appearance test; the frontend's
            // read-ahead goes on meanwhile.
            std::vector<std::vector<float>> d;
            std::thread t([&] { d = s.rgbd->describe(pts); });
            t.join();
            size_t k = 0;
            for (const auto& o : s.observations)
                if (std::isfinite(o.u_px) && !o.descriptor.empty())
                {
                    if (d[k].size() == o.descriptor.size())
                    {
                        double dist2 = 0;
                        for (size_t j = 0; j < o.descriptor.size(); ++j)
                            dist2 += (d[k][j] - o.descriptor[j]) * (d[k][j] - o.descriptor[j]);
                        self_matches += std::sqrt(dist2) < 0.05 ? 1 : 0;
                    }
                    ++points;
                    ++k;
                }
            out.push_back(std::move(d));
        }
        EXPECT_GT(points, 1000u);
        // Re-described at the keypoint's rounded size and angle: nearly always the same vector.
        EXPECT_GT(static_cast<double>(self_matches), 0.9 * static_cast<double>(points));
        return out;
    };
    const auto with = describeAll(true);
    const auto without = describeAll(false);
    ASSERT_EQ(with.size(), without.size());
    ASSERT_GT(with.size(), 80u);
    EXPECT_TRUE(with == without) << "descriptors differ with the read-ahead thread";
}
}  // namespace dekf::frontend::test
