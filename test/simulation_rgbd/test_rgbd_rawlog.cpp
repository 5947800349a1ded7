/// Issue 4: the written rawlog and ground truth, checked against the scene's own truth and read
/// back with MRPT (CRawlog, rawlog-edit).
#include "RgbdTestUtil.h"

#include <dekf/core/Trajectory.h>
#include <dekf/simulation/rgbd/RgbdGroundTruth.h>
#include <gtest/gtest.h>
#include <mrpt/img/CImage.h>
#include <mrpt/maps/CSimplePointsMap.h>
#include <mrpt/obs/CObservation3DRangeScan.h>
#include <mrpt/obs/CObservationOdometry.h>
#include <mrpt/obs/CRawlog.h>
#include <mrpt/poses/CPose3D.h>
#include <opencv2/imgcodecs.hpp>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <map>

using namespace dekf;
using namespace dekf::sim;
using dekf::sim::test::fileBytes;
using dekf::sim::test::freshDir;
using dekf::sim::test::readCsv;
using dekf::sim::test::runSim;
using dekf::sim::test::testConfig;
namespace fs = std::filesystem;

namespace
{
const std::vector<std::string> kNoiseless = {
    "camera.depth_noise_coeff_per_m=0", "camera.disparity_step_px=0",
    "camera.color_noise_sigma=0",       "odometry.left_scale_error=0",
    "odometry.right_scale_error=0",     "odometry.slip_sigma_per_sqrt_m=0",
    "output.image_storage=external"};
constexpr uint64_t kSeed = 3;

struct Loaded
{
    std::vector<mrpt::obs::CObservationOdometry::Ptr> odo;
    std::vector<mrpt::obs::CObservation3DRangeScan::Ptr> scans;
};

Loaded loadRawlog(const std::string& path)
{
    mrpt::obs::CRawlog log;
    EXPECT_TRUE(log.loadFromRawLogFile(path)) << path;
    Loaded out;
    for (size_t i = 0; i < log.size(); ++i)
    {
        EXPECT_EQ(log.getType(i), mrpt::obs::CRawlog::etObservation);
        auto obs = log.getAsObservation(i);
        if (auto o = std::dynamic_pointer_cast<mrpt::obs::CObservationOdometry>(obs))
            out.odo.push_back(o);
        else if (auto s = std::dynamic_pointer_cast<mrpt::obs::CObservation3DRangeScan>(obs))
            out.scans.push_back(s);
        else
            ADD_FAILURE() << "unexpected observation class at " << i;
    }
    return out;
}

cv::Mat readLabels(const std::string& stem, size_t k)
{
    char name[32];
    std::snprintf(name, sizeof(name), "%06zu.png", k);
    return cv::imread(stem + "_gt_labels/" + name, cv::IMREAD_UNCHANGED);
}

/// World point of pixel (r, c) by MRPT's documented formula (range_is_depth: x = depth,
/// y = (cx - c) d / fx, z = (cy - r) d / fy in the depth frame), then sensorPose and robot pose.
Eigen::Vector3d backProject(const mrpt::obs::CObservation3DRangeScan& obs,
                            const mrpt::poses::CPose3D& robot, int r, int c)
{
    const double d = obs.rangeImage(r, c) * obs.rangeUnits;
    const auto& K = obs.cameraParams;
    const double x = d, y = (K.cx() - c) * d / K.fx(), z = (K.cy() - r) * d / K.fy();
    double gx = 0, gy = 0, gz = 0;
    (robot + obs.sensorPose).composePoint(x, y, z, gx, gy, gz);
    return {gx, gy, gz};
}

mrpt::poses::CPose3D robotPose(const core::StampedPose& p)
{
    return mrpt::poses::CPose3D(p.p.x(), p.p.y(), p.p.z(), p.yaw(), 0, 0);
}
}  // namespace

