// Issue 2: the main EKF keeps P symmetric positive definite, marginalises landmarks exactly,
// and the visibility model that defines the expected set behaves as specified.
#include <dekf/backend/EkfSlam.h>
#include <dekf/backend/Prediction.h>
#include <dekf/backend/Visibility.h>
#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>
#include <iostream>
#include <random>

using namespace dekf;
using namespace dekf::backend;

namespace
{
core::LandmarkObservation rb(double r, double b)
{
    core::LandmarkObservation o;
    o.z = Eigen::Vector2d(r, b);
    o.R = Eigen::Vector2d(0.01, 0.0003).asDiagonal();
    return o;
}

double minEigen(const Eigen::MatrixXd& P)
{
    return Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd>(P).eigenvalues().minCoeff();
}
}  // namespace

TEST(EkfSlam, AddLandmarkGivesFullCrossCovariance)
{
    EkfSlam f(2);
    f.reset(Vec3(1, 2, 0.3), Eigen::Vector3d(0.04, 0.04, 0.01).asDiagonal());
    const auto o = rb(5.0, 0.2);
    f.addLandmark(7, core::ObservationModel::RangeBearing2D, o.z, o.R, {});
    ASSERT_EQ(f.stateSize(), 5);
    // The landmark sits where the inverse model puts it.
    const Vec2 l = rangeBearingInverse(Vec3(1, 2, 0.3), o.z, Vec3::Zero());
    EXPECT_LT((f.landmarkMean(7) - l).norm(), 1e-12);
    // Cross covariance robot-landmark = G_x P_rr.
    Mat23 G_x;
    Mat2 G_z;
    rangeBearingInverse(Vec3(1, 2, 0.3), o.z, Vec3::Zero(), &G_x, &G_z);
    const Eigen::MatrixXd expected = G_x * f.robotCov();
    EXPECT_LT((f.P().block(3, 0, 2, 3) - expected).norm(), 1e-12);
    EXPECT_GT(minEigen(f.P()), 0.0);
}

// Issue 14 (landmark_view_wander_m): process noise on one landmark grows its own block's
// diagonal and nothing else.
TEST(EkfSlam, AddLandmarkVarianceGrowsThatLandmarkOnly)
{
    EkfSlam f(2);
    f.reset(Vec3(1, 2, 0.3), Eigen::Vector3d(0.04, 0.04, 0.01).asDiagonal());
    for (EkfSlam::Key k = 0; k < 3; ++k)
    {
        const auto o = rb(4.0 + k, 0.3 * static_cast<double>(k));
        f.addLandmark(k, core::ObservationModel::RangeBearing2D, o.z, o.R, {});
    }
    const Eigen::MatrixXd before = f.P();
    f.addLandmarkVariance(1, 0.25);
    Eigen::MatrixXd expected = before;
    const Eigen::Index off = f.landmarkOffset(f.slotOf(1));
    expected(off, off) += 0.25;
    expected(off + 1, off + 1) += 0.25;
    EXPECT_EQ((f.P() - expected).cwiseAbs().maxCoeff(), 0.0);
    EXPECT_GT(minEigen(f.P()), 0.0);
    EXPECT_THROW(f.addLandmarkVariance(1, -1e-6), std::invalid_argument);
    EXPECT_THROW(f.addLandmarkVariance(1, std::nan("")), std::invalid_argument);
    EXPECT_THROW(f.addLandmarkVariance(9, 1.0), std::exception);  // unknown landmark
}

namespace
{
/// Gradient of the one-step MAP cost at the filter's updated state, relative to its terms:
/// J(x) = |x - x0|^2_{P0^-1} + |z - h(x)|^2_{R^-1}. The iterated update's answer is the
/// minimum (gradient zero); the plain EKF update's is not, when h bends over the correction.
/// `zs` holds each landmark's observation; x0, P0 the state before the update, `pose0` the
/// se3 pose before it (unused when planar).
double mapGradient(const EkfSlam& f, const Eigen::VectorXd& x0, const Eigen::MatrixXd& P0,
                   const Pose3& pose0, core::ObservationModel model,
                   const mrpt::poses::CPose3D& T_rs,
                   const std::vector<std::pair<EkfSlam::Key, core::LandmarkObservation>>& zs)
{
    const Eigen::Index n = f.stateSize();
    const int pd = f.poseDim();
    Eigen::VectorXd dx = f.x() - x0;
    Eigen::MatrixXd J = Eigen::MatrixXd::Identity(pd, pd);
    if (f.poseKind() == PoseKind::Planar)
        dx[2] = wrapAngle(dx[2]);
    else
    {
        const Vec6 d = localSe3(pose0, f.robotPose());
        dx.head<6>() = d;
        J.bottomRightCorner<3, 3>() = rightJacobianSO3(d.tail<3>());
    }
    Eigen::VectorXd g_prior = P0.ldlt().solve(dx), g_obs = Eigen::VectorXd::Zero(n);
    for (const auto& [k, o] : zs)
    {
        const auto p = f.predict(k, model, T_rs, o.R);
        Eigen::MatrixXd H = Eigen::MatrixXd::Zero(o.z.size(), n);
        H.leftCols(pd) = p.H_x * J;
        H.middleCols(f.landmarkOffset(f.slotOf(k)), f.landmarkDim()) = p.H_l;
        g_obs += H.transpose() * o.R.ldlt().solve(innovation(model, o.z, p.z_hat));
    }
    return (g_prior - g_obs).norm() / std::max(g_prior.norm(), g_obs.norm());
}
}  // namespace

