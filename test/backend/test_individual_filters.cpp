// Issue 14, item 2: the individual filters in consider (Schmidt) form are consistent.
//
// Monte Carlo over seeds on a short planar run whose main filter is itself consistent (its
// robot NEES is checked against the two-sided 95 % chi-square band): four static landmarks
// seen at every step, and one dynamic landmark started from one observation and then updated
// at every step by its individual filter only (EkfSlam::considerUpdate). At the end the
// dynamic landmark's NEES (2 dof), averaged over the seeds, must lie inside the band. The
// filter of the first version (robot block copied, cross covariance zeroed before each update)
// runs on the same data as a contrast: it counts the robot's uncertainty as new at every update
// and must fall above the band, which shows that the test can fail.

#include <dekf/backend/EkfSlam.h>
#include <dekf/backend/Models.h>
#include <dekf/core/Trajectory.h>

#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <Eigen/LU>
#include <cmath>
#include <random>
#include <vector>

using namespace dekf;
using namespace dekf::backend;

namespace
{
constexpr auto kModel = core::ObservationModel::RangeBearing2D;

struct Outcome
{
    double nees_consider = 0, nees_zeroed = 0, nees_robot = 0;
};

double nees(const Eigen::VectorXd& e, const Eigen::MatrixXd& P)
{
    return e.dot(P.ldlt().solve(e));
}

/// One run: `steps` odometry steps on a gentle arc, every landmark observed at each step.
Outcome runOnce(uint32_t seed, int steps)
{
    std::mt19937 rng(seed);
    std::normal_distribution<double> n01(0.0, 1.0);
    const mrpt::poses::CPose3D T_rs;  // sensor at the robot's origin
    const Mat3 Q_u =
        Eigen::Vector3d(0.05 * 0.05, 0.02 * 0.02, std::pow(1.0 * M_PI / 180, 2)).asDiagonal();
    const Eigen::Matrix2d R =
        Eigen::Vector2d(0.1 * 0.1, std::pow(1.0 * M_PI / 180, 2)).asDiagonal();
    const Eigen::Vector3d u_true(0.5, 0.0, 2.0 * M_PI / 180);
    const std::vector<Eigen::Vector2d> statics{{5, 4}, {8, -3}, {2, -5}, {11, 6}};
    const Eigen::Vector2d dyn_true(9, 1);

    auto observe = [&](const Vec3& x, const Eigen::Vector2d& l)
    {
        Eigen::VectorXd z = predictObservation(kModel, x, l, T_rs, nullptr, nullptr);
        z[0] += 0.1 * n01(rng);
        z[1] += (1.0 * M_PI / 180) * n01(rng);
        return z;
    };

    EkfSlam main(2);
    Vec3 x_true = Vec3::Zero();
    main.reset(Vec3::Zero(), Eigen::Vector3d(1e-4, 1e-4, 1e-6).asDiagonal());
    for (size_t k = 0; k < statics.size(); ++k)
        main.addLandmark(static_cast<EkfSlam::Key>(k), kModel, observe(x_true, statics[k]), R,
                         T_rs);
    // The contrast: the landmark alone, the robot block copied and the cross covariance zero.
    Eigen::Vector2d l0 = Eigen::Vector2d::Zero();
    Eigen::Matrix2d P0 = Eigen::Matrix2d::Zero();
    constexpr EkfSlam::Key kDyn = 100;
    bool started = false;
    for (int t = 0; t < steps; ++t)
    {
        // Motion: the truth moves by u_true, the filter by the noisy odometry.
        x_true = composePose(x_true, u_true, nullptr, nullptr);
        Vec3 u = u_true;
        for (int i = 0; i < 3; ++i) u[i] += std::sqrt(Q_u(i, i)) * n01(rng);
        main.predictIncrement(u, Q_u);

        // The main filter's update with the static landmarks.
        std::vector<EkfSlam::Measurement> ms;
        for (size_t k = 0; k < statics.size(); ++k)
        {
            auto p = main.predict(static_cast<EkfSlam::Key>(k), kModel, T_rs, R);
            const Eigen::VectorXd z = observe(x_true, statics[k]);
            Eigen::VectorXd nu = innovation(kModel, z, p.z_hat);
            ms.push_back(EkfSlam::Measurement{std::move(p), std::move(nu), R});
        }
        main.update(ms);

        // The dynamic landmark: started at step 3, then updated by its own filter.
        const Eigen::VectorXd z = observe(x_true, dyn_true);
        if (!started && t == 3)
        {
            main.addLandmark(kDyn, kModel, z, R, T_rs);
            main.setConsider(kDyn, true);
            l0 = main.landmarkMean(kDyn);
            P0 = main.landmarkCov(kDyn);
            started = true;
            continue;
        }
        if (!started) continue;
        const auto p = main.predict(kDyn, kModel, T_rs, R);
        main.considerUpdate(kDyn, p, innovation(kModel, z, p.z_hat));

        Eigen::MatrixXd H_x, H_l;
        const Eigen::VectorXd z_hat =
            predictObservation(kModel, main.robotMean(), l0, T_rs, &H_x, &H_l);
        const Eigen::Matrix2d S =
            H_x * main.robotCov() * H_x.transpose() + H_l * P0 * H_l.transpose() + R;
        const Eigen::Matrix2d K = P0 * H_l.transpose() * S.inverse();
        l0 += K * innovation(kModel, z, z_hat);
        P0 -= K * S * K.transpose();
    }
    Outcome o;
    o.nees_consider = nees(main.landmarkMean(kDyn) - dyn_true, main.landmarkCov(kDyn));
    o.nees_zeroed = nees(l0 - dyn_true, P0);
    Eigen::VectorXd e = main.robotMean() - x_true;
    e[2] = std::atan2(std::sin(e[2]), std::cos(e[2]));
    o.nees_robot = nees(e, main.robotCov());
    return o;
}
}  // namespace