namespace
{
/// Output of one simulator run, reused by the test processes that ctest starts (one per test):
/// the folder is named after a hash of the config, the overrides, the seed and the library
/// file's time and size, and is published by an atomic rename once complete.
std::string cachedRun(const std::string& tag, const std::vector<std::string>& overrides,
                      uint64_t seed)
{
    std::string key =
        fileBytes(dekf::sim::test::configPath("rgbd_test.ini")) + tag + std::to_string(seed);
    for (const auto& o : overrides) key += "|" + o;
    const fs::path lib = fs::path(DEKF_LIB_DIR) / "libdekf_simulation_rgbd.so";
    std::error_code ec;
    const bool cacheable = fs::exists(lib, ec);
    if (cacheable)
        key += std::to_string(fs::last_write_time(lib, ec).time_since_epoch().count()) + "/" +
               std::to_string(fs::file_size(lib, ec));
    uint64_t h = 1469598103934665603ULL;
    for (unsigned char c : key) h = (h ^ c) * 1099511628211ULL;
    const fs::path final_dir =
        fs::temp_directory_path() / ("dekf_rgbd_" + tag + "_" + std::to_string(h));
    if (cacheable && fs::exists(final_dir / "complete")) return final_dir.string();
    const std::string tmp = freshDir("rgbd_" + tag);
    runSim(testConfig(overrides), tmp + "/test.rawlog", seed);
    std::ofstream(tmp + "/complete") << "ok\n";
    if (!cacheable) return tmp;
    // Drop the outputs of older library builds, then publish this one.
    const std::string prefix = "dekf_rgbd_" + tag + "_";
    for (const auto& e : fs::directory_iterator(fs::temp_directory_path(), ec))
        if (e.path().filename().string().rfind(prefix, 0) == 0 && e.path() != final_dir)
            fs::remove_all(e.path(), ec);
    fs::rename(tmp, final_dir, ec);
    if (ec) fs::remove_all(tmp, ec);  // another process published it first
    return final_dir.string();
}
}  // namespace

class RgbdRawlog : public ::testing::Test
{
   protected:
    static void SetUpTestSuite()
    {
        dir_a_ = cachedRun("a", {}, kSeed);
        dir_b_ = cachedRun("b", {}, kSeed);
        dir_c_ = cachedRun("clean", kNoiseless, kSeed);
    }
    static std::string stemA() { return dir_a_ + "/test"; }
    static std::string stemC() { return dir_c_ + "/test"; }
    static std::string dir_a_, dir_b_, dir_c_;
};
std::string RgbdRawlog::dir_a_, RgbdRawlog::dir_b_, RgbdRawlog::dir_c_;

TEST_F(RgbdRawlog, LoadsWithCRawlogInTimeOrderWithMatchingTruth)
{
    const auto L = loadRawlog(stemA() + ".rawlog");
    const auto gt = core::readTum(stemA() + ".gt.tum");
    const auto gt_cam = core::readTum(stemA() + ".gt_camera.tum");
    ASSERT_GT(gt.size(), 100u);
    ASSERT_EQ(L.odo.size(), gt.size());
    ASSERT_EQ(L.scans.size(), gt.size());
    ASSERT_EQ(gt_cam.size(), gt.size());
    ASSERT_EQ(readCsv(stemA() + ".gt_frames.csv").size(), gt.size());
    for (size_t k = 0; k < gt.size(); ++k)
    {
        const double t_odo = mrpt::Clock::toDouble(L.odo[k]->timestamp);
        const double t_scan = mrpt::Clock::toDouble(L.scans[k]->timestamp);
        EXPECT_NEAR(t_odo, gt[k].t, 1e-6);
        EXPECT_NEAR(t_scan, gt[k].t, 1e-6);
        EXPECT_NEAR(gt_cam[k].t, gt[k].t, 1e-9);
        if (k > 0)
        {
            EXPECT_GT(gt[k].t, gt[k - 1].t);
        }
    }
    const auto& s = *L.scans.front();
    EXPECT_TRUE(s.hasRangeImage);
    EXPECT_TRUE(s.range_is_depth);
    EXPECT_FLOAT_EQ(s.rangeUnits, 0.001f);
    EXPECT_EQ(s.rangeImage.cols(), 320);
    EXPECT_EQ(s.rangeImage.rows(), 240);
    EXPECT_TRUE(s.hasIntensityImage);
    EXPECT_TRUE(s.intensityImage.isColor());
    EXPECT_EQ(s.intensityImage.getWidth(), 320u);
    EXPECT_EQ(s.cameraParams.ncols, 320u);
    EXPECT_EQ(s.cameraParamsIntensity.fx(), s.cameraParams.fx());
    EXPECT_TRUE(s.relativePoseIntensityWRTDepth.asTPose() ==
                mrpt::poses::CPose3D(0, 0, 0, -M_PI / 2, 0, -M_PI / 2).asTPose());
    EXPECT_TRUE(L.odo.front()->hasEncodersInfo);
    EXPECT_TRUE(L.odo.front()->hasVelocities);
    // The camera TUM pose equals robot pose + sensorPose + the depth-to-optical rotation.
    const size_t k = gt.size() / 2;
    const auto T = (robotPose(gt[k]) + s.sensorPose + s.relativePoseIntensityWRTDepth);
    EXPECT_NEAR(T.x(), gt_cam[k].p.x(), 1e-5);
    EXPECT_NEAR(T.y(), gt_cam[k].p.y(), 1e-5);
    EXPECT_NEAR(T.z(), gt_cam[k].p.z(), 1e-5);
    const Eigen::Matrix3d R = T.getRotationMatrix().asEigen();
    EXPECT_LT((R - gt_cam[k].q.toRotationMatrix()).norm(), 1e-5);
}