TEST(EkfSlam, IteratedUpdateReachesTheMapEstimateOfTheStep)
{
    // Planar, range-bearing: the heading is known to 15 deg and the place to 0.5 m, and the
    // observations say the robot is 20 deg and 0.7 m off, so the plain update's linearisation
    // is far from its answer.
    const auto rbModel = core::ObservationModel::RangeBearing2D;
    auto planar = [&](int iterations, double* gradient)
    {
        EkfSlam f(2);
        f.reset(Vec3(0, 0, 0), Eigen::Vector3d(0.01, 0.01, 1e-6).asDiagonal());
        std::vector<Vec2> truth;
        for (int k = 0; k < 5; ++k)
        {
            const Vec2 l(4.0 + k, -3.0 + 1.5 * k);
            truth.push_back(l);
            f.addLandmark(k, rbModel,
                          (Eigen::Vector2d() << l.norm(), std::atan2(l.y(), l.x())).finished(),
                          Eigen::Vector2d(1e-4, 1e-6).asDiagonal(), {});
        }
        // The robot moved and turned in a way the odometry missed.
        f.predictIncrement(Vec3(0, 0, 0),
                           Eigen::Vector3d(0.25, 0.25, std::pow(15 * M_PI / 180, 2)).asDiagonal());
        const double yaw = 20 * M_PI / 180;
        const Vec2 t(0.6, -0.4);
        std::vector<std::pair<EkfSlam::Key, core::LandmarkObservation>> zs;
        std::vector<EkfSlam::Measurement> ms;
        for (int k = 0; k < 5; ++k)
        {
            core::LandmarkObservation o;
            const Vec2 c = Eigen::Rotation2Dd(-yaw) * (truth[k] - t);
            o.z = Eigen::Vector2d(c.norm(), std::atan2(c.y(), c.x()));
            o.R = Eigen::Vector2d(0.01, 0.0003).asDiagonal();
            zs.push_back({k, o});
            const auto p = f.predict(k, rbModel, {}, o.R);
            ms.push_back({p, innovation(rbModel, o.z, p.z_hat), o.R});
        }
        const Eigen::VectorXd x0 = f.x();
        const Eigen::MatrixXd P0 = f.P();
        f.updateIterated(ms, rbModel, {}, iterations);
        *gradient = mapGradient(f, x0, P0, Pose3::Identity(), rbModel, {}, zs);
        EXPECT_GT(minEigen(f.P()), 0.0);
        return std::make_pair(Eigen::VectorXd(f.x()), Eigen::MatrixXd(f.P()));
    };
    double g1 = 0, g10 = 0;
    const auto one = planar(1, &g1);
    const auto ten = planar(10, &g10);
    std::cout << "planar: MAP gradient (relative) " << g1 << " after one linearisation, " << g10
              << " after up to 10; heading " << one.first[2] * 180 / M_PI << " / "
              << ten.first[2] * 180 / M_PI << " deg (truth 20)\n";
    EXPECT_GT(g1, 1e-2);
    EXPECT_LT(g10, 1e-6);
    EXPECT_LT(std::abs(ten.first[2] - 20 * M_PI / 180), std::abs(one.first[2] - 20 * M_PI / 180));
    // One linearisation is update() exactly.
    {
        EkfSlam a(2), b(2);
        for (EkfSlam* f : {&a, &b})
        {
            f->reset(Vec3(1, 2, 0.3), Eigen::Vector3d(0.04, 0.04, 0.01).asDiagonal());
            for (int k = 0; k < 3; ++k)
                f->addLandmark(k, rbModel, rb(4.0 + k, 0.3 * k).z, rb(4.0 + k, 0.3 * k).R, {});
            f->predictIncrement(Vec3(0.5, 0.1, 0.2),
                                Eigen::Vector3d(0.01, 0.01, 0.01).asDiagonal());
        }
        std::vector<EkfSlam::Measurement> ms;
        for (int k = 0; k < 3; ++k)
        {
            const auto o = rb(3.7 + k, 0.1 + 0.3 * k);
            const auto p = a.predict(k, rbModel, {}, o.R);
            ms.push_back({p, innovation(rbModel, o.z, p.z_hat), o.R});
        }
        a.update(ms);
        b.updateIterated(ms, rbModel, {}, 1);
        EXPECT_EQ((a.x() - b.x()).cwiseAbs().maxCoeff(), 0.0);
        EXPECT_EQ((a.P() - b.P()).cwiseAbs().maxCoeff(), 0.0);
        EXPECT_THROW(b.updateIterated(ms, rbModel, {}, 0), std::invalid_argument);
    }
}

TEST(EkfSlamSe3, IteratedUpdateReachesTheMapEstimateOfTheStep)
{
    // A 6-DoF camera whose rotation prior is 10 deg and which is 12 deg off about a tilted axis.
    const auto model = core::ObservationModel::Point3D;
    const mrpt::poses::CPose3D T_rs(0, 0, 0, -M_PI / 2, 0, -M_PI / 2);
    auto run = [&](int iterations, double* gradient, double* rot_err_deg)
    {
        EkfSlam f(3, PoseKind::Se3);
        const Pose3 start = Pose3::Identity();
        f.resetSe3(start, Mat6::Zero());
        std::vector<Vec3> lms;
        for (int k = 0; k < 8; ++k)
            lms.emplace_back(4.0, -2.0 + 0.6 * k, 0.5 + 0.3 * ((k * 5) % 7) - 1.0);
        const Eigen::Matrix3d Rl = Eigen::Vector3d(1e-6, 1e-6, 1e-6).asDiagonal();
        for (size_t k = 0; k < lms.size(); ++k)
            f.addLandmark(static_cast<EkfSlam::Key>(k), model,
                          pointInSensorSe3(start, lms[k], T_rs), Rl, T_rs);
        const double sr = 10 * M_PI / 180;
        f.predictIncrementSe3(
            Vec6::Zero(),
            (Vec6() << 1e-4, 1e-4, 1e-4, sr * sr, sr * sr, sr * sr).finished().asDiagonal());
        Pose3 truth = start;
        truth.linear() = expSO3(12 * M_PI / 180 * Vec3(0.3, 0.5, 0.8).normalized());
        truth.translation() = Vec3(0.05, -0.03, 0.02);
        std::vector<std::pair<EkfSlam::Key, core::LandmarkObservation>> zs;
        std::vector<EkfSlam::Measurement> ms;
        for (size_t k = 0; k < lms.size(); ++k)
        {
            core::LandmarkObservation o;
            o.z = pointInSensorSe3(truth, lms[k], T_rs);
            o.R = Eigen::Vector3d(1e-4, 1e-4, 4e-4).asDiagonal();
            const auto key = static_cast<EkfSlam::Key>(k);
            zs.push_back({key, o});
            const auto p = f.predict(key, model, T_rs, o.R);
            ms.push_back({p, o.z - p.z_hat, o.R});
        }
        const Eigen::VectorXd x0 = f.x();
        const Eigen::MatrixXd P0 = f.P();
        const Pose3 pose0 = f.robotPose();
        f.updateIterated(ms, model, T_rs, iterations);
        *gradient = mapGradient(f, x0, P0, pose0, model, T_rs, zs);
        *rot_err_deg =
            logSO3(f.robotPose().linear().transpose() * truth.linear()).norm() * 180 / M_PI;
        EXPECT_GT(minEigen(f.P()), 0.0);
    };
    double g1 = 0, g10 = 0, e1 = 0, e10 = 0;
    run(1, &g1, &e1);
    run(10, &g10, &e10);
    std::cout << "se3: MAP gradient (relative) " << g1 << " after one linearisation, " << g10
              << " after up to 10; rotation error " << e1 << " / " << e10 << " deg\n";
    EXPECT_GT(g1, 1e-2);
    EXPECT_LT(g10, 1e-6);
    EXPECT_LT(e10, e1);
}

