#pragma once
/// \file Se3Models.h
/// The 6-DoF robot pose (issue 13, `pose = se3`): motion and point-observation models with
/// their analytic Jacobians, for a hand-held or tilting camera.
///
/// The pose is T_world_robot = (R, t). The filter holds its error state, not Euler angles:
///
///     delta = (delta_t, delta_theta),  t_true = t + delta_t,  R_true = R Exp(delta_theta)
///
/// delta_t in the world frame (additive), delta_theta a rotation vector in the robot frame
/// (right perturbation). After each update the filter folds delta into (R, t) and sets it back
/// to zero (resetJacobianSe3 carries the covariance), so delta stays small and no parameterisation
/// has a singularity.
///
/// An increment u = (d_t, d_phi) is the motion in the frame of the earlier pose: t' = t + R d_t,
/// R' = R Exp(d_phi). Its covariance is over the same kind of error: d_t_true = d_t + e_t,
/// Exp(d_phi_true) = Exp(d_phi) Exp(e_phi).
///
/// Jacobians are named as in Models.h (F_x, F_u, H_x, H_l, G_x, G_z), always with respect to
/// the error states; test/backend/test_se3_models.cpp checks each against central differences
/// taken through the same perturbations.

#include <dekf/backend/Models.h>
#include <dekf/core/SO3.h>
#include <mrpt/poses/CPose3D.h>

#include <Eigen/Geometry>

namespace dekf::backend
{
using core::expSO3;
using core::logSO3;
using core::skew;
using Pose3 = Eigen::Isometry3d;
using Vec6 = Eigen::Matrix<double, 6, 1>;
using Mat6 = Eigen::Matrix<double, 6, 6>;
using Mat36 = Eigen::Matrix<double, 3, 6>;

/// Size of the se3 error state (delta_t, delta_theta).
constexpr int kPoseDimSe3 = 6;

/// `[backend] pose`: the paper's planar robot (x, y, theta), or a full 6-DoF pose.
enum class PoseKind
{
    Planar,
    Se3
};
/// Rows of the robot in the filter state: 3 (planar) or 6 (se3 error state).
constexpr int poseDim(PoseKind k)
{
    return k == PoseKind::Planar ? kPoseDim : kPoseDimSe3;
}

/// (R, t) (+) delta: t + delta_t, R Exp(delta_theta).
Pose3 retractSe3(const Pose3& x, const Vec6& delta);
/// The delta with retractSe3(a, delta) == b.
Vec6 localSe3(const Pose3& a, const Pose3& b);
/// Jacobian of the error after folding `delta` into the pose (the reset of an error-state
/// filter): identity on delta_t, I - [delta_theta]x / 2 on delta_theta (first order).
Mat6 resetJacobianSe3(const Vec6& delta);
/// Right Jacobian of SO(3): Exp(phi + e) = Exp(phi) Exp(J_r(phi) e) to first order in e.
Mat3 rightJacobianSO3(const Vec3& phi);

/// The planar pose (x, y, theta) as a 6-DoF pose (z = 0, roll = pitch = 0).
Pose3 poseFromPlanar(const Vec3& x);
/// A 6-DoF pose's place in the plane and heading (x, y, yaw of its x axis).
Vec3 planarFromPose(const Pose3& T);
/// A CPose3D as a Pose3.
Pose3 toPose3(const mrpt::poses::CPose3D& p);

/// x (+) u with u = (d_t, d_phi) in the frame of x. F_x = d/d delta (6x6), F_u = d/d e (6x6).
Pose3 composeSe3(const Pose3& x, const Vec6& u, Mat6* F_x = nullptr, Mat6* F_u = nullptr);

/// A world point in the frame of a sensor mounted at T_robot_sensor on a robot at pose x.
/// H_x: 3x6 (error state), H_l: 3x3.
Vec3 pointInSensorSe3(const Pose3& x, const Vec3& p_world,
                      const mrpt::poses::CPose3D& T_robot_sensor, Mat36* H_x = nullptr,
                      Mat3* H_l = nullptr);
/// Inverse of pointInSensorSe3: the world point of a sensor-frame point z. G_x: 3x6, G_z: 3x3.
Vec3 pointInSensorSe3Inverse(const Pose3& x, const Vec3& z,
                             const mrpt::poses::CPose3D& T_robot_sensor, Mat36* G_x = nullptr,
                             Mat3* G_z = nullptr);

/// The generic fronts of Models.h for a 6-DoF pose: 3-D points only (std::invalid_argument for
/// another model). H_x, G_x: 3x6.
Eigen::VectorXd predictObservationSe3(core::ObservationModel m, const Pose3& x,
                                      const Eigen::VectorXd& l,
                                      const mrpt::poses::CPose3D& T_robot_sensor,
                                      Eigen::MatrixXd* H_x, Eigen::MatrixXd* H_l);
Eigen::VectorXd inverseObservationSe3(core::ObservationModel m, const Pose3& x,
                                      const Eigen::VectorXd& z,
                                      const mrpt::poses::CPose3D& T_robot_sensor,
                                      Eigen::MatrixXd* G_x, Eigen::MatrixXd* G_z);

}  // namespace dekf::backend
