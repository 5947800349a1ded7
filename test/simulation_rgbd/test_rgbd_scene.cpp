/// Issue 4: the scene, the camera model and the odometry against their own truth.
#include "RgbdTestUtil.h"

#include <gtest/gtest.h>
#include <opencv2/features2d.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>

using namespace dekf;
using namespace dekf::sim;
using dekf::sim::test::configPath;
using dekf::sim::test::testConfig;

TEST(RgbdScene, RayHitsTheExpectedWallAndObject)
{
    RoomParams room;  // 6 x 5 x 2.6
    ObjectParams box;
    box.name = "b";
    box.size_m = {1.0, 1.0, 1.0};
    box.pose = {4.0, 2.5, 0};
    RgbdScene scene(room, {box});
    SurfaceHit hit;
    // Towards +x at 2 m height: over the box (1 m tall), onto wall x = 6.
    ASSERT_TRUE(scene.castRay({1, 2.5, 2.0}, {1, 0, 0}, hit));
    EXPECT_EQ(hit.label, label::kWallX1);
    EXPECT_NEAR(hit.t, 5.0, 1e-4);
    // At 0.5 m height the box's face x = 3.5 is in the way.
    ASSERT_TRUE(scene.castRay({1, 2.5, 0.5}, {2, 0, 0}, hit));
    EXPECT_EQ(hit.label, RgbdScene::objectLabel(0));
    EXPECT_NEAR(hit.t, 1.25, 1e-4);  // dir has length 2
    EXPECT_NEAR(hit.cos_incidence, 1.0, 1e-5);
    // Down onto the floor, then up to the ceiling.
    ASSERT_TRUE(scene.castRay({1, 1, 1}, {0, 0, -1}, hit));
    EXPECT_EQ(hit.label, label::kFloor);
    EXPECT_NEAR(hit.t, 1.0, 1e-5);
    ASSERT_TRUE(scene.castRay({1, 1, 1}, {0.1, 0, 1}, hit));
    EXPECT_EQ(hit.label, label::kCeiling);
    // A removed object is not hit.
    auto p = scene.objectPose(0);
    p.present = false;
    scene.setObjectPose(0, p);
    ASSERT_TRUE(scene.castRay({1, 2.5, 0.5}, {1, 0, 0}, hit));
    EXPECT_EQ(hit.label, label::kWallX1);
}

TEST(RgbdScene, CameraMountFollowsMrptConventions)
{
    CameraParams cam;
    cam.x_m = 0.1;
    cam.height_m = 0.8;
    cam.tilt_down_deg = 10;
    // Robot at (1, 2) facing +y: the optical axis points +y and down by 10 degrees.
    const auto T = cameraPoseInWorld(cam, 1, 2, M_PI / 2, 0.0);
    const Eigen::Vector3d z = T.rotation().col(2), x = T.rotation().col(0);
    EXPECT_NEAR(z.x(), 0, 1e-12);
    EXPECT_NEAR(z.y(), std::cos(10 * M_PI / 180), 1e-12);
    EXPECT_NEAR(z.z(), -std::sin(10 * M_PI / 180), 1e-12);
    EXPECT_NEAR(x.x(), 1, 1e-12);  // image right = world +x when facing +y
    EXPECT_NEAR(T.translation().x(), 1, 1e-12);
    EXPECT_NEAR(T.translation().y(), 2.1, 1e-12);
    EXPECT_NEAR(T.translation().z(), 0.8, 1e-12);
}

TEST(RgbdScene, DepthFollowsTheNoiseModel)
{
    // A wall 3 m ahead seen head-on: the depth spread matches sigma = k z^2 and the mean is
    // unbiased; outside [min, max] depth is missing.
    RoomParams room;
    RgbdScene scene(room, {});
    CameraParams cam;
    cam.width_px = 160;
    cam.height_px = 120;
    cam.fx_px = cam.fy_px = 131.25;
    cam.cx_px = 79.5;
    cam.cy_px = 59.5;
    cam.tilt_down_deg = 0;
    cam.height_m = 1.3;
    cam.disparity_step_px = 0;
    cam.depth_noise_coeff_per_m = 0.003;
    RenderBuffers buf;
    scene.render(pinholeFrom(cam), cameraPoseInWorld(cam, 2.9, 2.5, 0, 0.0), buf, 2, false);
    SensorFrame f;
    applySensorModel(cam, buf, 7, 0, f);
    double sum = 0, sum2 = 0;
    size_t n = 0;
    for (int v = 40; v < 80; ++v)
        for (int u = 60; u < 100; ++u)
        {
            const size_t i = static_cast<size_t>(v) * 160 + static_cast<size_t>(u);
            ASSERT_EQ(buf.labels[i], label::kWallX1);
            ASSERT_GT(f.depth_mm[i], 0);
            const double e = f.depth_mm[i] * 1e-3 - buf.depth[i];
            sum += e;
            sum2 += e * e;
            ++n;
        }
    const double sigma = 0.003 * 9;
    EXPECT_NEAR(sum / n, 0, 4 * sigma / std::sqrt(n));
    EXPECT_NEAR(std::sqrt(sum2 / n), sigma, 0.1 * sigma);
    cam.max_depth_m = 2.5;
    applySensorModel(cam, buf, 7, 0, f);
    EXPECT_EQ(f.depth_mm[60 * 160 + 80], 0);
}