TEST_F(RgbdRawlog, RawlogEditReadsIt)
{
    for (const std::string& stem : {stemA(), stemC()})
    {
        const std::string out = stem + ".info.txt";
        const std::string cmd =
            "rawlog-edit --info -i '" + stem + ".rawlog' < /dev/null > '" + out + "' 2>&1";
        const int rc = std::system(cmd.c_str());
        const std::string text = fileBytes(out);
        if (rc != 0 && text.find("not found") != std::string::npos)
            GTEST_SKIP() << "rawlog-edit not installed";
        EXPECT_EQ(rc, 0) << text;
        // "Sensor (Label/Occurs/Rate/Durat.) :  RGBD /    208 /5.000 /41.400"
        const size_t frames = core::readTum(stem + ".gt.tum").size();
        for (const std::string label : {"RGBD /", "ODOMETRY /"})
        {
            const auto p = text.find(label);
            ASSERT_NE(p, std::string::npos) << text;
            EXPECT_EQ(std::stoul(text.substr(p + label.size())), frames) << text;
        }
    }
}

TEST_F(RgbdRawlog, BackProjectedDepthLiesOnTheTrueSurfaces)
{
    // Each valid depth pixel, back-projected with the observation's own intrinsics and
    // sensorPose and the true robot pose, lies on the surface its label names, within the
    // depth noise (Gaussian cut at 4.4 sigma, plus disparity and mm quantisation).
    const auto L = loadRawlog(stemA() + ".rawlog");
    const auto gt = core::readTum(stemA() + ".gt.tum");
    RgbdSimulator sim(RgbdScenario::load(testConfig()), kSeed);
    const auto& cam = sim.scenario().camera;
    const double fb = cam.fx_px * cam.stereo_baseline_m;
    size_t valid = 0, total = 0, over = 0, mrpt_over = 0, mrpt_points = 0;
    double worst = 0;
    for (size_t k = 0; k < gt.size(); k += 7)
    {
        sim.setSceneAtFrame(k);
        const auto& obs = *L.scans[k];
        const auto lab = readLabels(stemA(), k);
        ASSERT_EQ(lab.type(), CV_16UC1);
        const auto robot = robotPose(gt[k]);
        for (int r = 0; r < lab.rows; ++r)
            for (int c = 0; c < lab.cols; ++c)
            {
                ++total;
                if (obs.rangeImage(r, c) == 0) continue;
                ++valid;
                const double d = obs.rangeImage(r, c) * 1e-3;
                const double tol = 4.5 * cam.depth_noise_coeff_per_m * d * d * 1.1 +
                                   d * d / fb * cam.disparity_step_px * 0.6 + 0.0006;
                const double e = sim.scene().distanceToSurface(backProject(obs, robot, r, c),
                                                               lab.at<uint16_t>(r, c));
                worst = std::max(worst, e / tol);
                over += e > tol;
            }
        // MRPT's own unprojection gives the same cloud: every point on some true surface.
        mrpt::maps::CSimplePointsMap pts;
        mrpt::obs::T3DPointsProjectionParams pp;
        pp.takeIntoAccountSensorPoseOnRobot = true;
        pp.robotPoseInTheWorld = robot;
        auto copy = obs;
        copy.unprojectInto(pts, pp);
        for (size_t i = 0; i < pts.size(); ++i)
        {
            float x = 0, y = 0, z = 0;
            pts.getPoint(i, x, y, z);
            double best = 1e9;
            for (uint16_t id = label::kFloor; id <= label::kWallY1; ++id)
                best = std::min(best, sim.scene().distanceToSurface({x, y, z}, id));
            for (size_t o = 0; o < sim.scene().numObjects(); ++o)
                best = std::min(
                    best, sim.scene().distanceToSurface({x, y, z}, RgbdScene::objectLabel(o)));
            ++mrpt_points;
            mrpt_over += best > 4.5 * cam.depth_noise_coeff_per_m * 25 * 1.1 +
                                    25 / fb * cam.disparity_step_px;
        }
    }
    EXPECT_GT(valid, total / 2) << "most pixels must have depth";
    EXPECT_EQ(over, 0u) << "worst error / tolerance = " << worst;
    EXPECT_GT(mrpt_points, valid / 2);
    EXPECT_EQ(mrpt_over, 0u);
}