// OC-EKF (jacobians = observability_constrained): without process noise the information along
// the unobservable directions (world translation in x, y and rotation about z, at the prior
// robot position and the landmarks' first estimates) is what the prior had, after any number of
// predictions and updates; the standard EKF, linearising at each newest estimate, gains some.
TEST(EkfSlam, ObservabilityConstrainedFilterGainsNoInformationAlongTheUnobservableDirections)
{
    const auto model = core::ObservationModel::RangeBearing2D;
    const std::vector<Vec2> truth = {{6, -2}, {5, 3}, {9, 1}};
    const Eigen::Matrix2d R = Eigen::Vector2d(0.01, 0.0003).asDiagonal();
    auto observe = [&](const Vec3& pose, const Vec2& l)
    { return rangeBearing(pose, l, Vec3::Zero()); };
    auto directions = [&](const Vec2& robot, const std::vector<Vec2>& lms)
    {
        Eigen::MatrixXd N = Eigen::MatrixXd::Zero(3 + 2 * static_cast<int>(lms.size()), 3);
        N.block<2, 2>(0, 0).setIdentity();
        N.block<2, 1>(0, 2) << -robot.y(), robot.x();
        N(2, 2) = 1;
        for (size_t k = 0; k < lms.size(); ++k)
        {
            N.block<2, 2>(3 + 2 * k, 0).setIdentity();
            N.block<2, 1>(3 + 2 * k, 2) << -lms[k].y(), lms[k].x();
        }
        return N;
    };
    auto run = [&](bool oc)
    {
        EkfSlam f(2);
        f.reset(Vec3::Zero(), Eigen::Vector3d(0.04, 0.04, 0.01).asDiagonal());
        f.setObservabilityConstrained(oc);
        EXPECT_EQ(f.observabilityConstrained(), oc);
        // The robot is not where the filter starts it, so every update moves the estimate.
        Vec3 pose(0.3, -0.2, 0.05);
        std::vector<Vec2> first;
        for (size_t k = 0; k < truth.size(); ++k)
        {
            f.addLandmark(static_cast<EkfSlam::Key>(k), model, observe(pose, truth[k]), R, {});
            first.push_back(f.landmarkMean(static_cast<EkfSlam::Key>(k)));
        }
        const Eigen::MatrixXd N0 = directions(Vec2::Zero(), first);
        const Eigen::Matrix3d I0 = N0.transpose() * Eigen::MatrixXd(f.P()).inverse() * N0;
        // The odometry misses part of the motion and the sensor has noise, so the estimates
        // move from step to step (with exact data they would not, and both filters agree).
        const Vec3 u(0.8, 0.1, 0.15), u_true(0.85, 0.05, 0.18);
        std::mt19937 rng(3);
        std::normal_distribution<double> n01(0.0, 1.0);
        for (int step = 0; step < 6; ++step)
        {
            f.predictIncrement(u, Mat3::Zero());
            pose = composePose(pose, u_true);
            std::vector<EkfSlam::Measurement> ms;
            for (size_t k = 0; k < truth.size(); ++k)
            {
                const auto p = f.predict(static_cast<EkfSlam::Key>(k), model, {}, R);
                const Vec2 z =
                    observe(pose, truth[k]) + Vec2(0.1 * n01(rng), std::sqrt(R(1, 1)) * n01(rng));
                ms.push_back({p, innovation(model, z, p.z_hat), R});
            }
            f.update(ms);
        }
        f.predictIncrement(u, Mat3::Zero());
        EXPECT_EQ(f.observabilityReanchors(), 0u);
        const Eigen::MatrixXd N = directions(f.x().head<2>(), first);
        const Eigen::Matrix3d I = N.transpose() * Eigen::MatrixXd(f.P()).inverse() * N;
        return (I - I0).norm() / I0.norm();
    };
    const double oc = run(true), standard = run(false);
    std::cout << "information change along the unobservable directions: OC-EKF " << oc
              << ", standard EKF " << standard << "\n";
    EXPECT_LT(oc, 1e-6);
    EXPECT_GT(standard, 1e-2);
}

// OC-EKF: a correction far outside the robot's prior (an observation the model does not
// explain, taken in) re-takes the unobservable directions at the corrected estimate, so that
// the next motion Jacobian does not carry it; the filter stays finite and positive definite.
TEST(EkfSlam, ObservabilityConstrainedFilterReanchorsAfterAnOutlyingCorrection)
{
    const auto model = core::ObservationModel::RangeBearing2D;
    EkfSlam f(2);
    f.reset(Vec3::Zero(), Eigen::Vector3d(0.01, 0.01, 0.001).asDiagonal());
    f.setObservabilityConstrained(true);
    f.addLandmark(1, model, rb(8.0, 0.2).z, rb(8.0, 0.2).R, {});
    f.addLandmark(2, model, rb(6.0, -0.4).z, rb(6.0, -0.4).R, {});
    f.predictIncrement(Vec3(0.5, 0, 0), Eigen::Vector3d(0.01, 0.01, 0.001).asDiagonal());
    // Both landmarks seen as if they had jumped 5 m: the update pulls the robot by metres.
    std::vector<EkfSlam::Measurement> ms;
    for (EkfSlam::Key k : {1, 2})
    {
        const auto p = f.predict(k, model, {}, rb(1, 0).R);
        const Eigen::Vector2d z = p.z_hat + Eigen::Vector2d(5.0, 0.0);
        ms.push_back({p, innovation(model, z, p.z_hat), rb(1, 0).R});
    }
    f.update(ms);
    EXPECT_EQ(f.observabilityReanchors(), 1u);
    for (int step = 0; step < 20; ++step)
        f.predictIncrement(Vec3(0.5, 0, 0.05), Eigen::Vector3d(0.01, 0.01, 0.001).asDiagonal());
    EXPECT_TRUE(f.x().allFinite());
    EXPECT_GT(minEigen(f.P()), 0.0);
    EXPECT_LT(f.robotCov().trace(), 10.0);
    // Only the planar pose has it.
    EkfSlam se3(3, PoseKind::Se3);
    EXPECT_THROW(se3.setObservabilityConstrained(true), std::logic_error);
}

