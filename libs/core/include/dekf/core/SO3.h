#pragma once
/// \file SO3.h
/// Rotation-vector helpers shared by visual odometry (frontend) and the 6-DoF pose (backend).

#include <Eigen/Core>

namespace dekf::core
{
/// [v]x: skew(v) w = v.cross(w).
Eigen::Matrix3d skew(const Eigen::Vector3d& v);
/// SO(3) exponential of a rotation vector (first order below 1e-12 rad).
Eigen::Matrix3d expSO3(const Eigen::Vector3d& w);
/// SO(3) logarithm: the rotation vector of R, angle in [0, pi].
Eigen::Vector3d logSO3(const Eigen::Matrix3d& R);
}  // namespace dekf::core