TEST_F(RgbdRawlog, ColourAndDepthComeFromTheSameSurface)
{
    // Noiseless run, external images: the colour of each pixel equals the texture colour of the
    // surface point its depth puts it at. A 2-pixel shift of the image breaks this (control).
    const auto L = loadRawlog(stemC() + ".rawlog");
    const auto gt = core::readTum(stemC() + ".gt.tum");
    mrpt::img::CImage::setImagesPathBase(stemC() + "_Images");
    RgbdSimulator sim(RgbdScenario::load(testConfig(kNoiseless)), kSeed);
    double sum = 0, sum_shift = 0;
    size_t n = 0, bad = 0;
    for (size_t k = 3; k < gt.size(); k += 11)
    {
        sim.setSceneAtFrame(k);
        const auto& obs = *L.scans[k];
        ASSERT_TRUE(obs.intensityImage.isExternallyStored());
        const cv::Mat img = obs.intensityImage.asCvMat<cv::Mat>(mrpt::img::DEEP_COPY);
        ASSERT_EQ(img.cols, 320);
        const auto lab = readLabels(stemC(), k);
        const auto robot = robotPose(gt[k]);
        for (int r = 0; r < img.rows; r += 2)
            for (int c = 0; c + 2 < img.cols; c += 2)
            {
                if (obs.rangeImage(r, c) == 0) continue;
                Eigen::Vector3f expect;
                ASSERT_TRUE(sim.scene().colourAt(backProject(obs, robot, r, c),
                                                 lab.at<uint16_t>(r, c), expect));
                const auto px = img.at<cv::Vec3b>(r, c), shifted = img.at<cv::Vec3b>(r, c + 2);
                double e = 0, es = 0;
                for (int ch = 0; ch < 3; ++ch)
                {
                    e += std::abs(px[ch] - expect[ch]) / 3;
                    es += std::abs(shifted[ch] - expect[ch]) / 3;
                }
                sum += e;
                sum_shift += es;
                bad += e > 30;
                ++n;
            }
    }
    ASSERT_GT(n, 1000u);
    std::printf("mean |colour - texture at depth point|: %.2f (2 px shift: %.2f), >30: %.2f %%\n",
                sum / n, sum_shift / n, 100.0 * bad / n);
    EXPECT_LT(sum / n, 2.0);
    EXPECT_LT(static_cast<double>(bad) / n, 0.01);
    EXPECT_GT(sum_shift / n, 3 * sum / n);
}

