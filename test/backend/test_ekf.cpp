// Issue 2: the main EKF keeps P symmetric positive definite, marginalises landmarks exactly,
// and the visibility model that defines the expected set behaves as specified.
#include <dekf/backend/EkfSlam.h>
#include <dekf/backend/Visibility.h>
#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>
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
