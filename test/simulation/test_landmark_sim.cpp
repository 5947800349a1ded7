#include <dekf/backend/Models.h>
#include <dekf/core/Config.h>
#include <dekf/simulation/LandmarkSimulator.h>
#include <gtest/gtest.h>
#include <mrpt/obs/CActionCollection.h>
#include <mrpt/obs/CActionRobotMovement2D.h>
#include <mrpt/obs/CObservationBearingRange.h>
#include <mrpt/obs/CSensoryFrame.h>
#include <mrpt/poses/CPosePDFGaussian.h>

#include <Eigen/LU>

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
            const Eigen::Vector3d u_true(
                c * d.x() + s * d.y(), -s * d.x() + c * d.y(), backend::wrapAngle(b.yaw() - a.yaw()));
            Eigen::Vector3d e = inc[k].first - u_true;
            e[2] = backend::wrapAngle(e[2]);
            sum += e.dot(inc[k].second.inverse() * e);
            ++n;
        }
    }
    const double mean = sum / n;
    EXPECT_NEAR(mean, 3.0, 0.3) << "mean normalised odometry error over " << n << " steps";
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