TEST(EkfSlam, RemoveLandmarkIsMarginalisation)
{
    EkfSlam f(2);
    f.reset(Vec3(0, 0, 0), Eigen::Vector3d(0.01, 0.01, 0.001).asDiagonal());
    for (int k = 0; k < 4; ++k)
    {
        const auto o = rb(4.0 + k, -0.6 + 0.4 * k);
        f.addLandmark(k, core::ObservationModel::RangeBearing2D, o.z, o.R, {});
    }
    f.predictIncrement(Vec3(0.5, 0.0, 0.05), Eigen::Vector3d(1e-3, 1e-3, 1e-4).asDiagonal());
    std::vector<EkfSlam::Measurement> ms;
    for (int k = 0; k < 4; ++k)
    {
        const auto o = rb(3.6 + k, -0.65 + 0.4 * k);
        auto p = f.predict(k, core::ObservationModel::RangeBearing2D, {}, o.R);
        ms.push_back({p, innovation(core::ObservationModel::RangeBearing2D, o.z, p.z_hat), o.R});
    }
    f.update(ms);
    const Eigen::VectorXd x = f.x();
    const Eigen::MatrixXd P = f.P();
    f.removeLandmark(1);
    // Rows/columns of landmark 1 (offset 5..6) are gone, everything else unchanged.
    std::vector<int> keep = {0, 1, 2, 3, 4, 7, 8, 9, 10};
    ASSERT_EQ(f.stateSize(), 9);
    for (int i = 0; i < 9; ++i)
    {
        EXPECT_DOUBLE_EQ(f.x()[i], x[keep[i]]);
        for (int j = 0; j < 9; ++j) EXPECT_DOUBLE_EQ(f.P()(i, j), P(keep[i], keep[j]));
    }
    EXPECT_EQ(f.slotOf(2), 1u);
    EXPECT_EQ(f.slotOf(3), 2u);
    EXPECT_THROW(f.slotOf(1), std::out_of_range);
}

TEST(EkfSlam, CovarianceStaysSymmetricPositiveDefiniteOverLongRun)
{
    // A robot circling among 30 landmarks for 20000 steps, with wheel odometry (eq. 8).
    std::mt19937 rng(42);
    std::normal_distribution<double> n(0, 1);
    std::vector<Vec2> lms;
    for (int i = 0; i < 30; ++i)
        lms.emplace_back(12 * std::cos(i * 0.21) + 2 * n(rng),
                         12 * std::sin(i * 0.21) + 2 * n(rng));
    EkfSlam f(2);
    f.reset(Vec3(10, 0, M_PI / 2), Mat3::Zero());
    Vec3 truth(10, 0, M_PI / 2);
    const double b = 0.5;
    for (int step = 0; step < 20000; ++step)
    {
        const double dr = 0.105, dl = 0.095;
        truth = wheelMotion(truth, dr, dl, b);
        const double sr = 0.01 * std::sqrt(dr), sl = 0.01 * std::sqrt(dl);
        f.predictWheels(dr + sr * n(rng), dl + sl * n(rng), b,
                        Eigen::Vector2d(sr * sr, sl * sl).asDiagonal());
        std::vector<EkfSlam::Measurement> ms;
        for (size_t i = 0; i < lms.size(); ++i)
        {
            Vec2 z = rangeBearing(truth, lms[i], Vec3::Zero());
            if (z[0] > 8.0 || std::abs(z[1]) > M_PI / 2) continue;
            z += Vec2(0.05 * n(rng), 0.01 * n(rng));
            const Eigen::Matrix2d R = Eigen::Vector2d(0.0025, 0.0001).asDiagonal();
            if (!f.has(static_cast<EkfSlam::Key>(i)))
            {
                f.addLandmark(static_cast<EkfSlam::Key>(i), core::ObservationModel::RangeBearing2D,
                              z, R, {});
                continue;
            }
            auto p = f.predict(static_cast<EkfSlam::Key>(i), core::ObservationModel::RangeBearing2D,
                               {}, R);
            ms.push_back({p, innovation(core::ObservationModel::RangeBearing2D, z, p.z_hat), R});
        }
        f.update(ms);
        ASSERT_NO_THROW(f.checkHealth("test"));
        if (step % 1000 == 999)
        {
            EXPECT_LT((f.P() - f.P().transpose()).cwiseAbs().maxCoeff(), 1e-12) << "step " << step;
            EXPECT_GT(minEigen(f.P()), 0.0) << "step " << step;
        }
    }
    EXPECT_LT((f.robotMean().head<2>() - truth.head<2>()).norm(), 0.5);
}

TEST(EkfSlam, RejectsNonPositiveInnovationCovariance)
{
    EkfSlam f(2);
    f.reset(Vec3::Zero(), Mat3::Zero());
    const auto o = rb(5.0, 0.0);
    f.addLandmark(1, core::ObservationModel::RangeBearing2D, o.z, Eigen::Matrix2d::Zero(), {});
    auto p = f.predict(1, core::ObservationModel::RangeBearing2D, {}, Eigen::Matrix2d::Zero());
    EXPECT_THROW(f.update({{p, Eigen::Vector2d(0.1, 0.0), Eigen::Matrix2d::Zero()}}),
                 NumericalError);
}

TEST(Visibility, RangeBearingLimitsAndMargins)
{
    core::SensorFieldOfView fov;
    fov.min_range_m = 1.0;
    fov.max_range_m = 30.0;
    fov.fov_h_rad = M_PI;                                                // +-90 deg
    VisibilityParams p;                                                  // 3 sigma
    const Eigen::Matrix2d S = Eigen::Vector2d(0.01, 1e-4).asDiagonal();  // 0.1 m, 0.01 rad
    using M = core::ObservationModel;
    EXPECT_TRUE(expectedVisible(M::RangeBearing2D, Eigen::Vector2d(10, 0.0), S, fov, p));
    EXPECT_TRUE(expectedVisible(M::RangeBearing2D, Eigen::Vector2d(29.6, 1.5), S, fov, p));
    EXPECT_FALSE(expectedVisible(M::RangeBearing2D, Eigen::Vector2d(29.8, 0.0), S, fov,
                                 p));  // 3 sigma past max
    EXPECT_FALSE(
        expectedVisible(M::RangeBearing2D, Eigen::Vector2d(1.2, 0.0), S, fov, p));  // near min
    EXPECT_FALSE(
        expectedVisible(M::RangeBearing2D, Eigen::Vector2d(10, 1.55), S, fov, p));  // at the edge
    EXPECT_FALSE(
        expectedVisible(M::RangeBearing2D, Eigen::Vector2d(10, -2.0), S, fov, p));  // behind
    // A larger uncertainty shrinks the expected region.
    const Eigen::Matrix2d S2 = Eigen::Vector2d(1.0, 0.01).asDiagonal();
    EXPECT_FALSE(expectedVisible(M::RangeBearing2D, Eigen::Vector2d(28, 0.0), S2, fov, p));
    EXPECT_FALSE(expectedVisible(M::RangeBearing2D, Eigen::Vector2d(10, 1.3), S2, fov, p));
    // Fixed margins.
    p.sigma_margin = 0;
    p.angle_margin_deg = 10;
    EXPECT_TRUE(expectedVisible(M::RangeBearing2D, Eigen::Vector2d(10, 1.3), S2, fov, p));
    EXPECT_FALSE(expectedVisible(M::RangeBearing2D, Eigen::Vector2d(10, 1.45), S2, fov, p));
    // Noiseless ground-truth test.
    EXPECT_TRUE(insideFieldOfView(M::RangeBearing2D, Eigen::Vector2d(29.9, 1.56), fov));
    EXPECT_FALSE(insideFieldOfView(M::RangeBearing2D, Eigen::Vector2d(29.9, 1.56), fov, 0.5));
}