TEST(IndividualFilters, ConsiderFormIsConsistentOverSeeds)
{
    constexpr int kSeeds = 400, kSteps = 40;
    double c = 0, z = 0, r = 0;
    for (int s = 0; s < kSeeds; ++s)
    {
        const Outcome o = runOnce(1000u + static_cast<uint32_t>(s), kSteps);
        c += o.nees_consider;
        z += o.nees_zeroed;
        r += o.nees_robot;
    }
    c /= kSeeds, z /= kSeeds, r /= kSeeds;
    // Mean of N chi-square(d) samples: chi-square(N d) / N.
    auto band = [&](int d)
    {
        return std::make_pair(core::chi2Quantile(0.025, kSeeds * d) / kSeeds,
                              core::chi2Quantile(0.975, kSeeds * d) / kSeeds);
    };
    const auto b2 = band(2), b3 = band(3);
    std::printf(
        "mean NEES over %d seeds: robot %.3f [%.3f, %.3f]; dynamic landmark, consider %.3f, "
        "zeroed cross covariance %.3f [%.3f, %.3f]\n",
        kSeeds, r, b3.first, b3.second, c, z, b2.first, b2.second);
    // The main filter is consistent here, so the test is about the individual filter.
    EXPECT_GT(r, b3.first);
    EXPECT_LT(r, b3.second);
    EXPECT_GT(c, b2.first);
    EXPECT_LT(c, b2.second);
    EXPECT_GT(z, b2.second);  // the first version's filter is overconfident on the same data
}

// A consider update changes the consider landmark's rows only: the robot, the static
// landmarks and their covariance are what they were.
TEST(IndividualFilters, ConsiderUpdateLeavesTheRestOfTheFilter)
{
    EkfSlam main(2);
    main.reset(Vec3(1, 2, 0.3), Eigen::Vector3d(0.04, 0.09, 0.01).asDiagonal());
    const mrpt::poses::CPose3D T_rs;
    const Eigen::Matrix2d R = Eigen::Vector2d(0.01, 0.001).asDiagonal();
    main.addLandmark(1, kModel, Eigen::Vector2d(3, -0.4), R, T_rs);
    main.addLandmark(2, kModel, Eigen::Vector2d(4, 0.2), R, T_rs);
    main.addLandmark(3, kModel, Eigen::Vector2d(5, 0.9), R, T_rs);
    main.setConsider(2, true);
    EXPECT_EQ(main.numConsider(), 1u);
    EXPECT_TRUE(main.isConsider(2));
    EXPECT_FALSE(main.isConsider(1));
    EXPECT_THROW(main.considerUpdate(1, main.predict(1, kModel, T_rs, R), Eigen::Vector2d(0, 0)),
                 std::logic_error);
    const Eigen::VectorXd x0 = main.x();
    const Eigen::MatrixXd P0 = main.P();
    EXPECT_GT(main.robotLandmarkCov(2).norm(), 1e-3);  // P G_x^T, not zero
    const auto p = main.predict(2, kModel, T_rs, R);
    main.considerUpdate(2, p, Eigen::Vector2d(0.05, -0.01));
    const Eigen::Index off = main.landmarkOffset(main.slotOf(2));
    const Eigen::MatrixXd P1 = main.P();
    auto in_l = [&](Eigen::Index i) { return i >= off && i < off + 2; };
    for (Eigen::Index i = 0; i < x0.size(); ++i)
    {
        if (!in_l(i))
        {
            EXPECT_EQ(main.x()[i], x0[i]) << i;
        }
        for (Eigen::Index j = 0; j < x0.size(); ++j)
            if (!in_l(i) && !in_l(j))
            {
                EXPECT_EQ(P1(i, j), P0(i, j)) << i << "," << j;
            }
    }
    EXPECT_GT((main.landmarkMean(2) - x0.segment(off, 2)).norm(), 1e-4);
    // The Schmidt formulas written out: K_l = (P H^T)_l S^-1, P_l. -= K_l H P.
    Eigen::MatrixXd H = Eigen::MatrixXd::Zero(2, P0.cols());
    H.leftCols(3) = p.H_x;
    H.middleCols(off, 2) = p.H_l;
    const Eigen::MatrixXd K_l = P0.middleRows(off, 2) * H.transpose() * p.S.inverse();
    const Eigen::MatrixXd row_l = P0.middleRows(off, 2) - K_l * H * P0;
    EXPECT_TRUE(P1.middleRows(off, 2).isApprox(row_l, 1e-9));
    EXPECT_TRUE(
        main.landmarkCov(2).isApprox(P0.block(off, off, 2, 2) - K_l * p.S * K_l.transpose(), 1e-9));
    EXPECT_GT(P1.ldlt().vectorD().minCoeff(), 0.0);
    EXPECT_TRUE(P1.isApprox(P1.transpose()));
    // Removing it forgets its consider mark.
    main.removeLandmark(2);
    EXPECT_EQ(main.numConsider(), 0u);
}