TEST_F(RgbdRawlog, NoiselessOdometryIntegratesToTheTruePath)
{
    const auto L = loadRawlog(stemC() + ".rawlog");
    const auto gt = core::readTum(stemC() + ".gt.tum");
    const auto sc = RgbdScenario::load(testConfig(kNoiseless));
    ASSERT_EQ(L.odo.size(), gt.size());
    double x = gt[0].p.x(), y = gt[0].p.y(), th = gt[0].yaw(), worst = 0, worst_pose = 0;
    for (size_t k = 1; k < gt.size(); ++k)
    {
        const auto& a = *L.odo[k - 1];
        const auto& b = *L.odo[k];
        integrateWheelTravel((b.encoderLeftTicks - a.encoderLeftTicks) / sc.odometry.ticks_per_m,
                             (b.encoderRightTicks - a.encoderRightTicks) / sc.odometry.ticks_per_m,
                             sc.odometry.wheel_base_m, x, y, th);
        worst = std::max(worst, std::hypot(x - gt[k].p.x(), y - gt[k].p.y()));
        worst_pose = std::max(
            worst_pose, std::hypot(b.odometry.x() - gt[k].p.x(), b.odometry.y() - gt[k].p.y()));
    }
    EXPECT_LT(worst, 0.01);
    EXPECT_LT(worst_pose, 0.002);
    // With the shipped errors the odometry drifts away from the truth.
    const auto noisy = loadRawlog(stemA() + ".rawlog");
    const auto& e = noisy.odo.back()->odometry;
    EXPECT_GT(std::hypot(e.x() - gt.back().p.x(), e.y() - gt.back().p.y()), 0.02);
}

TEST_F(RgbdRawlog, MovedObjectsAreNeverInViewWhenTheyMove)
{
    const auto moves = readCsv(stemA() + ".gt_moves.csv");
    const auto frames = readCsv(stemA() + ".gt_frames.csv");
    ASSERT_EQ(moves.size(), 3u);
    std::map<int, bool> seen_some_time;
    for (const auto& m : moves)
    {
        const size_t k = std::stoul(m[1]);
        const int id = std::stoi(m[3]);
        ASSERT_GT(k, 0u);
        EXPECT_EQ(m[0], frames[k][1]) << "move time is the frame time";
        // Within clearance_s of the move (0.5 s = 2 frames at 5 Hz here), and at least k-1, k.
        const auto sc = RgbdScenario::load(testConfig());
        const auto reach =
            static_cast<size_t>(sc.event_clearance_s * sc.camera.frame_rate_hz + 1e-9);
        ASSERT_GE(reach, 2u);
        for (size_t j = k - std::min(k, reach); j <= std::min(frames.size() - 1, k + reach); ++j)
        {
            const auto lab = readLabels(stemA(), j);
            EXPECT_EQ(cv::countNonZero(lab == id), 0)
                << "object " << id << " in view at frame " << j;
        }
        seen_some_time[id] = false;
    }
    // Control: each moved object is seen in other frames, so the check above can fail.
    for (size_t j = 0; j < frames.size(); ++j)
    {
        const auto lab = readLabels(stemA(), j);
        for (auto& [id, seen] : seen_some_time) seen = seen || cv::countNonZero(lab == id) > 0;
    }
    for (const auto& [id, seen] : seen_some_time) EXPECT_TRUE(seen) << "object " << id;
    // The object table has the initial rows and one per event, at the event's time.
    const auto objects = readCsv(stemA() + ".gt_objects.csv");
    EXPECT_EQ(objects.size(), 4u + moves.size());
}