TEST(Visibility, Point3DFrustumAndDepthRange)
{
    // Optical frame: Z forward. A Kinect-like frustum, 0.5 to 2.5 m reliable depth.
    core::SensorFieldOfView fov;
    fov.min_range_m = 0.5;
    fov.max_range_m = 2.5;
    fov.fov_h_rad = 58.0 * M_PI / 180;
    fov.fov_v_rad = 45.0 * M_PI / 180;
    VisibilityParams p;
    p.sigma_margin = 0;
    using M = core::ObservationModel;
    const Eigen::Matrix3d S = Eigen::Matrix3d::Identity() * 1e-4;
    EXPECT_TRUE(expectedVisible(M::Point3D, Eigen::Vector3d(0, 0, 1.5), S, fov, p));
    EXPECT_FALSE(expectedVisible(M::Point3D, Eigen::Vector3d(0, 0, 3.0), S, fov, p));    // too far
    EXPECT_FALSE(expectedVisible(M::Point3D, Eigen::Vector3d(0, 0, 0.3), S, fov, p));    // too near
    EXPECT_FALSE(expectedVisible(M::Point3D, Eigen::Vector3d(0, 0, -1.5), S, fov, p));   // behind
    EXPECT_TRUE(expectedVisible(M::Point3D, Eigen::Vector3d(0.7, 0, 1.5), S, fov, p));   // 25 deg
    EXPECT_FALSE(expectedVisible(M::Point3D, Eigen::Vector3d(0.9, 0, 1.5), S, fov, p));  // 31 deg
    EXPECT_FALSE(
        expectedVisible(M::Point3D, Eigen::Vector3d(0, 0.7, 1.5), S, fov, p));  // 25 deg up
}

TEST(EkfSlam, BatchAddEqualsOneAtATime)
{
    EkfSlam a(2), b(2);
    const Mat3 P0 = Eigen::Vector3d(0.04, 0.03, 0.01).asDiagonal();
    a.reset(Vec3(1, 2, 0.3), P0);
    b.reset(Vec3(1, 2, 0.3), P0);
    const auto first = rb(2.0, 0.1);
    a.addLandmark(0, core::ObservationModel::RangeBearing2D, first.z, first.R, {});
    b.addLandmark(0, core::ObservationModel::RangeBearing2D, first.z, first.R, {});
    std::vector<EkfSlam::NewLandmark> batch;
    for (int k = 1; k <= 3; ++k)
    {
        const auto o = rb(3.0 + k, -0.5 + 0.3 * k);
        a.addLandmark(k, core::ObservationModel::RangeBearing2D, o.z, o.R, {});
        batch.push_back({k, o.z, o.R});
    }
    b.addLandmarks(batch, core::ObservationModel::RangeBearing2D, {});
    ASSERT_EQ(a.stateSize(), b.stateSize());
    EXPECT_LT((a.x() - b.x()).cwiseAbs().maxCoeff(), 1e-12);
    EXPECT_LT((a.P() - b.P()).cwiseAbs().maxCoeff(), 1e-12);
    EXPECT_EQ(a.keys(), b.keys());
    EXPECT_THROW(b.addLandmarks(batch, core::ObservationModel::RangeBearing2D, {}),
                 std::logic_error);
}

TEST(EkfSlam, BatchRemoveEqualsOneAtATime)
{
    EkfSlam a(2), b(2);
    const Mat3 P0 = Eigen::Vector3d(0.04, 0.03, 0.01).asDiagonal();
    a.reset(Vec3(0.5, -1, 0.2), P0);
    b.reset(Vec3(0.5, -1, 0.2), P0);
    for (int k = 0; k < 6; ++k)
    {
        const auto o = rb(2.5 + 0.5 * k, -0.7 + 0.25 * k);
        a.addLandmark(k, core::ObservationModel::RangeBearing2D, o.z, o.R, {});
        b.addLandmark(k, core::ObservationModel::RangeBearing2D, o.z, o.R, {});
    }
    a.predictIncrement(Vec3(0.3, 0.0, 0.02), Eigen::Vector3d(1e-3, 1e-3, 1e-4).asDiagonal());
    b.predictIncrement(Vec3(0.3, 0.0, 0.02), Eigen::Vector3d(1e-3, 1e-3, 1e-4).asDiagonal());
    for (EkfSlam::Key k : {4, 1, 2}) a.removeLandmark(k);
    b.removeLandmarks({4, 1, 2});  // any order
    ASSERT_EQ(a.stateSize(), b.stateSize());
    EXPECT_EQ(a.x(), b.x());
    EXPECT_EQ(a.P(), b.P());
    EXPECT_EQ(a.keys(), b.keys());
    EXPECT_EQ(b.slotOf(5), 2u);
    EXPECT_THROW(b.slotOf(4), std::out_of_range);
    b.removeLandmarks({});
    EXPECT_EQ(a.stateSize(), b.stateSize());
}

