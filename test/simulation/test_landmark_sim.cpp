#include <dekf/backend/DynamicEkfBackend.h>
#include <dekf/backend/Models.h>
#include <dekf/core/Config.h>
#include <dekf/frontend/RangeBearingFrontend.h>
#include <dekf/simulation/LandmarkSimulator.h>
#include <gtest/gtest.h>
#include <mrpt/obs/CActionCollection.h>
#include <mrpt/obs/CActionRobotMovement2D.h>
#include <mrpt/obs/CObservationBearingRange.h>
#include <mrpt/obs/CRawlog.h>
#include <mrpt/obs/CSensoryFrame.h>
#include <mrpt/poses/CPosePDFGaussian.h>

#include <unistd.h>
#include <Eigen/Cholesky>
#include <Eigen/LU>
#include <algorithm>
#include <filesystem>
#include <string>

using namespace dekf;

namespace
{
sim::LandmarkSimParams paperParams()
{
    const auto cfg = core::Config::fromFile(std::string(DEKF_SOURCE_DIR) + "/config/paper.ini");
    sim::LandmarkSimParams p;
    p.load(cfg);
    return p;
}

/// Odometry increments of an action/sensory-frame simulation with their declared covariance.
std::vector<std::pair<Eigen::Vector3d, Eigen::Matrix3d>> increments(const sim::LandmarkSimResult& r)
{
    std::vector<std::pair<Eigen::Vector3d, Eigen::Matrix3d>> out;
    for (const auto& o : r.records)
        if (auto acts = std::dynamic_pointer_cast<mrpt::obs::CActionCollection>(o))
        {
            auto mv = acts->getBestMovementEstimation();
            mrpt::poses::CPose2D mean;
            mrpt::math::CMatrixDouble33 C;
            mv->poseChange->getCovarianceAndMean(C, mean);
            Eigen::Matrix3d c;
            for (int i = 0; i < 3; ++i)
                for (int j = 0; j < 3; ++j) c(i, j) = C(i, j);
            out.emplace_back(Eigen::Vector3d(mean.x(), mean.y(), mean.phi()), c);
        }
    return out;
}
}  // namespace

// Issue 2: the odometry written by the simulator is consistent with its declared covariance.
TEST(LandmarkSimulator, OdometryIncrementsMatchDeclaredCovariance)
{
    auto p = paperParams();
    p.moved_count = 0;
    p.loops = 1;
    double sum = 0;
    size_t n = 0;
    for (uint64_t seed = 1; seed <= 5; ++seed)
    {
        const auto r = sim::simulateLandmarks(p, seed);
        const auto inc = increments(r);
        ASSERT_EQ(inc.size(), r.truth.robot.size());
        for (size_t k = 1; k < inc.size(); ++k)
        {
            const auto& a = r.truth.robot[k - 1];
            const auto& b = r.truth.robot[k];
            // True increment in the frame of the earlier pose.
            const double c = std::cos(a.yaw()), s = std::sin(a.yaw());
            const Eigen::Vector2d d = (b.p - a.p).head<2>();
            const Eigen::Vector3d u_true(c * d.x() + s * d.y(), -s * d.x() + c * d.y(),
                                         backend::wrapAngle(b.yaw() - a.yaw()));
            Eigen::Vector3d e = inc[k].first - u_true;
            e[2] = backend::wrapAngle(e[2]);
            sum += e.dot(inc[k].second.inverse() * e);
            ++n;
        }
    }
    const double mean = sum / n;
    EXPECT_NEAR(mean, 3.0, 0.3) << "mean normalised odometry error over " << n << " steps";
}

// The odometry read back from the written rawlog is the one simulated, covariance included, so
// dekf-slam on the rawlog sees what dekf-experiment sees in memory. (An emOdometry movement is
// rebuilt by MRPT from its motion model on reading; the simulator's covariance was lost that
// way until session 23.)
TEST(LandmarkSimulator, RawlogKeepsTheOdometryCovariance)
{
    auto p = paperParams();
    p.loops = 1;
    const auto r = sim::simulateLandmarks(p, 7);
    const auto dir = std::filesystem::temp_directory_path() /
                     ("dekf_sim_roundtrip_" + std::to_string(::getpid()));
    std::filesystem::create_directories(dir);
    const std::string path = (dir / "scene.rawlog").string();
    sim::writeRawlog(r, path);
    mrpt::obs::CRawlog rl;
    ASSERT_TRUE(rl.loadFromRawLogFile(path));
    sim::LandmarkSimResult back;
    for (size_t i = 0; i < rl.size(); ++i)
        if (rl.getType(i) == mrpt::obs::CRawlog::etActionCollection)
            back.records.push_back(rl.getAsAction(i));
    const auto mem = increments(r), disk = increments(back);
    ASSERT_EQ(disk.size(), mem.size());
    ASSERT_GT(mem.size(), 100u);
    double worst = 0;
    for (size_t k = 1; k < mem.size(); ++k)
    {
        worst = std::max(worst, (disk[k].second - mem[k].second).norm() / mem[k].second.norm());
        EXPECT_LT((disk[k].first - mem[k].first).norm(), 1e-9) << "step " << k;
    }
    EXPECT_LT(worst, 1e-9) << "largest relative covariance difference";
    std::filesystem::remove_all(dir);
}

