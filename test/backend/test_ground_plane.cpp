// Issue 13: under pose = se3 the floor is found in the map (GroundPlane.h), whatever the tilt of
// the world frame the first camera pose defined.
#include <dekf/backend/GroundPlane.h>
#include <dekf/backend/LandmarkMap.h>
#include <gtest/gtest.h>

#include <random>

using namespace dekf;
using namespace dekf::backend;

namespace
{
/// A filter whose world is tilted by 20 deg against the room (as a camera held tilted at the
/// first frame defines it), with landmarks on the floor, on a wall and on a table top.
EkfSlam tiltedRoom(size_t n_floor, unsigned seed, Pose3& T_world_room)
{
    T_world_room = Pose3::Identity();
    T_world_room.linear() = expSO3(Vec3(20 * M_PI / 180, 5 * M_PI / 180, 0.3));
    T_world_room.translation() = Vec3(0.2, -0.1, -1.1);  // the floor 1.1 m below the camera
    EkfSlam f(3, PoseKind::Se3);
    Pose3 cam = T_world_room;
    cam.translation() = T_world_room * Vec3(0, 0, 1.1);
    f.resetSe3(cam, Mat6::Identity() * 1e-8);
    const mrpt::poses::CPose3D T_rs(0, 0, 0, -M_PI / 2, 0, -M_PI / 2);
    std::mt19937 rng(seed);
    std::uniform_real_distribution<double> u(-2, 2);
    const Eigen::Matrix3d R = Eigen::Vector3d(1e-6, 1e-6, 4e-6).asDiagonal();
    EkfSlam::Key k = 0;
    auto add = [&](const Vec3& p_room)
    {
        const Vec3 z = pointInSensorSe3(f.robotPose(), T_world_room * p_room, T_rs);
        f.addLandmark(k++, core::ObservationModel::Point3D, z, R, T_rs);
    };
    for (size_t i = 0; i < n_floor; ++i) add(Vec3(u(rng), u(rng), 0));
    for (int i = 0; i < 30; ++i) add(Vec3(3, u(rng), 1.5 + 0.7 * u(rng)));         // a wall
    for (int i = 0; i < 15; ++i) add(Vec3(1 + 0.2 * u(rng), 0.2 * u(rng), 0.75));  // a table
    return f;
}
}  // namespace

TEST(GroundPlane, FindsTheTiltedFloorUnderTheCamera)
{
    Pose3 T;
    const EkfSlam f = tiltedRoom(60, 1, T);
    GroundPlane g;
    g.estimate(f, 10.83, 7);  // chi-square 1 DoF at 0.999
    ASSERT_TRUE(g.known());
    const Vec3 up = T.linear().col(2);
    EXPECT_GT(g.normal().dot(up), std::cos(0.5 * M_PI / 180));
    EXPECT_GE(g.inliers(), 55u);
    // A point of the floor is at height 0, one 3 cm up is 3 cm up.
    const auto [h0, v0] = g.height(T * Vec3(0.5, 0.5, 0), Eigen::Matrix3d::Zero());
    const auto [h3, v3] = g.height(T * Vec3(0.5, 0.5, 0.03), Eigen::Matrix3d::Zero());
    EXPECT_NEAR(h0, 0, 0.005);
    EXPECT_NEAR(h3, 0.03, 0.005);
}

TEST(GroundPlane, NoFloorFromTooFewLandmarks)
{
    Pose3 T;
    const EkfSlam f = tiltedRoom(5, 2, T);  // the wall has the most, but it is not level
    GroundPlane g;
    g.estimate(f, 10.83, 7);
    EXPECT_FALSE(g.known());
    const auto [h, v] = g.height(Vec3::Zero(), Eigen::Matrix3d::Zero());
    EXPECT_TRUE(std::isnan(h));
}

TEST(GroundPlane, LandmarkMapJudgesTheFloorByThePlaneUnderSe3)
{
    // Planar: the world z. The same landmark is judged by its z there.
    LandmarkMap planar;
    planar.reset(core::ObservationModel::Point3D, Vec3::Zero(), Mat3::Zero());
    BackendParams p;
    p.static_floor_band_m = 0.05;
    const Eigen::Matrix3d P = Eigen::Matrix3d::Identity() * 1e-4;
    EXPECT_TRUE(planar.onFloor(Eigen::Vector3d(1, 1, 0.001), P, p));
    EXPECT_FALSE(planar.onFloor(Eigen::Vector3d(1, 1, 0.2), P, p));
    // Se3 without a plane yet: nothing is on the floor.
    LandmarkMap se3;
    se3.resetSe3(core::ObservationModel::Point3D, Pose3::Identity(), Mat6::Zero());
    EXPECT_FALSE(se3.onFloor(Eigen::Vector3d(1, 1, 0.001), P, p));
}