// The covariance lives in a buffer with spare capacity (EkfSlam.h): adding writes only the new
// rows and columns, removing compacts in place. Over several buffer growths, with random adds,
// removals (first, middle, last and runs of slots) and joint updates, the filter must equal a
// dense textbook EKF, the kept block must not move (exactly), and removal must be exact
// selection of rows and columns.
TEST(EkfSlam, InPlaceStorageMatchesDenseReference)
{
    using M = core::ObservationModel;
    const mrpt::poses::CPose3D T_rs(0.1, 0.0, 0.5, -M_PI / 2, 0, -M_PI / 2);  // optical frame
    std::mt19937 rng(7);
    std::uniform_real_distribution<double> u(0, 1);
    std::normal_distribution<double> nz(0, 1);
    EkfSlam f(3);
    const Mat3 P0 = Eigen::Vector3d(0.01, 0.02, 0.003).asDiagonal();
    f.reset(Vec3(0.2, -0.1, 0.3), P0);
    const Eigen::Index cap0 = f.capacity();
    Eigen::VectorXd x_ref = f.x();
    Eigen::MatrixXd P_ref = P0;
    std::vector<EkfSlam::Key> keys_ref;
    const Eigen::Matrix3d R = Eigen::Vector3d(4e-4, 4e-4, 9e-4).asDiagonal();
    EkfSlam::Key next = 0;
    auto near = [](const Eigen::MatrixXd& a, const Eigen::MatrixXd& b)
    { return (a - b).cwiseAbs().maxCoeff() <= 1e-9 * std::max(1.0, b.cwiseAbs().maxCoeff()); };
    for (int round = 0; round < 14; ++round)
    {
        // Add a batch (or one) of landmarks.
        const int k = round % 3 == 2 ? 1 : 25;
        std::vector<EkfSlam::NewLandmark> batch;
        for (int a = 0; a < k; ++a)
        {
            const Eigen::Vector3d z(-0.8 + 1.6 * u(rng), -0.6 + 1.2 * u(rng), 0.8 + 2.5 * u(rng));
            batch.push_back({next++, z, R});
        }
        const Eigen::MatrixXd P_before = f.P();
        const Eigen::Index n = P_ref.rows();
        Eigen::MatrixXd G(3 * k, n);
        G.setZero();
        Eigen::MatrixXd noise = Eigen::MatrixXd::Zero(3 * k, 3 * k);
        Eigen::VectorXd l_new(3 * k);
        for (int a = 0; a < k; ++a)
        {
            Eigen::MatrixXd G_x, G_z;
            l_new.segment(3 * a, 3) =
                inverseObservation(M::Point3D, x_ref.head<3>(), batch[a].z, T_rs, &G_x, &G_z);
            G.block(3 * a, 0, 3, 3) = G_x;
            noise.block(3 * a, 3 * a, 3, 3) = G_z * R * G_z.transpose();
        }
        if (k == 1)
            f.addLandmark(batch[0].key, M::Point3D, batch[0].z, R, T_rs);
        else
            f.addLandmarks(batch, M::Point3D, T_rs);
        Eigen::MatrixXd P_grown(n + 3 * k, n + 3 * k);
        P_grown.topLeftCorner(n, n) = P_ref;
        P_grown.bottomLeftCorner(3 * k, n) = G * P_ref;
        P_grown.topRightCorner(n, 3 * k) = (G * P_ref).transpose();
        P_grown.bottomRightCorner(3 * k, 3 * k) = G * P_ref * G.transpose() + noise;
        P_ref = P_grown;
        x_ref.conservativeResize(n + 3 * k);
        x_ref.tail(3 * k) = l_new;
        for (const auto& b : batch) keys_ref.push_back(b.key);
        ASSERT_EQ(f.stateSize(), P_ref.rows());
        EXPECT_EQ(Eigen::MatrixXd(f.P().topLeftCorner(n, n)), P_before) << "round " << round;
        EXPECT_TRUE(near(f.P(), P_ref)) << "round " << round;
        EXPECT_TRUE(near(f.x(), x_ref)) << "round " << round;

        // Predict and update with every landmark in front of the camera (dense reference).
        const Vec3 u_odo(0.05, 0.01, 0.02);
        const Mat3 Q_u = Eigen::Vector3d(1e-4, 1e-4, 1e-5).asDiagonal();
        f.predictIncrement(u_odo, Q_u);
        Mat3 F_x, F_u;
        x_ref.head<3>() = composePose(x_ref.head<3>(), u_odo, &F_x, &F_u);
        P_ref.topRows(3) = (F_x * P_ref.topRows(3)).eval();  // F P F^T, F = diag(F_x, I)
        P_ref.leftCols(3) = (P_ref.leftCols(3) * F_x.transpose()).eval();
        P_ref.topLeftCorner<3, 3>() += F_u * Q_u * F_u.transpose();
        std::vector<EkfSlam::Measurement> ms;
        Eigen::MatrixXd H(0, P_ref.rows());
        Eigen::VectorXd nu_all(0);
        for (size_t s = 0; s < keys_ref.size() && ms.size() < 30; s += 2)
        {
            auto p = f.predict(keys_ref[s], M::Point3D, T_rs, R);
            if (p.z_hat[2] < 0.3) continue;
            const Eigen::Vector3d nu(0.02 * nz(rng), 0.02 * nz(rng), 0.03 * nz(rng));
            H.conservativeResize(H.rows() + 3, Eigen::NoChange);
            H.bottomRows(3).setZero();
            H.bottomRows(3).leftCols(3) = p.H_x;
            H.bottomRows(3).middleCols(f.landmarkOffset(s), 3) = p.H_l;
            nu_all.conservativeResize(nu_all.size() + 3);
            nu_all.tail(3) = nu;
            ms.push_back({p, nu, R});
        }
        ASSERT_FALSE(ms.empty());
        f.update(ms);
        const Eigen::Index m = H.rows();
        Eigen::MatrixXd R_all = Eigen::MatrixXd::Zero(m, m);
        for (Eigen::Index i = 0; i < m; i += 3) R_all.block(i, i, 3, 3) = R;
        const Eigen::MatrixXd S = H * P_ref * H.transpose() + R_all;
        const Eigen::MatrixXd K = P_ref * H.transpose() * S.inverse();
        x_ref += K * nu_all;
        x_ref[2] = wrapAngle(x_ref[2]);
        P_ref = P_ref - K * S * K.transpose();
        P_ref = (0.5 * (P_ref + P_ref.transpose())).eval();
        EXPECT_TRUE(near(f.P(), P_ref)) << "round " << round;
        EXPECT_TRUE(near(f.x(), x_ref)) << "round " << round;
        EXPECT_EQ(f.P(), f.P().transpose()) << "round " << round;
        ASSERT_NO_THROW(f.checkHealth("test"));

        // Remove: the first landmark, a run in the middle, the last one (some rounds), or one.
        std::vector<size_t> drop_slots;
        const size_t L = keys_ref.size();
        if (round % 4 == 3)
            drop_slots = {L / 2};
        else
        {
            drop_slots = {0, L / 3, L / 3 + 1, L / 3 + 2, L / 2 + 3};
            if (round % 2 == 0) drop_slots.push_back(L - 1);
        }
        std::vector<EkfSlam::Key> drop_keys;
        std::vector<bool> drop(L, false);
        for (size_t s : drop_slots) drop[s] = true, drop_keys.push_back(keys_ref[s]);
        std::vector<Eigen::Index> idx = {0, 1, 2};
        std::vector<EkfSlam::Key> kept;
        for (size_t s = 0; s < L; ++s)
            if (!drop[s])
            {
                kept.push_back(keys_ref[s]);
                for (Eigen::Index d = 0; d < 3; ++d) idx.push_back(f.landmarkOffset(s) + d);
            }
        const Eigen::MatrixXd P_full = f.P();
        const Eigen::VectorXd x_full = f.x();
        if (drop_keys.size() == 1)
            f.removeLandmark(drop_keys[0]);
        else
            f.removeLandmarks(drop_keys);
        const Eigen::Index m2 = static_cast<Eigen::Index>(idx.size());
        ASSERT_EQ(f.stateSize(), m2);
        Eigen::MatrixXd P_sel(m2, m2);
        Eigen::VectorXd x_sel(m2);
        for (Eigen::Index c = 0; c < m2; ++c)
        {
            x_sel[c] = x_full[idx[c]];
            for (Eigen::Index r = 0; r < m2; ++r) P_sel(r, c) = P_full(idx[r], idx[c]);
        }
        EXPECT_EQ(Eigen::MatrixXd(f.P()), P_sel) << "round " << round;
        EXPECT_EQ(f.x(), x_sel) << "round " << round;
        EXPECT_EQ(f.keys(), kept);
        for (size_t s = 0; s < kept.size(); ++s) EXPECT_EQ(f.slotOf(kept[s]), s);
        keys_ref = kept;
        x_ref = x_sel;
        P_ref = P_sel;
    }
    EXPECT_GT(f.numLandmarks(), 150u);
    EXPECT_GT(f.capacity(), cap0);  // grew at least once
    // reset keeps the buffer but starts over.
    f.reset(Vec3::Zero(), P0);
    EXPECT_EQ(f.stateSize(), 3);
    EXPECT_EQ(Eigen::MatrixXd(f.P()), Eigen::MatrixXd(P0));
}