// Issue 2: range-bearing readings agree with the ground truth within the declared noise.
TEST(LandmarkSimulator, ObservationsMatchGroundTruth)
{
    auto p = paperParams();
    p.moved_count = 4;
    const auto r = sim::simulateLandmarks(p, 3);
    double sum = 0;
    size_t n = 0, k = 0;
    for (const auto& o : r.records)
    {
        auto sf = std::dynamic_pointer_cast<mrpt::obs::CSensoryFrame>(o);
        if (!sf) continue;
        auto br = sf->getObservationByClass<mrpt::obs::CObservationBearingRange>();
        ASSERT_TRUE(br);
        const auto& g = r.truth.robot.at(k++);
        const Eigen::Vector3d x(g.p.x(), g.p.y(), g.yaw());
        for (const auto& m : br->sensedData)
        {
            const Eigen::Vector3d l = r.truth.landmarks.at(m.landmarkID).at(g.t);
            const auto z = backend::rangeBearing(x, l.head<2>(), Eigen::Vector3d::Zero());
            const double er = (m.range - z[0]) / br->sensor_std_range;
            const double eb = backend::wrapAngle(m.yaw - z[1]) / br->sensor_std_yaw;
            sum += er * er + eb * eb;
            ++n;
        }
    }
    ASSERT_GT(n, 1000u);
    EXPECT_NEAR(sum / n, 2.0, 0.2);
}

namespace
{
std::vector<core::Step> toSteps(const sim::LandmarkSimResult& r, const std::string& odometry)
{
    frontend::RangeBearingParams fp;
    fp.odometry = odometry;
    fp.odometry_noise = "params";
    fp.ticks_per_m = 10000.0;
    fp.wheel_base_m = 0.5;
    frontend::RangeBearingConverter conv(fp);
    std::vector<core::Step> steps;
    core::Step s;
    for (size_t i = 0; i < r.records.size(); ++i)
        if (conv.push(r.records[i], "record " + std::to_string(i), s)) steps.push_back(s);
    return steps;
}

sim::LandmarkSimParams diffDrive(double wheel_std)
{
    auto p = paperParams();
    p.model = "diff_drive";
    p.track_width_m = 0.5;
    p.ticks_per_m = 10000.0;
    p.wheel_std_per_sqrt_m = wheel_std;
    p.moved_count = 0;
    p.loops = 1;
    p.rawlog_format = "observations";
    return p;
}
}  // namespace

// Issue 2: noiseless wheel odometry (encoder ticks through eq. 8, and the pose increments of
// CObservationOdometry) integrates to the true path.
TEST(LandmarkSimulator, NoiselessOdometryIntegratesToTheTruePath)
{
    const auto r = sim::simulateLandmarks(diffDrive(0.0), 11);
    for (const std::string odo : {"encoders", "pose"})
    {
        const auto steps = toSteps(r, odo);
        ASSERT_EQ(steps.size(), r.truth.robot.size());
        Eigen::Vector3d x = Eigen::Vector3d::Zero();
        double worst = 0;
        for (size_t k = 0; k < steps.size(); ++k)
        {
            for (const auto& m : steps[k].motions)
            {
                if (odo == "encoders")
                {
                    ASSERT_EQ(m.kind, core::Motion::Kind::WheelTravel);
                    x = backend::wheelMotion(x, m.ds_right_m, m.ds_left_m, m.wheel_base_m);
                }
                else
                {
                    ASSERT_EQ(m.kind, core::Motion::Kind::PoseIncrement);
                    x = backend::composePose(x, m.delta);
                }
            }
            worst = std::max(worst, (x.head<2>() - r.truth.robot[k].p.head<2>()).norm());
        }
        // Ticks are rounded to 0.1 mm; the path is about 650 m long.
        EXPECT_LT(worst, odo == "encoders" ? 0.05 : 1e-6) << odo;
    }
}

// The backend runs on wheel travel (eq. 8) from noisy encoder ticks, two loops of the paper's
// world. (With wheel noise of 0.002 m/sqrt(m) and a 0.5 m track the heading random walk makes
// the EKF overconfident, NEES 6 to 30: the same inconsistency as with the paper's odometry.)
TEST(LandmarkSimulator, SlamOnEncoderTicks)
{
    constexpr double WHEEL_K = 0.0005;
    auto params = diffDrive(WHEEL_K);
    params.loops = 2;
    const auto r = sim::simulateLandmarks(params, 12);
    frontend::RangeBearingParams fp;
    fp.odometry = "encoders";
    fp.wheel_std_per_sqrt_m = WHEEL_K;
    fp.ticks_per_m = 10000.0;
    fp.wheel_base_m = 0.5;
    frontend::RangeBearingConverter conv(fp);
    backend::DynamicEkfBackend be;
    core::Step s;
    double err = 0, nees = 0;
    size_t n = 0;
    for (size_t i = 0; i < r.records.size(); ++i)
    {
        if (!conv.push(r.records[i], "record", s)) continue;
        be.process(s);
        const auto& g = r.truth.robot[s.index];
        const auto e = be.robot();
        Eigen::Vector3d d(e.x[0] - g.p.x(), e.x[1] - g.p.y(), backend::wrapAngle(e.x[2] - g.yaw()));
        err += d.head<2>().norm();
        // Wheel noise alone gives a rank-2 pose covariance at the first steps: skip those.
        const Eigen::LLT<Eigen::Matrix3d> llt(e.P);
        if (s.index > 10 && llt.info() == Eigen::Success)
        {
            nees += d.dot(llt.solve(d));
            ++n;
        }
    }
    err /= static_cast<double>(r.truth.robot.size());
    EXPECT_LT(err, 3.0);
    EXPECT_LT(nees / n, 8.0);
    EXPECT_GT(nees / n, 1.0);
}