TEST_F(RgbdRawlog, SameSeedGivesByteIdenticalFiles)
{
    size_t files = 0;
    for (const auto& e : fs::recursive_directory_iterator(dir_a_))
    {
        if (!e.is_regular_file() || e.path().extension() == ".txt" ||
            e.path().filename() == "complete")
            continue;
        const auto rel = fs::relative(e.path(), dir_a_);
        ASSERT_TRUE(fs::exists(fs::path(dir_b_) / rel)) << rel;
        EXPECT_TRUE(fileBytes(e.path().string()) == fileBytes((fs::path(dir_b_) / rel).string()))
            << rel;
        ++files;
    }
    EXPECT_GT(files, 200u);
}

TEST_F(RgbdRawlog, OtherSeedChangesTheNoiseButNotTheTruth)
{
    const std::string d = freshDir("rgbd_seed");
    runSim(testConfig(), d + "/test.rawlog", kSeed + 1);
    EXPECT_FALSE(fileBytes(d + "/test.rawlog") == fileBytes(stemA() + ".rawlog"));
    EXPECT_EQ(fileBytes(d + "/test.gt.tum"), fileBytes(stemA() + ".gt.tum"));
    EXPECT_EQ(fileBytes(d + "/test.gt_moves.csv"), fileBytes(stemA() + ".gt_moves.csv"));
    fs::remove_all(d);
}

TEST_F(RgbdRawlog, ExternalImagesEqualInlineImages)
{
    // Noiseless inline run against the noiseless external run: same pixels.
    const std::string d = freshDir("rgbd_inline");
    std::vector<std::string> inl = kNoiseless;
    inl.back() = "output.image_storage=inline";
    runSim(testConfig(inl), d + "/test.rawlog", kSeed);
    EXPECT_FALSE(fs::exists(d + "/test_Images"));
    const auto A = loadRawlog(d + "/test.rawlog");
    const auto B = loadRawlog(stemC() + ".rawlog");
    mrpt::img::CImage::setImagesPathBase(stemC() + "_Images");
    for (size_t k : {size_t(0), A.scans.size() / 2})
    {
        const cv::Mat a = A.scans[k]->intensityImage.asCvMat<cv::Mat>(mrpt::img::DEEP_COPY);
        const cv::Mat b = B.scans[k]->intensityImage.asCvMat<cv::Mat>(mrpt::img::DEEP_COPY);
        ASSERT_EQ(a.size(), b.size());
        EXPECT_EQ(cv::norm(a, b, cv::NORM_INF), 0);
    }
    fs::remove_all(d);
}

TEST_F(RgbdRawlog, DekfSimulateWritesTheSameRawlog)
{
    const std::string app = std::string(DEKF_BIN_DIR) + "/dekf-simulate";
    if (!fs::exists(app)) GTEST_SKIP() << "dekf-simulate not built at " << app;
    const std::string d = freshDir("rgbd_app");
    const std::string cmd =
        "'" + app + "' --config '" + dekf::sim::test::configPath("rgbd_test.ini") + "' --out '" +
        d + "/test.rawlog' --seed " + std::to_string(kSeed) + " > '" + d + "/log.txt' 2>&1";
    ASSERT_EQ(std::system(cmd.c_str()), 0) << fileBytes(d + "/log.txt");
    EXPECT_TRUE(fileBytes(d + "/test.rawlog") == fileBytes(stemA() + ".rawlog"));
    EXPECT_EQ(fileBytes(d + "/test.gt.tum"), fileBytes(stemA() + ".gt.tum"));
    fs::remove_all(d);
}

