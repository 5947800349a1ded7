#pragma once
/// \file Models.h
/// Motion and observation models of the EKF with their analytic Jacobians.
///
/// Robot state: planar pose x = (x_m, y_m, theta_rad) in the world frame (kPoseDim = 3).
/// Landmarks: 2D points (range-bearing worlds) or 3D points (RGB-D), world frame.
/// Jacobians are named H_x (w.r.t. the robot pose), H_l (w.r.t. the landmark), F_x and F_u
/// (motion), G_x and G_z (inverse observation model). Each is checked against numerical
/// differentiation in test/backend/test_models.cpp.

#include <dekf/core/Types.h>
#include <mrpt/poses/CPose3D.h>

#include <Eigen/Core>

namespace dekf::backend
{
constexpr int kPoseDim = 3;

using Vec2 = Eigen::Vector2d;
using Vec3 = Eigen::Vector3d;
using Mat2 = Eigen::Matrix2d;
using Mat3 = Eigen::Matrix3d;
using Mat23 = Eigen::Matrix<double, 2, 3>;
using Mat32 = Eigen::Matrix<double, 3, 2>;

/// Wraps an angle to (-pi, pi].
double wrapAngle(double a);

/// Pose composition x (+) u, with u = (dx, dy, dtheta) in the frame of x (odometry increment).
/// F_x = d(x (+) u)/dx (3x3), F_u = d(x (+) u)/du (3x3).
Vec3 composePose(const Vec3& x, const Vec3& u, Mat3* F_x = nullptr, Mat3* F_u = nullptr);

/// Differential drive from wheel travel (method.md section 4, eq. 8): right and left wheel
/// travel ds_r, ds_l in metres, wheel base b. F_x (3x3), F_w = d/d(ds_r, ds_l) (3x2).
Vec3 wheelMotion(const Vec3& x, double ds_r, double ds_l, double b, Mat3* F_x = nullptr,
                 Mat32* F_w = nullptr);

/// The pose increment (in the frame of the start pose) equal to the wheel motion from the
/// origin, for reporting: u such that origin (+) u = wheelMotion(origin, ...).
Vec3 wheelIncrement(double ds_r, double ds_l, double b);

/// Planar sensor pose on the robot (x, y, yaw) taken from a 3D mounting pose.
Vec3 planarSensorPose(const mrpt::poses::CPose3D& T_robot_sensor);

/// Range-bearing of a planar landmark l_world seen by a sensor at planar pose s on the robot.
/// z = (range, bearing). H_x: 2x3, H_l: 2x2.
Vec2 rangeBearing(const Vec3& x, const Vec2& l_world, const Vec3& s, Mat23* H_x = nullptr,
                  Mat2* H_l = nullptr);

/// Inverse of rangeBearing: the landmark from the robot pose and z. G_x: 2x3, G_z: 2x2.
Vec2 rangeBearingInverse(const Vec3& x, const Vec2& z, const Vec3& s, Mat23* G_x = nullptr,
                         Mat2* G_z = nullptr);

/// A 3D world point p_world in the sensor frame of a planar robot x; the sensor is mounted at
/// T_robot_sensor (any 3D pose; for cameras the optical frame, Z forward). H_x: 3x3, H_l: 3x3.
Vec3 pointInSensor(const Vec3& x, const Vec3& p_world, const mrpt::poses::CPose3D& T_robot_sensor,
                   Mat3* H_x = nullptr, Mat3* H_l = nullptr);

/// Inverse of pointInSensor. G_x: 3x3, G_z: 3x3.
Vec3 pointInSensorInverse(const Vec3& x, const Vec3& z, const mrpt::poses::CPose3D& T_robot_sensor,
                          Mat3* G_x = nullptr, Mat3* G_z = nullptr);

/// Dimension of the landmark for an observation model (2 or 3).
int landmarkDim(core::ObservationModel m);

/// Generic front for the EKF: predicted observation of landmark l (size landmarkDim) with
/// H_x (d x 3) and H_l (d x d), and the inverse model.
Eigen::VectorXd predictObservation(core::ObservationModel m, const Vec3& x,
                                   const Eigen::VectorXd& l,
                                   const mrpt::poses::CPose3D& T_robot_sensor, Eigen::MatrixXd* H_x,
                                   Eigen::MatrixXd* H_l);
Eigen::VectorXd inverseObservation(core::ObservationModel m, const Vec3& x,
                                   const Eigen::VectorXd& z,
                                   const mrpt::poses::CPose3D& T_robot_sensor, Eigen::MatrixXd* G_x,
                                   Eigen::MatrixXd* G_z);
/// z - z_hat, with the bearing component wrapped for range-bearing.
Eigen::VectorXd innovation(core::ObservationModel m, const Eigen::VectorXd& z,
                           const Eigen::VectorXd& z_hat);

}  // namespace dekf::backend