TEST(RgbdScene, GrazingSurfacesHaveNoDepth)
{
    RoomParams room;
    RgbdScene scene(room, {});
    CameraParams cam;
    cam.width_px = 160;
    cam.height_px = 120;
    cam.fx_px = cam.fy_px = 131.25;
    cam.cx_px = 79.5;
    cam.cy_px = 59.5;
    cam.max_incidence_deg = 75;
    RenderBuffers buf;
    scene.render(pinholeFrom(cam), cameraPoseInWorld(cam, 1, 2.5, 0.3, 0.0), buf, 1, false);
    SensorFrame f;
    applySensorModel(cam, buf, 1, 0, f);
    size_t grazing = 0;
    for (size_t i = 0; i < f.depth_mm.size(); ++i)
    {
        const bool graze = buf.cos_incidence[i] < std::cos(75 * M_PI / 180);
        grazing += graze;
        if (graze)
        {
            EXPECT_EQ(f.depth_mm[i], 0) << "pixel " << i;
        }
    }
    EXPECT_GT(grazing, 10u);  // the view contains grazing pixels, so the check bites
}

TEST(RgbdScene, NoiseIsIndependentOfThreadsAndSeeded)
{
    const auto sc = RgbdScenario::load(testConfig());
    RgbdScene scene(sc.room, sc.objects);
    const auto T = cameraPoseInWorld(sc.camera, 1.5, 1.2, 0.3, 0.0);
    RenderBuffers a, b;
    scene.render(pinholeFrom(sc.camera), T, a, 1, false);
    scene.render(pinholeFrom(sc.camera), T, b, 3, false);
    EXPECT_EQ(a.depth, b.depth);
    EXPECT_EQ(a.bgr, b.bgr);
    SensorFrame fa, fb, fc;
    applySensorModel(sc.camera, a, 5, 3, fa);
    applySensorModel(sc.camera, b, 5, 3, fb);
    applySensorModel(sc.camera, b, 6, 3, fc);
    EXPECT_EQ(fa.bgr, fb.bgr);
    EXPECT_EQ(fa.depth_mm, fb.depth_mm);
    EXPECT_NE(fa.bgr, fc.bgr);
}

TEST(RgbdScene, TexturesGiveAtLeast200KeypointsPerVgaFrame)
{
    // Frames spread over the demo path (VGA): ORB and SIFT keypoint counts.
    RgbdSimulator sim(RgbdScenario::load(core::Config::fromFile(configPath("rgbd_room.ini"))), 1);
    const auto& cam = sim.scenario().camera;
    ASSERT_EQ(cam.width_px, 640);
    auto orb = cv::ORB::create(3000);
    auto sift = cv::SIFT::create();
    RenderBuffers buf;
    SensorFrame f;
    const size_t n = sim.path().frames.size(), samples = 12;
    std::vector<size_t> orb_counts, sift_counts;
    for (size_t s = 0; s < samples; ++s)
    {
        const size_t k = (s * n) / samples + n / (2 * samples);
        sim.renderFrame(k, buf);
        applySensorModel(cam, buf, 1, k, f);
        const cv::Mat bgr(f.height, f.width, CV_8UC3, f.bgr.data());
        cv::Mat grey;
        cv::cvtColor(bgr, grey, cv::COLOR_BGR2GRAY);
        std::vector<cv::KeyPoint> kp_orb, kp_sift;
        orb->detect(grey, kp_orb);
        sift->detect(grey, kp_sift);
        orb_counts.push_back(kp_orb.size());
        sift_counts.push_back(kp_sift.size());
        RecordProperty("frame_" + std::to_string(k) + "_orb", static_cast<int>(kp_orb.size()));
        RecordProperty("frame_" + std::to_string(k) + "_sift", static_cast<int>(kp_sift.size()));
    }
    for (size_t s = 0; s < samples; ++s)
    {
        EXPECT_GE(orb_counts[s], 200u) << "sample " << s;
        EXPECT_GE(sift_counts[s], 200u) << "sample " << s;
    }
    std::printf("ORB keypoints per frame: min %zu max %zu; SIFT: min %zu max %zu\n",
                *std::min_element(orb_counts.begin(), orb_counts.end()),
                *std::max_element(orb_counts.begin(), orb_counts.end()),
                *std::min_element(sift_counts.begin(), sift_counts.end()),
                *std::max_element(sift_counts.begin(), sift_counts.end()));
}

