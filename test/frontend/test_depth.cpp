/// \file test_depth.cpp
/// Issue 3, depth side (method.md section 5): registration of the depth image into the
/// intensity camera, robust depth, back-projection with covariance, distinct-feature selection.
/// Synthetic observations with known answers, and MRPT's real tests_rgbd.rawlog.

#include <dekf/frontend/features/Depth.h>
#include <dekf/frontend/features/Surf.h>

#include <gtest/gtest.h>
#include <mrpt/io/CFileGZInputStream.h>
#include <mrpt/maps/CSimplePointsMap.h>
#include <mrpt/serialization/CArchive.h>

#include <opencv2/imgproc.hpp>

#include <cmath>
#include <filesystem>
#include <functional>

namespace dekf::frontend
{
namespace
{
using mrpt::obs::CObservation3DRangeScan;
using mrpt::poses::CPose3D;

constexpr double kDeg = M_PI / 180.0;

/// A 640x480 Kinect-like observation whose depth pixel (r, c) is depth_of(r, c) metres.
CObservation3DRangeScan syntheticObs(const std::function<double(int, int)>& depth_of,
                                     const CPose3D& rel_intensity_wrt_depth)
{
    CObservation3DRangeScan obs;
    obs.hasRangeImage = true;
    obs.range_is_depth = true;
    obs.rangeUnits = 0.001f;
    obs.rangeImage.setSize(480, 640);
    for (int r = 0; r < 480; ++r)
        for (int c = 0; c < 640; ++c)
            obs.rangeImage(r, c) = static_cast<uint16_t>(std::lround(depth_of(r, c) * 1000.0));
    for (auto* cam : {&obs.cameraParams, &obs.cameraParamsIntensity})
    {
        cam->ncols = 640;
        cam->nrows = 480;
        cam->setIntrinsicParamsFromValues(525.0, 525.0, 319.5, 239.5);
    }
    obs.relativePoseIntensityWRTDepth = rel_intensity_wrt_depth;
    obs.sensorPose = CPose3D(1.0, 2.0, 0.5, 30 * kDeg, 0, 0);
    return obs;
}

const CPose3D kCoincident(0, 0, 0, -90 * kDeg, 0, -90 * kDeg);

DepthParams noSmoothing()
{
    DepthParams p;
    p.smoothing = "none";
    return p;
}
}  // namespace

TEST(FeatureDepth, BackProjectionOfAPlaneHasTheKnownAnswer)
{
    const auto obs = syntheticObs([](int, int) { return 1.5; }, kCoincident);
    const cv::Mat depth = depthInIntensityFrame(obs, noSmoothing());
    const CameraModel cam = CameraModel::intensityCamera(obs);
    for (const cv::Point2f px :
         {cv::Point2f(319.5f, 239.5f), cv::Point2f(100.f, 400.f), cv::Point2f(600.25f, 20.75f)})
    {
        const auto d = robustDepth(depth, px, noSmoothing());
        ASSERT_TRUE(d.has_value()) << px;
        EXPECT_NEAR(*d, 1.5, 1e-6);
        const FeaturePoint f = backProject(px, *d, cam, noSmoothing());
        // Depth frame (X forward, Y left, Z up) by hand, then the sensor pose (yaw 30 deg).
        const double X = 1.5, Y = -(px.x - 319.5) * 1.5 / 525.0, Z = -(px.y - 239.5) * 1.5 / 525.0;
        const double c = std::cos(30 * kDeg), s = std::sin(30 * kDeg);
        // (The depth is stored in mm and read as float: 1e-6 m.)
        EXPECT_NEAR(f.p_robot.x(), 1.0 + c * X - s * Y, 1e-6);
        EXPECT_NEAR(f.p_robot.y(), 2.0 + s * X + c * Y, 1e-6);
        EXPECT_NEAR(f.p_robot.z(), 0.5 + Z, 1e-6);
        // Paper eq. 9: horizontal distance and bearing from the pixel angles.
        const double d_xy = std::hypot(X, Y), theta_h = std::atan2(Y, X);
        EXPECT_NEAR(f.p_robot.x(), 1.0 + d_xy * std::cos(30 * kDeg + theta_h), 1e-6);
        EXPECT_NEAR(f.p_robot.y(), 2.0 + d_xy * std::sin(30 * kDeg + theta_h), 1e-6);
    }
}

TEST(FeatureDepth, RegistrationIntoAnOffsetIntensityCameraStaysOnTheSurface)
{
    // Intensity camera 2.5 cm to the right of the depth camera, slanted surface X = 1 + 0.3 Y.
    const CPose3D rel(0, -0.025, 0, -90 * kDeg, 0, -90 * kDeg);
    const double fx = 525, cx = 319.5;
    auto depth_of = [&](int, int c)
    {
        // X = 1 + 0.3 Y with Y = (cx - c) X / fx  =>  X = 1 / (1 - 0.3 (cx - c) / fx)
        return 1.0 / (1.0 - 0.3 * (cx - c) / fx);
    };
    const auto obs = syntheticObs(depth_of, rel);
    const cv::Mat depth = depthInIntensityFrame(obs, noSmoothing());
    const CameraModel cam = CameraModel::intensityCamera(obs);
    int checked = 0;
    for (int v = 20; v < 460; v += 37)
        for (int u = 40; u < 600; u += 41)
        {
            const auto d = robustDepth(depth, cv::Point2f(u, v), noSmoothing());
            if (!d) continue;
            const FeaturePoint f = backProject(cv::Point2f(u, v), *d, cam, noSmoothing());
            double X = 0, Y = 0, Z = 0;  // into the depth frame
            obs.relativePoseIntensityWRTDepth.composePoint(f.p_camera.x(), f.p_camera.y(),
                                                           f.p_camera.z(), X, Y, Z);
            // Registration rounds to whole pixels and the depth to mm: about 5 mm at 1 m.
            EXPECT_NEAR(X, 1 + 0.3 * Y, 0.006) << u << "," << v;
            ++checked;
        }
    EXPECT_GT(checked, 100);
    // The intensity camera sits to the right: its right edge is not covered by the depth camera.
    EXPECT_FALSE(robustDepth(depth, cv::Point2f(638, 240), noSmoothing()).has_value());
    EXPECT_TRUE(robustDepth(depth, cv::Point2f(2, 240), noSmoothing()).has_value());
}

TEST(FeatureDepth, CovarianceMatchesTheNumericalJacobianAndGrowsWithDepthSquared)
{
    CameraModel cam;
    cam.fx = 520;
    cam.fy = 530;
    cam.cx = 320;
    cam.cy = 240;
    cam.T_robot_camera = CPose3D(0.1, 0, 0.3, 0.2, -0.1, 0.05) + kCoincident;
    const DepthParams p;
    const cv::Point2f px(451.3f, 87.9f);
    const double d = 1.7;
    const FeaturePoint f = backProject(px, d, cam, p);
    // Numerical d p_camera / d(u, v, d), central differences.
    auto eval = [&](double u, double v, double dd)
    {
        return backProject(cv::Point2f(static_cast<float>(u), static_cast<float>(v)), dd, cam, p)
            .p_camera;
    };
    const double hp = 0.01, hd = 1e-4;
    Eigen::Matrix3d J;
    J.col(0) = (eval(px.x + hp, px.y, d) - eval(px.x - hp, px.y, d)) / (2 * hp);
    J.col(1) = (eval(px.x, px.y + hp, d) - eval(px.x, px.y - hp, d)) / (2 * hp);
    J.col(2) = (eval(px.x, px.y, d + hd) - eval(px.x, px.y, d - hd)) / (2 * hd);
    const double sd = p.depth_sigma_coeff_per_m * d * d;
    const Eigen::Vector3d var(p.pixel_sigma_px * p.pixel_sigma_px,
                              p.pixel_sigma_px * p.pixel_sigma_px, sd * sd);
    const Eigen::Matrix3d expected = J * var.asDiagonal() * J.transpose();
    // (Pixels are floats: the central differences carry ~1e-4 relative error.)
    EXPECT_LT((f.cov_camera - expected).norm(), 1e-3 * expected.norm());
    // Rotated into the robot frame: same eigenvalues, symmetric, positive definite.
    EXPECT_LT((f.cov_robot - f.cov_robot.transpose()).norm(), 1e-15);
    EXPECT_NEAR(f.cov_robot.trace(), f.cov_camera.trace(), 1e-12);
    EXPECT_GT(f.cov_robot.determinant(), 0);
    // On the optical axis the depth variance is exactly (k d^2)^2: x16 from 1 m to 2 m.
    const FeaturePoint a = backProject({320, 240}, 1.0, cam, p);
    const FeaturePoint b = backProject({320, 240}, 2.0, cam, p);
    EXPECT_NEAR(b.cov_camera(2, 2) / a.cov_camera(2, 2), 16.0, 1e-9);
}

TEST(FeatureDepth, PixelNoiseGrowsWithTheKeypointSizeBeyondTheFloor)
{
    CameraModel cam;
    cam.fx = cam.fy = 525;
    cam.cx = 319.5;
    cam.cy = 239.5;
    DepthParams p;
    p.pixel_sigma_per_size = 0.04;
    const double d = 2.0;
    // On the optical axis the lateral variance is (sigma_px d / f)^2, the depth variance
    // (k d^2)^2 whatever the keypoint's size.
    const auto lateral = [&](double size) {
        return std::sqrt(backProject({319.5f, 239.5f}, d, cam, p, size).cov_camera(0, 0));
    };
    const double floor_m = p.pixel_sigma_px * d / cam.fx;
    // Below 1 / 0.04 = 25 px the floor of 1 px holds; above, 0.04 of the size.
    EXPECT_NEAR(lateral(0), floor_m, 1e-12);
    EXPECT_NEAR(lateral(20), floor_m, 1e-12);
    EXPECT_NEAR(lateral(50), 2.0 * floor_m, 1e-12);
    EXPECT_NEAR(lateral(100), 4.0 * floor_m, 1e-12);
    const FeaturePoint big = backProject({319.5f, 239.5f}, d, cam, p, 100);
    const FeaturePoint small = backProject({319.5f, 239.5f}, d, cam, p, 10);
    EXPECT_NEAR(big.cov_camera(2, 2), small.cov_camera(2, 2), 1e-15);
    EXPECT_NEAR(big.cov_camera(1, 1) / small.cov_camera(1, 1), 16.0, 1e-9);
    // Off (0): the size does not matter.
    p.pixel_sigma_per_size = 0;
    EXPECT_NEAR(lateral(100), floor_m, 1e-12);
}

TEST(FeatureDepth, RobustDepthRejectsHolesDiscontinuitiesAndOutOfRange)
{
    DepthParams p;
    p.smoothing = "none";
    cv::Mat d(100, 100, CV_32F, cv::Scalar(1.2f));
    d(cv::Rect(50, 0, 50, 100)).setTo(2.0f);  // a step edge at x = 50
    d(cv::Rect(10, 10, 5, 5)).setTo(0.0f);    // a hole
    d(cv::Rect(80, 80, 20, 20)).setTo(3.0f);  // beyond the reliable range
    const cv::Mat g = smoothAndGate(d, p);
    EXPECT_NEAR(*robustDepth(g, {25, 50}, p), 1.2, 1e-6);
    EXPECT_FALSE(robustDepth(g, {12, 12}, p).has_value());   // hole
    EXPECT_FALSE(robustDepth(g, {50, 50}, p).has_value());   // discontinuity
    EXPECT_FALSE(robustDepth(g, {90, 90}, p).has_value());   // 3 m gated out
    EXPECT_FALSE(robustDepth(g, {-20, 50}, p).has_value());  // outside the image
    // The median removes a single spike; bilateral keeps the edge.
    cv::Mat spike(50, 50, CV_32F, cv::Scalar(1.0f));
    spike.at<float>(25, 25) = 2.0f;
    p.smoothing = "median";
    EXPECT_NEAR(smoothAndGate(spike, p).at<float>(25, 25), 1.0f, 1e-6);
    p.smoothing = "bilateral";
    const cv::Mat b = smoothAndGate(d, p);
    EXPECT_NEAR(b.at<float>(50, 45), 1.2f, 0.01);
    EXPECT_NEAR(b.at<float>(50, 55), 2.0f, 0.01);
}

TEST(FeatureDepth, SelectionKeepsDistinctFeaturesAndMatchesLandmarks)
{
    // Four unit descriptors: 0 and 1 near twins, 2 and 3 distinct.
    cv::Mat desc = (cv::Mat_<float>(4, 3) << 1, 0, 0, 0.995f, 0.0998f, 0, 0, 1, 0, 0, 0, 1);
    std::vector<cv::KeyPoint> kps(4, cv::KeyPoint(10, 10, 20, 0, 500));
    kps[3].response = 100;  // below min_response
    SelectionParams p;
    p.min_response = 200;
    std::vector<int> lm;
    EXPECT_EQ(selectDistinct(kps, desc, cv::NORM_L2, cv::Mat(), p, &lm), (std::vector<int>{2}));
    // Against landmarks: an exact copy of landmark 1 is its re-observation; far ones are new;
    // a descriptor between two close landmarks is ambiguous and dropped.
    p.min_response = 0;
    p.frame_ratio = 0.0;  // off, to test the landmark side alone
    cv::Mat landmarks = (cv::Mat_<float>(3, 3) << 0, 0, 1, 0, 0.7071f, 0.7071f, 0.995f, 0.0998f, 0);
    const cv::Mat query = (cv::Mat_<float>(3, 3) << 0, 0.7071f, 0.7071f, -1, 0, 0, 1, 0, 0);
    std::vector<cv::KeyPoint> q(3, cv::KeyPoint(10, 10, 20, 0, 500));
    const auto kept = selectDistinct(q, query, cv::NORM_L2, landmarks, p, &lm);
    ASSERT_EQ(kept.size(), 3u);
    EXPECT_EQ(lm, (std::vector<int>{1, -1, 2}));
    cv::Mat((cv::Mat_<float>(1, 3) << 0.995f, -0.0998f, 0)).copyTo(landmarks.row(1));
    const auto kept2 = selectDistinct(q, query, cv::NORM_L2, landmarks, p, &lm);
    EXPECT_EQ(kept2, (std::vector<int>{0, 1}));  // query 2 is between landmarks 1 and 2
}

TEST(FeatureDepth, RealKinectFrameFromMrptBackProjectsOntoMrptsOwnPointCloud)
{
    const std::string path = std::string(DEKF_SHARED_DATA_DIR) + "/mrpt/tests_rgbd.rawlog";
    if (!std::filesystem::exists(path)) GTEST_SKIP() << path << " is absent";
    mrpt::io::CFileGZInputStream f(path);
    auto arch = mrpt::serialization::archiveFrom(f);
    CObservation3DRangeScan::Ptr obs;
    for (int i = 0; i < 10 && !obs; ++i)
    {
        mrpt::serialization::CSerializable::Ptr o;
        arch >> o;
        obs = std::dynamic_pointer_cast<CObservation3DRangeScan>(o);
    }
    ASSERT_TRUE(obs) << "no CObservation3DRangeScan in " << path;
    obs->load();
    ASSERT_TRUE(obs->hasRangeImage);
    ASSERT_TRUE(obs->hasIntensityImage);

    const cv::Mat img = obs->intensityImage.asCvMat<cv::Mat>(mrpt::img::DEEP_COPY);
    SurfParams sp;
    sp.hessian_threshold = 300;
    std::vector<cv::KeyPoint> kps;
    cv::Mat desc;
    Surf::create(sp)->detectAndCompute(img, cv::noArray(), kps, desc);
    ASSERT_GT(kps.size(), 50u);

    DepthParams dp;  // defaults: median smoothing, 0.5..2.5 m
    SelectionParams sel;
    const auto points = extractFeaturePoints(*obs, kps, desc, cv::NORM_L2, cv::Mat(), dp, sel);
    ASSERT_GT(points.size(), 10u);

    // MRPT's own unprojection (vehicle frame) as the independent reference.
    mrpt::maps::CSimplePointsMap cloud;
    mrpt::obs::T3DPointsProjectionParams pp;
    pp.takeIntoAccountSensorPoseOnRobot = true;
    obs->unprojectInto(cloud, pp);
    ASSERT_GT(cloud.size(), 1000u);
    const CameraModel cam = CameraModel::intensityCamera(*obs);
    ASSERT_TRUE(cam.hasDistortion());
    auto nearest = [&](const Eigen::Vector3d& p)
    {
        float best = 1e9f;
        for (size_t i = 0; i < cloud.size(); ++i)
        {
            float x, y, z;
            cloud.getPoint(i, x, y, z);
            best = std::min(best, (Eigen::Vector3f(x, y, z) - p.cast<float>()).norm());
        }
        return best;
    };
    int mirrored_close = 0;
    for (const auto& fp : points)
    {
        EXPECT_GE(fp.depth_m, dp.min_depth_m);
        EXPECT_LE(fp.depth_m, dp.max_depth_m);
        // Reprojection through the lens model (this frame has distortion; issue 11: the ray is
        // undistorted) gives the keypoint back: Brown-Conrady with k1, k2, p1, p2, k3.
        const double x = fp.p_camera.x() / fp.p_camera.z(), y = fp.p_camera.y() / fp.p_camera.z();
        const auto& k = cam.dist;
        const double r2 = x * x + y * y;
        const double radial = 1 + k[0] * r2 + k[1] * r2 * r2 + k[4] * r2 * r2 * r2;
        const double xd = x * radial + 2 * k[2] * x * y + k[3] * (r2 + 2 * x * x);
        const double yd = y * radial + k[2] * (r2 + 2 * y * y) + 2 * k[3] * x * y;
        EXPECT_NEAR(cam.fx * xd + cam.cx, fp.keypoint.pt.x, 1e-4);
        EXPECT_NEAR(cam.fy * yd + cam.cy, fp.keypoint.pt.y, 1e-4);
        // Nearest MRPT point: within a few mm per metre (window median, pixel rounding).
        const float best = nearest(fp.p_robot);
        // Negative control: the point mirrored left-right in the camera does not fit.
        Eigen::Vector3d m = fp.p_camera;
        m.x() = -m.x();
        double gx, gy, gz;
        cam.T_robot_camera.composePoint(m.x(), m.y(), m.z(), gx, gy, gz);
        if (std::abs(m.x()) > 0.1 && nearest({gx, gy, gz}) < 0.02 * fp.depth_m) ++mirrored_close;
        EXPECT_LT(best, 0.02 * fp.depth_m) << "feature at " << fp.keypoint.pt;
    }
    EXPECT_LT(mirrored_close, static_cast<int>(points.size()) / 2);
    RecordProperty("feature_points", static_cast<int>(points.size()));
    RecordProperty("mirrored_close", mirrored_close);
}

// Issue 11: the lens model of TUM fr1 (published k1, k2, p1, p2, k3) is inverted to well under
// a pixel over the whole VGA image, corners included; zero distortion is the pinhole formula.
TEST(FeatureDepth, UndistortionInvertsTheFr1LensModel)
{
    CameraModel cam;
    cam.fx = 517.3;
    cam.fy = 516.5;
    cam.cx = 318.6;
    cam.cy = 255.3;
    cam.dist = {0.2624, -0.9531, -0.0054, 0.0026, 1.1633};
    ASSERT_TRUE(cam.hasDistortion());
    const auto& k = cam.dist;
    double worst_px = 0, largest_shift_px = 0;
    for (double u = 0; u <= 639; u += 639.0 / 8)
        for (double v = 0; v <= 479; v += 479.0 / 8)
        {
            const Eigen::Vector2d n = cam.undistortedNormalised(u, v);
            const double x = n.x(), y = n.y(), r2 = x * x + y * y;
            const double radial = 1 + k[0] * r2 + k[1] * r2 * r2 + k[4] * r2 * r2 * r2;
            const double xd = x * radial + 2 * k[2] * x * y + k[3] * (r2 + 2 * x * x);
            const double yd = y * radial + k[2] * (r2 + 2 * y * y) + 2 * k[3] * x * y;
            worst_px =
                std::max(worst_px, std::hypot(cam.fx * xd + cam.cx - u, cam.fy * yd + cam.cy - v));
            largest_shift_px = std::max(
                largest_shift_px, std::hypot(cam.fx * x + cam.cx - u, cam.fy * y + cam.cy - v));
        }
    EXPECT_LT(worst_px, 1e-6);
    EXPECT_GT(largest_shift_px, 5.0);  // the lens moves the corners by pixels: not a no-op

    DepthParams dp;
    const FeaturePoint f = backProject(cv::Point2f(600.5f, 20.25f), 1.5, cam, dp);
    const Eigen::Vector2d n = cam.undistortedNormalised(600.5, 20.25);
    EXPECT_DOUBLE_EQ(f.p_camera.z(), 1.5);  // the depth is the measured one
    EXPECT_DOUBLE_EQ(f.p_camera.x(), n.x() * 1.5);
    EXPECT_DOUBLE_EQ(f.p_camera.y(), n.y() * 1.5);

    cam.dist = {};
    ASSERT_FALSE(cam.hasDistortion());
    const FeaturePoint g = backProject(cv::Point2f(600.5f, 20.25f), 1.5, cam, dp);
    EXPECT_EQ(g.p_camera.x(), (600.5 - cam.cx) / cam.fx * 1.5);
    EXPECT_EQ(g.p_camera.y(), (20.25 - cam.cy) / cam.fy * 1.5);
}

}  // namespace dekf::frontend
