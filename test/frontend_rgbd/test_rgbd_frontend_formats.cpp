/// Issue 5, frontend "rgbd": action/sensory-frame rawlogs, the real MRPT sample, bad input.

#include "RgbdFrontendTestUtil.h"

#include <dekf/frontend/RawlogReader.h>
#include <mrpt/io/CFileGZOutputStream.h>
#include <mrpt/io/CFileOutputStream.h>
#include <mrpt/obs/CActionCollection.h>
#include <mrpt/obs/CActionRobotMovement2D.h>
#include <mrpt/obs/CObservationOdometry.h>
#include <mrpt/obs/CSensoryFrame.h>
#include <mrpt/serialization/CArchive.h>

#include <fstream>
#include <functional>
#include <iterator>
#include <limits>
#include <vector>

namespace dekf::frontend::test
{
using mrpt::obs::CObservation3DRangeScan;
using mrpt::obs::CObservationOdometry;

namespace
{
std::vector<mrpt::serialization::CSerializable::Ptr> readAll(const std::string& path)
{
    RawlogReader r(path);
    std::vector<mrpt::serialization::CSerializable::Ptr> v;
    while (auto o = r.next()) v.push_back(o);
    return v;
}

void writeAll(const std::string& path,
              const std::vector<mrpt::serialization::CSerializable::Ptr>& objs, bool gz = true)
{
    if (gz)
    {
        mrpt::io::CFileGZOutputStream f(path);
        auto a = mrpt::serialization::archiveFrom(f);
        for (const auto& o : objs) a << *o;
    }
    else
    {
        mrpt::io::CFileOutputStream f(path);
        auto a = mrpt::serialization::archiveFrom(f);
        for (const auto& o : objs) a << *o;
    }
}

/// The observation-only rawlog rewritten as action/sensory-frame pairs: per frame a
/// CActionRobotMovement2D (odometry increment with a Gaussian model, and the encoder ticks of
/// the interval), then a CSensoryFrame with the RGB-D observation.
void toSensoryFrames(const std::string& in, const std::string& out)
{
    std::vector<mrpt::serialization::CSerializable::Ptr> objs;
    std::optional<mrpt::poses::CPose2D> last_pose;
    std::optional<std::pair<int32_t, int32_t>> last_ticks;
    CObservationOdometry::Ptr odo;
    for (const auto& o : readAll(in))
    {
        if (auto od = std::dynamic_pointer_cast<CObservationOdometry>(o))
        {
            odo = od;
            continue;
        }
        auto scan = std::dynamic_pointer_cast<CObservation3DRangeScan>(o);
        if (!scan) continue;
        if (last_pose && odo)
        {
            mrpt::obs::CActionRobotMovement2D mv;
            mrpt::obs::CActionRobotMovement2D::TMotionModelOptions opts;
            mv.computeFromOdometry(odo->odometry - *last_pose, opts);
            mv.hasEncodersInfo = true;
            mv.encoderLeftTicks = odo->encoderLeftTicks - last_ticks->first;
            mv.encoderRightTicks = odo->encoderRightTicks - last_ticks->second;
            mv.timestamp = odo->timestamp;
            auto acts = std::make_shared<mrpt::obs::CActionCollection>();
            acts->insert(mv);
            objs.push_back(acts);
        }
        if (odo)
        {
            last_pose = odo->odometry;
            last_ticks = {odo->encoderLeftTicks, odo->encoderRightTicks};
        }
        auto sf = std::make_shared<mrpt::obs::CSensoryFrame>();
        sf->insert(scan);
        objs.push_back(sf);
    }
    writeAll(out, objs);
}

std::string errorOf(const std::function<void()>& f)
{
    try
    {
        f();
    }
    catch (const std::exception& e)
    {
        return e.what();
    }
    return "";
}

std::string runToError(const std::string& rawlog, const std::vector<std::string>& overrides = {})
{
    return errorOf([&] { runAll(rawlog, overrides); });
}
}  // namespace

TEST(RgbdFrontendFormats, SensoryFrameRawlogGivesTheSameStepsAndMotions)
{
    const std::string dir = freshDir("sf");
    const std::string obs_only = simulate(dir);
    const std::string sf = dir + "/room_sf.rawlog";
    toSensoryFrames(obs_only, sf);
    for (const std::string odometry : {"encoders", "auto"})
    {
        SCOPED_TRACE(odometry);
        std::vector<std::string> ov = {"frontend.motion=odometry", "frontend.odometry=" + odometry};
        if (odometry == "encoders")
            ov.insert(ov.end(), {"frontend.ticks_per_m=10000", "frontend.wheel_base_m=0.35"});
        const auto a = runAll(obs_only, ov);
        const auto b = runAll(sf, ov);
        ASSERT_EQ(a.size(), b.size());
        ASSERT_GT(a.size(), 80u);
        for (size_t k = 0; k < a.size(); ++k)
        {
            expectSameObservations(a[k], b[k]);
            ASSERT_EQ(a[k].motions.size(), k == 0 ? 0u : 1u);
            ASSERT_EQ(b[k].motions.size(), a[k].motions.size()) << b[k].source;
            if (k == 0) continue;
            const auto& ma = a[k].motions[0];
            const auto& mb = b[k].motions[0];
            ASSERT_EQ(ma.kind, mb.kind);
            if (odometry == "encoders")
            {
                ASSERT_EQ(ma.kind, core::Motion::Kind::WheelTravel);
                ASSERT_EQ(ma.ds_left_m, mb.ds_left_m);
                ASSERT_EQ(ma.ds_right_m, mb.ds_right_m);
            }
            else
            {
                ASSERT_EQ(ma.kind, core::Motion::Kind::PoseIncrement);
                ASSERT_LT((ma.delta - mb.delta).norm(), 1e-9) << b[k].source;
                // The same noise model for both formats (per metre travelled).
                ASSERT_TRUE(mb.has_cov);
                ASSERT_GT(mb.cov(0, 0), 0);
                ASSERT_NEAR(ma.cov(0, 0), mb.cov(0, 0), 1e-9) << b[k].source;
            }
        }
    }
}

TEST(RgbdFrontendFormats, RealMrptSample)
{
    const std::string path = std::string(DEKF_SHARED_DATA_DIR) + "/mrpt/tests_rgbd.rawlog";
    if (!std::filesystem::exists(path)) GTEST_SKIP() << path << " absent";
    // The sample is a Kinect frame: the reliable range of config/rgbd.ini applies.
    const auto steps = runAll(path);
    ASSERT_GE(steps.size(), 1u);
    size_t with_features = 0;
    for (const auto& s : steps)
    {
        if (s.observations.size() > 20) ++with_features;
        ASSERT_TRUE(s.rgbd);
        size_t valid = 0;
        for (float d : s.rgbd->depth_m) valid += d > 0;
        EXPECT_GT(valid, s.rgbd->depth_m.size() / 4) << s.source;
        EXPECT_GT(s.rgbd->width, 0);
        for (const auto& o : s.observations)
        {
            ASSERT_GE(o.z[2], 0.5);
            ASSERT_LE(o.z[2], 3.5);
            ASSERT_GT(o.R.determinant(), 0);
        }
        std::cout << s.source << ": " << s.observations.size() << " observations, " << s.rgbd->width
                  << "x" << s.rgbd->height << (s.rgbd->hasColour() ? " colour" : " grey") << "\n";
    }
    EXPECT_GE(with_features * 2, steps.size() + 1);  // most frames

    // A binary detector: descriptors as one 0/1 float per bit.
    const auto orb = runAll(path, {"frontend.detector=orb"});
    ASSERT_GE(orb.size(), 1u);
    ASSERT_GT(orb[0].observations.size(), 20u);
    for (const auto& o : orb[0].observations)
    {
        ASSERT_EQ(o.descriptor.size(), 256u);
        for (float b : o.descriptor) ASSERT_TRUE(b == 0.0f || b == 1.0f);
    }
}

TEST(RgbdFrontendFormats, BadInputsNameFileAndRecord)
{
    const std::string dir = freshDir("bad");
    const std::string rawlog = simulate(dir);

    // Missing file.
    EXPECT_NE(runToError(dir + "/nope.rawlog").find(dir + "/nope.rawlog"), std::string::npos);

    // Truncated file, read strictly (not strict:
    // RgbdFrontendSim.CutRawlogGivesTheFramesBeforeTheCut).
    {
        std::ifstream in(rawlog, std::ios::binary);
        const std::string bytes((std::istreambuf_iterator<char>(in)), {});
        const std::string cut = dir + "/cut.rawlog";
        std::ofstream(cut, std::ios::binary).write(bytes.data(), bytes.size() / 2);
        for (const std::string prefetch : {"true", "false"})
        {
            auto f = makeFrontend(frontendConfig({"frontend.prefetch=" + prefetch}));
            f->setStrictInput(true);
            f->open(cut);
            core::Step s;
            const std::string e = errorOf(
                [&]
                {
                    while (f->next(s))
                    {
                    }
                });
            EXPECT_NE(e.find("cut.rawlog record"), std::string::npos) << e;
            // Asking again repeats the error (the reading thread has stopped).
            EXPECT_THROW(f->next(s), std::runtime_error);
        }
    }

    // Unknown sensor label: no frames found, the labels present are named.
    {
        const std::string e = runToError(rawlog, {"frontend.sensor_label=KINECT"});
        EXPECT_NE(e.find("no CObservation3DRangeScan with sensor label 'KINECT'"),
                  std::string::npos)
            << e;
        EXPECT_NE(e.find("'RGBD'"), std::string::npos) << e;
    }

    auto objs = readAll(rawlog);
    objs.resize(6);  // three frames: odometry, scan, odometry, scan, odometry, scan
    auto scan = std::dynamic_pointer_cast<CObservation3DRangeScan>(objs[3]);
    ASSERT_TRUE(scan);

    // A frame without an intensity image (record 3), plain (not gz) rawlog.
    {
        auto copy = std::make_shared<CObservation3DRangeScan>(*scan);
        copy->hasIntensityImage = false;
        copy->intensityImage = mrpt::img::CImage();
        auto o = objs;
        o[3] = copy;
        writeAll(dir + "/noimage.rawlog", o, false);
        const std::string e = runToError(dir + "/noimage.rawlog");
        EXPECT_NE(e.find("noimage.rawlog record 3"), std::string::npos) << e;
        EXPECT_NE(e.find("no intensity image"), std::string::npos) << e;
    }
    // A frame without a range image.
    {
        auto copy = std::make_shared<CObservation3DRangeScan>(*scan);
        copy->hasRangeImage = false;
        copy->rangeImage.resize(0, 0);
        auto o = objs;
        o[3] = copy;
        writeAll(dir + "/norange.rawlog", o);
        const std::string e = runToError(dir + "/norange.rawlog");
        EXPECT_NE(e.find("norange.rawlog record 3"), std::string::npos) << e;
        EXPECT_NE(e.find("no range image"), std::string::npos) << e;
    }
    // NaN odometry (record 2), with odometry = pose.
    {
        auto odo = std::make_shared<CObservationOdometry>(
            *std::dynamic_pointer_cast<CObservationOdometry>(objs[2]));
        odo->odometry.x(std::numeric_limits<double>::quiet_NaN());
        auto o = objs;
        o[2] = odo;
        writeAll(dir + "/nan.rawlog", o);
        const std::string e = runToError(dir + "/nan.rawlog", {"frontend.odometry=auto"});
        EXPECT_NE(e.find("nan.rawlog record 2"), std::string::npos) << e;
        EXPECT_NE(e.find("not finite"), std::string::npos) << e;
    }
    // Issue 15, item 6: input limits. Intrinsics that are zero, negative or not finite, of the
    // intensity or the depth camera, a depth unit that is not a positive number, and an image
    // above [frontend] max_image_pixels: errors naming the record, the camera and the values.
    {
        const double nan = std::numeric_limits<double>::quiet_NaN();
        const double inf = std::numeric_limits<double>::infinity();
        struct Case
        {
            const char* name;
            std::function<void(CObservation3DRangeScan&)> change;
            const char* expect;
        };
        const std::vector<Case> cases = {
            {"fx0", [](auto& o) { o.cameraParamsIntensity.fx(0.0); }, "intensity camera"},
            {"fyneg", [](auto& o) { o.cameraParamsIntensity.fy(-500.0); }, "fy = -500"},
            {"cxnan", [&](auto& o) { o.cameraParamsIntensity.cx(nan); }, "cx = nan"},
            {"fxinf", [&](auto& o) { o.cameraParamsIntensity.fx(inf); }, "fx = inf"},
            {"distnan", [&](auto& o) { o.cameraParamsIntensity.dist[0] = nan; }, "distortion"},
            {"depthfx", [&](auto& o) { o.cameraParams.fx(nan); }, "depth camera (cameraParams)"},
            {"units", [&](auto& o) { o.rangeUnits = nan; }, "rangeUnits"},
            {"units0", [](auto& o) { o.rangeUnits = 0.0f; }, "rangeUnits"},
        };
        for (const auto& c : cases)
        {
            auto copy = std::make_shared<CObservation3DRangeScan>(*scan);
            c.change(*copy);
            auto o = objs;
            o[3] = copy;
            const std::string path = dir + "/" + c.name + ".rawlog";
            writeAll(path, o);
            const std::string e = runToError(path);
            EXPECT_NE(e.find(std::string(c.name) + ".rawlog record 3"), std::string::npos)
                << c.name << ": " << e;
            EXPECT_NE(e.find(c.expect), std::string::npos) << c.name << ": " << e;
        }
        const std::string e = runToError(rawlog, {"frontend.max_image_pixels=1000"});
        EXPECT_NE(e.find("record 1"), std::string::npos) << e;
        EXPECT_NE(e.find("above [frontend] max_image_pixels = 1000"), std::string::npos) << e;
    }
    // A keypoint that back-projects to a non-finite point (fy so small that its covariance
    // overflows) is dropped and counted; the run goes on.
    {
        auto copy = std::make_shared<CObservation3DRangeScan>(*scan);
        copy->cameraParamsIntensity.fy(1e-300);
        copy->cameraParams.fy(1e-300);
        auto o = objs;
        o[3] = copy;
        writeAll(dir + "/tinyfy.rawlog", o);
        auto f = makeFrontend(frontendConfig({"frontend.motion=odometry"}));
        f->open(dir + "/tinyfy.rawlog");
        core::Step st;
        size_t frames = 0, with_obs = 0;
        while (f->next(st))
        {
            ++frames;
            if (!st.observations.empty()) ++with_obs;
            for (const auto& ob : st.observations)
                EXPECT_TRUE(ob.z.allFinite() && ob.R.allFinite()) << st.source;
        }
        EXPECT_EQ(frames, 3u);
        EXPECT_EQ(with_obs, 2u);  // the frame with the absurd fy has none left
        EXPECT_GT(f->counters().at("non_finite_points_dropped"), 0u);
    }
    // odometry = encoders without ticks.
    {
        auto odo = std::make_shared<CObservationOdometry>(
            *std::dynamic_pointer_cast<CObservationOdometry>(objs[2]));
        odo->hasEncodersInfo = false;
        auto o = objs;
        o[2] = odo;
        writeAll(dir + "/noticks.rawlog", o);
        const std::string e = runToError(
            dir + "/noticks.rawlog", {"frontend.odometry=encoders", "frontend.ticks_per_m=10000",
                                      "frontend.wheel_base_m=0.35"});
        EXPECT_NE(e.find("noticks.rawlog record 2"), std::string::npos) << e;
    }
}

}  // namespace dekf::frontend::test