namespace
{
/// A hand-held camera (issue 13): a loop of radius 2 m with +-15 deg roll and pitch and
/// +-0.3 m height, 6-DoF increments with noise, 3-D points seen in a frustum.
struct HandHeldRun
{
    std::vector<double> nees;  ///< pose NEES (6 DoF) per step
    double final_position_error_m = 0;
    double dead_reckoning_error_m = 0;  ///< the increments chained, no landmarks
    double min_eigen = 1;
    double max_asymmetry = 0;
};

Pose3 handHeldPose(int step, int steps)
{
    const double s = 2 * M_PI * step / steps;
    Pose3 T = Pose3::Identity();
    T.translation() = Vec3(2 * std::cos(s), 2 * std::sin(s), 1.2 + 0.3 * std::sin(3 * s));
    const Eigen::Matrix3d yaw = Eigen::AngleAxisd(s + M_PI / 2, Vec3::UnitZ()).toRotationMatrix();
    const double roll = 15 * M_PI / 180 * std::sin(2 * s),
                 pitch = 15 * M_PI / 180 * std::cos(5 * s);
    T.linear() = yaw * Eigen::AngleAxisd(pitch, Vec3::UnitY()).toRotationMatrix() *
                 Eigen::AngleAxisd(roll, Vec3::UnitX()).toRotationMatrix();
    return T;
}

HandHeldRun runHandHeld(unsigned seed, int steps)
{
    std::mt19937 rng(seed);
    std::normal_distribution<double> n(0, 1);
    std::uniform_real_distribution<double> un(-1, 1);
    // Points on the walls, floor and ceiling of a 10 x 10 x 3 m room around the loop.
    std::vector<Vec3> lms;
    for (int i = 0; i < 120; ++i)
    {
        const double a = un(rng) * M_PI, h = 1.5 + 1.5 * un(rng);
        lms.emplace_back(5 * std::cos(a), 5 * std::sin(a), h);
    }
    // Camera optical frame (Z forward) on a robot frame with X forward.
    const mrpt::poses::CPose3D T_rs(0, 0, 0, -M_PI / 2, 0, -M_PI / 2);
    const double st = 0.01, sphi = 0.5 * M_PI / 180;
    const Mat6 Q = (Vec6() << st * st, st * st, st * st, sphi * sphi, sphi * sphi, sphi * sphi)
                       .finished()
                       .asDiagonal();
    const Eigen::Matrix3d R = Eigen::Vector3d(1e-4, 1e-4, 4e-4).asDiagonal();
    EkfSlam f(3, PoseKind::Se3);
    Pose3 truth = handHeldPose(0, steps);
    f.resetSe3(truth, Mat6::Zero());
    HandHeldRun out;
    Pose3 dead = truth;
    for (int k = 1; k <= steps; ++k)
    {
        const Pose3 next = handHeldPose(k, steps);
        // The true increment, then its noisy reading: e_t added, e_phi on the right.
        const Pose3 inc = truth.inverse() * next;
        Vec6 u;
        u.head<3>() = inc.translation() + st * Vec3(n(rng), n(rng), n(rng));
        u.tail<3>() = logSO3(inc.linear() * expSO3(sphi * Vec3(n(rng), n(rng), n(rng))));
        truth = next;
        dead = composeSe3(dead, u);
        f.predictIncrementSe3(u, Q);
        std::vector<EkfSlam::Measurement> ms;
        for (size_t i = 0; i < lms.size(); ++i)
        {
            const Vec3 c = pointInSensorSe3(truth, lms[i], T_rs);
            if (c.z() < 0.3 || c.z() > 6 || std::abs(c.x()) > 0.6 * c.z() ||
                std::abs(c.y()) > 0.45 * c.z())
                continue;
            const Vec3 z = c + Vec3(0.01 * n(rng), 0.01 * n(rng), 0.02 * n(rng));
            const auto key = static_cast<EkfSlam::Key>(i);
            if (!f.has(key))
            {
                f.addLandmark(key, core::ObservationModel::Point3D, z, R, T_rs);
                continue;
            }
            auto p = f.predict(key, core::ObservationModel::Point3D, T_rs, R);
            ms.push_back({p, z - p.z_hat, R});
        }
        f.update(ms);
        f.checkHealth("hand-held");
        const Vec6 e = localSe3(f.robotPose(), truth);
        out.nees.push_back(e.dot(f.robotCovariance().ldlt().solve(e)));
        if (k % 100 == 0)
        {
            out.min_eigen = std::min(out.min_eigen, minEigen(f.P()));
            out.max_asymmetry =
                std::max(out.max_asymmetry, (f.P() - f.P().transpose()).cwiseAbs().maxCoeff());
        }
    }
    out.final_position_error_m = (f.robotPose().translation() - truth.translation()).norm();
    out.dead_reckoning_error_m = (dead.translation() - truth.translation()).norm();
    return out;
}
}  // namespace

