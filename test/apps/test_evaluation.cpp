// Issue 14, item 6 (what must hold): the robot NEES that every study reports judges every step
// whose pose has a covariance, however confident it is, and splits into the position and the
// rotation parts. A determinant threshold used to drop the most confident steps (30 to 45 % of
// a hand-held run's steps), which biased the reported NEES.
#include <dekf/app/Evaluation.h>
#include <dekf/backend/Models.h>
#include <dekf/backend/Se3Models.h>
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <utility>
#include <vector>

using namespace dekf;

namespace
{
/// A draw from N(0, P).
Eigen::VectorXd draw(const Eigen::MatrixXd& P, std::mt19937& rng)
{
    std::normal_distribution<double> n(0.0, 1.0);
    Eigen::VectorXd u(P.rows());
    for (Eigen::Index i = 0; i < u.size(); ++i) u[i] = n(rng);
    return Eigen::MatrixXd(P.llt().matrixL()) * u;
}

/// A covariance with the given standard deviations and correlation c between neighbours.
Eigen::MatrixXd covariance(const std::vector<double>& sd, double c)
{
    const auto n = static_cast<Eigen::Index>(sd.size());
    Eigen::MatrixXd P(n, n);
    for (Eigen::Index i = 0; i < n; ++i)
        for (Eigen::Index j = 0; j < n; ++j)
            P(i, j) = sd[i] * sd[j] * (i == j ? 1.0 : (std::abs(i - j) == 1 ? c : 0.0));
    return P;
}

/// n + 1 steps 0.1 s apart; `make(step, i, rng)` sets step i's estimate (step 0: the anchored
/// first pose, P = 0, which cannot be judged) and returns its true pose.
template <class Make>
std::pair<std::vector<app::StepRecord>, core::GroundTruth> makeRun(size_t n, unsigned seed,
                                                                   Make make)
{
    std::mt19937 rng(seed);
    std::vector<app::StepRecord> steps(n + 1);
    core::GroundTruth gt;
    for (size_t i = 0; i <= n; ++i)
    {
        steps[i].t = static_cast<double>(i) * 0.1;
        steps[i].index = i;
        gt.robot.push_back(make(steps[i], i, rng));
    }
    return {steps, gt};
}

// Mean of n chi-square(dof) draws lies within +-4 of its standard deviation sqrt(2 dof / n).
void expectChiSquareMean(double mean, int dof, size_t n, const char* what)
{
    const double sd = std::sqrt(2.0 * dof / static_cast<double>(n));
    EXPECT_NEAR(mean, dof, 4 * sd) << what;
}
}  // namespace

TEST(RobotNees, ConfidentSixDofPosesAreJudgedNotDropped)
{
    // A pose known to 0.5 mm and 0.05 deg: the determinant of its covariance is about 1e-39.
    const double deg = M_PI / 180;
    const Eigen::MatrixXd P =
        covariance({0.5e-3, 0.4e-3, 0.6e-3, 0.05 * deg, 0.04 * deg, 0.06 * deg}, 0.3);
    ASSERT_LT(P.determinant(), 1e-35);
    const size_t n = 3000;
    auto [steps, gt] = makeRun(
        n, 14,
        [&](app::StepRecord& s, size_t i, std::mt19937& rng)
        {
            s.robot.full = true;
            s.robot.T = backend::retractSe3(
                backend::Pose3::Identity(),
                (backend::Vec6() << 0.01 * i, 0.2, 0.1, 0.0, 0.2, 0.001 * i).finished());
            s.robot.P6 = i == 0 ? backend::Mat6::Zero() : backend::Mat6(P);
            const backend::Vec6 d = i == 0 ? backend::Vec6::Zero() : backend::Vec6(draw(P, rng));
            return core::stampedPose(s.t, backend::retractSe3(s.robot.T, d));
        });
    const auto ev = app::evaluate(steps, {}, {}, gt, app::EvaluationParams{});
    EXPECT_EQ(ev.nees_steps, n);
    EXPECT_TRUE(std::isnan(ev.nees_per_step[0]));
    expectChiSquareMean(ev.nees_mean, 6, n, "6-DoF NEES");
    expectChiSquareMean(ev.nees_position_mean, 3, n, "position NEES");
    expectChiSquareMean(ev.nees_rotation_mean, 3, n, "rotation NEES");

    // Overconfident by 2 in position only: the position part shows it, the rotation does not.
    for (size_t i = 1; i <= n; ++i) steps[i].robot.P6.topLeftCorner<3, 3>() /= 2.0;
    const auto over = app::evaluate(steps, {}, {}, gt, app::EvaluationParams{});
    EXPECT_GT(over.nees_position_mean, 5.0);
    expectChiSquareMean(over.nees_rotation_mean, 3, n, "rotation NEES, position overconfident");
}

TEST(RobotNees, ConfidentPlanarPosesAreJudgedNotDropped)
{
    // Known to 1 mm and 0.05 deg: the determinant is about 1e-18.
    const Eigen::MatrixXd P = covariance({1e-3, 0.8e-3, 0.05 * M_PI / 180}, 0.4);
    ASSERT_LT(P.determinant(), 1e-18);
    const size_t n = 3000;
    auto [steps, gt] =
        makeRun(n, 15,
                [&](app::StepRecord& s, size_t i, std::mt19937& rng)
                {
                    s.robot.x = Eigen::Vector3d(0.01 * i, -0.3, backend::wrapAngle(0.002 * i));
                    s.robot.P = i == 0 ? Eigen::Matrix3d::Zero() : Eigen::Matrix3d(P);
                    const Eigen::Vector3d d =
                        i == 0 ? Eigen::Vector3d::Zero() : Eigen::Vector3d(draw(P, rng));
                    const Eigen::Vector3d g = s.robot.x - d;
                    return core::planarPose(s.t, g[0], g[1], g[2]);
                });
    const auto ev = app::evaluate(steps, {}, {}, gt, app::EvaluationParams{});
    EXPECT_EQ(ev.nees_steps, n);
    expectChiSquareMean(ev.nees_mean, 3, n, "planar NEES");
    expectChiSquareMean(ev.nees_position_mean, 2, n, "position NEES");
    expectChiSquareMean(ev.nees_rotation_mean, 1, n, "heading NEES");
}