TEST(RgbdOdometry, NoiselessTicksIntegrateToTheTruePath)
{
    OdometryParams odo;  // no errors
    RobotParams robot;
    robot.waypoints = {1, 1, 4, 1, 4, 3, 1, 3};
    std::mt19937_64 rng(3);
    const auto path = simulateRobotPath(robot, odo, 10, rng);
    ASSERT_GT(path.frames.size(), 100u);
    // Integrate the frame-to-frame tick increments with eq. 8, as a frontend would.
    double x = path.frames[0].x, y = path.frames[0].y, th = path.frames[0].theta;
    double max_err = 0, max_err_odo = 0, max_dth = 0;
    for (size_t k = 1; k < path.frames.size(); ++k)
    {
        const auto& a = path.frames[k - 1];
        const auto& b = path.frames[k];
        integrateWheelTravel((b.ticks_left - a.ticks_left) / odo.ticks_per_m,
                             (b.ticks_right - a.ticks_right) / odo.ticks_per_m, odo.wheel_base_m, x,
                             y, th);
        max_err = std::max(max_err, std::hypot(x - b.x, y - b.y));
        max_dth = std::max(max_dth, std::abs(std::remainder(th - b.theta, 2 * M_PI)));
        max_err_odo = std::max(max_err_odo, std::hypot(b.odo_x - b.x, b.odo_y - b.y));
    }
    EXPECT_LT(max_err, 0.01);
    EXPECT_LT(max_dth, 0.2 * M_PI / 180);
    EXPECT_LT(max_err_odo, 0.002);
    EXPECT_EQ(path.lap_end_s.size(), 2u);
    // The path closes: the robot is back at the first waypoint.
    EXPECT_LT(std::hypot(path.frames.back().x - 1, path.frames.back().y - 1),
              robot.waypoint_radius_m + 0.05);
}

TEST(RgbdOdometry, BiasMakesTheOdometryDrift)
{
    OdometryParams odo;
    odo.left_scale_error = 0.02;
    RobotParams robot;
    robot.waypoints = {1, 1, 4, 1, 4, 3, 1, 3};
    std::mt19937_64 rng(3);
    const auto path = simulateRobotPath(robot, odo, 10, rng);
    const auto& e = path.frames.back();
    EXPECT_GT(std::hypot(e.odo_x - e.x, e.odo_y - e.y), 0.1);
}

TEST(RgbdScene, DepthDiscontinuitiesHaveNoDepth)
{
    // A box 1.5 m in front of a wall 4 m away: along the box's silhouette the depth jumps, and
    // those pixels lose their depth; with the edge test off they keep it (control).
    RoomParams room;
    ObjectParams box;
    box.name = "b";
    box.size_m = {0.4, 0.4, 2.0};
    box.pose = {2.5, 2.5, 0};
    RgbdScene scene(room, {box});
    CameraParams cam;
    cam.width_px = 160;
    cam.height_px = 120;
    cam.fx_px = cam.fy_px = 131.25;
    cam.cx_px = 79.5;
    cam.cy_px = 59.5;
    cam.tilt_down_deg = 0;
    cam.height_m = 1.0;
    RenderBuffers buf;
    scene.render(pinholeFrom(cam), cameraPoseInWorld(cam, 1.0, 2.5, 0, 0.0), buf, 1, false);
    SensorFrame on, off;
    applySensorModel(cam, buf, 1, 0, on);
    cam.depth_edge_ratio = 0;
    applySensorModel(cam, buf, 1, 0, off);
    size_t edge = 0, kept_off = 0;
    const int v = 60;
    for (int u = 1; u + 1 < 160; ++u)
    {
        const size_t i = static_cast<size_t>(v) * 160 + static_cast<size_t>(u);
        const bool a = buf.labels[i] == RgbdScene::objectLabel(0);
        const bool b = buf.labels[i + 1] == RgbdScene::objectLabel(0);
        if (a == b) continue;  // the box's silhouette lies between u and u + 1
        ++edge;
        EXPECT_EQ(on.depth_mm[i], 0);
        EXPECT_EQ(on.depth_mm[i + 1], 0);
        kept_off += off.depth_mm[i] > 0 && off.depth_mm[i + 1] > 0;
    }
    EXPECT_EQ(edge, 2u);  // left and right side of the box
    EXPECT_EQ(kept_off, 2u);
}