TEST(EkfSlamSe3, HandHeldLoopIsConsistentAndPositiveDefinite)
{
    // 10 Monte Carlo runs of a 300-step hand-held loop. The mean NEES over the runs, per step,
    // is chi-square with 6 x 10 DoF divided by 10: its 95 % band is [4.05, 8.33].
    constexpr int kRuns = 10, kSteps = 300, kEarly = 100;
    std::vector<double> mean(kSteps, 0);
    double worst_final = 0, slam_final = 0, dead_final = 0;
    for (int r = 0; r < kRuns; ++r)
    {
        const HandHeldRun run = runHandHeld(1000 + r, kSteps);
        for (int k = 0; k < kSteps; ++k) mean[k] += run.nees[k] / kRuns;
        worst_final = std::max(worst_final, run.final_position_error_m);
        slam_final += run.final_position_error_m / kRuns;
        dead_final += run.dead_reckoning_error_m / kRuns;
        EXPECT_GT(run.min_eigen, 0.0) << "run " << r;
        EXPECT_LT(run.max_asymmetry, 1e-12) << "run " << r;
    }
    int inside_early = 0;
    double avg_early = 0, avg = 0;
    for (int k = 0; k < kSteps; ++k)
    {
        if (k < kEarly)
        {
            inside_early += (mean[k] >= 4.05 && mean[k] <= 8.33);
            avg_early += mean[k] / kEarly;
        }
        avg += mean[k] / kSteps;
    }
    std::cout << "se3 hand-held loop: mean NEES " << avg_early << " over the first " << kEarly
              << " steps (" << inside_early << " inside the 95 % band), " << avg
              << " over the loop (6 expected); final position error " << slam_final << " m mean, "
              << worst_final << " m worst, against " << dead_final
              << " m for the increments alone\n";
    // Consistent while the map is young; over the loop the EKF's linearisation at changing
    // estimates gains information it does not have (the known EKF-SLAM overconfidence), which
    // is bounded here to a factor of two.
    EXPECT_GE(inside_early, 0.85 * kEarly);
    EXPECT_LT(avg, 2 * 6.0);
    // The map corrects the drift of the increments.
    EXPECT_LT(slam_final, 0.5 * dead_final);
}

TEST(EkfSlamSe3, PlanarOnlyCallsRefuseTheSe3Pose)
{
    EkfSlam f(3, PoseKind::Se3);
    EXPECT_THROW(f.robotMean(), std::logic_error);
    EXPECT_THROW(f.predictIncrement(Vec3::Zero(), Mat3::Zero()), std::logic_error);
    EXPECT_THROW(EkfSlam(2, PoseKind::Se3), std::invalid_argument);
    EkfSlam planar(3);
    EXPECT_THROW(planar.resetSe3(Pose3::Identity(), Mat6::Zero()), std::logic_error);
    EXPECT_EQ(planar.poseDim(), 3);
    EXPECT_EQ(f.poseDim(), 6);
}

TEST(EkfSlamSe3, PredictionWithoutMotionKeepsTheVelocityAndGrowsTheUncertainty)
{
    // A step without a 6-DoF motion (visual odometry failed) after one with: the pose moves on
    // at the last velocity, and the prior's noise grows with the gap; planar odometry alone is
    // composed in the plane with the prior on the other axes.
    EkfSlam f(3, PoseKind::Se3);
    f.resetSe3(Pose3::Identity(), Mat6::Zero());
    Se3Prediction pred;
    pred.configure(0.5, 30);
    core::Step s;
    s.stamp = mrpt::Clock::fromDouble(100.0);
    EXPECT_EQ(pred.predict(f, s), Se3MotionUsed::None);
    s.stamp = mrpt::Clock::fromDouble(100.1);
    s.motion6.valid = true;
    s.motion6.delta << 0.05, 0, 0, 0, 0, 0.02;  // 0.5 m/s forward, turning 0.2 rad/s
    s.motion6.cov = Mat6::Identity() * 1e-8;
    EXPECT_EQ(pred.predict(f, s), Se3MotionUsed::Motion6);
    const Pose3 after_vo = f.robotPose();
    const double var_vo = f.robotCovariance()(0, 0);
    s.stamp = mrpt::Clock::fromDouble(100.3);  // a 0.2 s gap without a motion
    s.motion6 = core::Motion6{};
    EXPECT_EQ(pred.predict(f, s), Se3MotionUsed::Velocity);
    const Vec6 moved = localSe3(after_vo, f.robotPose());
    EXPECT_NEAR(moved.head<3>().norm(), 0.10, 1e-6);  // 0.5 m/s for 0.2 s
    EXPECT_NEAR(moved[5], 0.04, 1e-6);
    const double s_prior = 0.5 * 0.2;  // se3_prior_std_m_per_s times the gap
    EXPECT_NEAR(f.robotCovariance()(0, 0) - var_vo, s_prior * s_prior, 1e-9);
    // Planar odometry only: its own covariance in the plane, the prior's on z.
    core::Motion m;
    m.delta = Vec3(0.1, 0, 0);
    m.cov = Eigen::Vector3d(1e-6, 1e-6, 1e-6).asDiagonal();
    s.motions = {m};
    s.stamp = mrpt::Clock::fromDouble(100.4);
    const double var_z = f.robotCovariance()(2, 2);
    EXPECT_EQ(pred.predict(f, s), Se3MotionUsed::Planar);
    // At least the prior's (0.5 m/s for 0.1 s) on z; more through the pitch uncertainty times
    // the 10 cm travelled. The pose stays level, at z = 0: the odometry says nothing of z.
    EXPECT_GE(f.robotCovariance()(2, 2) - var_z, 0.05 * 0.05 - 1e-12);
    EXPECT_NEAR(f.robotPose().translation().z(), 0.0, 1e-12);
}