// A full disk (the rawlog is a link to /dev/full): a non-zero exit and one message naming the
// file and the system's reason, without MRPT's exception banner and call stack.
TEST_F(RgbdRawlog, DekfSimulateOnAFullDiskSaysSo)
{
    const std::string app = std::string(DEKF_BIN_DIR) + "/dekf-simulate";
    if (!fs::exists(app)) GTEST_SKIP() << "dekf-simulate not built at " << app;
    if (!fs::exists("/dev/full")) GTEST_SKIP() << "no /dev/full";
    const std::string d = freshDir("rgbd_full");
    fs::create_symlink("/dev/full", d + "/full.rawlog");
    const std::string cmd = "'" + app + "' --config '" +
                            dekf::sim::test::configPath("rgbd_test.ini") + "' --out '" + d +
                            "/full.rawlog' --quiet > '" + d + "/log.txt' 2>&1";
    EXPECT_NE(std::system(cmd.c_str()), 0);
    const std::string log = fileBytes(d + "/log.txt");
    EXPECT_NE(log.find("dekf-simulate: error: error writing rawlog '" + d +
                       "/full.rawlog': " + std::strerror(ENOSPC)),
              std::string::npos)
        << log;
    EXPECT_EQ(log.find("MRPT exception"), std::string::npos) << log;
    EXPECT_EQ(log.find("backtrace"), std::string::npos) << log;
    EXPECT_EQ(std::count(log.begin(), log.end(), '\n'), 1) << log;
    fs::remove_all(d);
}

TEST_F(RgbdRawlog, GroundTruthReaderAgreesWithTheScene)
{
    const auto gt = RgbdGroundTruth::load(stemA() + ".rawlog");
    ASSERT_EQ(gt.frames.size(), gt.robot.size());
    ASSERT_EQ(gt.moves.size(), 3u);
    EXPECT_EQ(gt.label_names.at(label::kFirstObject), "crate");
    EXPECT_EQ(gt.label_names.at(label::kFloor), "floor");
    RgbdSimulator sim(RgbdScenario::load(testConfig()), kSeed);
    for (const auto& m : gt.moves)
    {
        SCOPED_TRACE(m.event);
        auto boxOf = [&](double t)
        {
            for (const auto& b : gt.objectsAt(t))
                if (b.object_id == m.object_id) return b;
            ADD_FAILURE() << "no box for " << m.object_id;
            return GtObjectBox{};
        };
        const auto before = boxOf(m.time_s - 1e-3), after = boxOf(m.time_s);
        EXPECT_TRUE(before.present);
        EXPECT_DOUBLE_EQ(before.x_m, m.from[0]);
        EXPECT_DOUBLE_EQ(before.yaw_deg, m.from[3]);
        if (m.action == "remove")
        {
            EXPECT_FALSE(after.present);
            EXPECT_TRUE(std::isnan(m.to[0]));
            continue;
        }
        EXPECT_DOUBLE_EQ(after.x_m, m.to[0]);
        EXPECT_DOUBLE_EQ(after.y_m, m.to[1]);
        // The box corners are the scene's own.
        sim.setSceneAtFrame(m.frame);
        const size_t i = m.object_id - label::kFirstObject;
        const auto want = sim.scene().objectCorners(i, sim.scene().objectPose(i));
        const auto got = after.corners();
        for (size_t c = 0; c < 8; ++c) EXPECT_LT((want[c] - got[c]).norm(), 1e-5);
    }
}

TEST_F(RgbdRawlog, PixelsLabelledAsAnObjectBackProjectIntoItsBox)
{
    // What the map-contamination metric relies on: a depth point of an object's pixel lies in
    // the object's ground-truth box at that time (noiseless run; 5 mm margin for quantisation).
    const auto L = loadRawlog(stemC() + ".rawlog");
    const auto gt = RgbdGroundTruth::load(stemC() + ".rawlog");
    size_t inside = 0, outside = 0;
    for (size_t k = 0; k < gt.frames.size(); k += 5)
    {
        const auto lab = readLabels(stemC(), k);
        const auto boxes = gt.objectsAt(gt.frames[k].time_s);
        const auto robot = robotPose(gt.robot[k]);
        for (int r = 0; r < lab.rows; r += 2)
            for (int c = 0; c < lab.cols; c += 2)
            {
                const uint16_t id = lab.at<uint16_t>(r, c);
                if (id < label::kFirstObject || L.scans[k]->rangeImage(r, c) == 0) continue;
                const auto p = backProject(*L.scans[k], robot, r, c);
                for (const auto& b : boxes)
                    if (b.object_id == id) (b.present && b.contains(p, 0.005) ? inside : outside)++;
            }
    }
    EXPECT_GT(inside, 1000u);
    EXPECT_EQ(outside, 0u);
}
