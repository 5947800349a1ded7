#pragma once
/// \file GroundPlane.h
/// The floor under a 6-DoF pose (issue 13). The planar robot's world has the floor at z = 0;
/// under pose = se3 the world is the first camera pose's, tilted however the camera was held,
/// so "on the floor" (ChangeDetection.h, onFloor) needs the floor found in the data: the plane
/// that most of the map's landmarks lie on, facing up from the carrier (within kMaxTiltDeg of
/// its z axis: a camera held no more than that from upright), below the camera, with no more
/// than kMaxBelowShare of the landmarks under it (the floor is the lowest surface). Until one
/// is found nothing is on the floor, and the floor test is off.

#include <dekf/backend/EkfSlam.h>

#include <Eigen/Core>
#include <cstdint>

namespace dekf::backend
{
class GroundPlane
{
   public:
    /// Least landmarks a floor must hold, and their least share of the main filter's.
    static constexpr size_t kMinInliers = 20;
    static constexpr double kMinShare = 0.1;
    /// Largest angle between the plane's normal and the carrier's z axis.
    static constexpr double kMaxTiltDeg = 45;
    /// Largest share of landmarks below the plane (beyond their own gate).
    static constexpr double kMaxBelowShare = 0.05;
    /// Three-point hypotheses per estimate.
    static constexpr int kIterations = 100;

    /// Re-estimates the plane from the main filter's landmarks (inside gate2, chi-square with
    /// 1 DoF, of their variance along the normal); the previous plane is the first hypothesis.
    /// Deterministic: hypotheses drawn from `seed`.
    void estimate(const EkfSlam& main, double gate2, uint64_t seed);
    void reset() { known_ = false; }

    bool known() const { return known_; }
    /// Signed height of l above the plane and its variance (n^T P n); NaN when unknown.
    std::pair<double, double> height(const Eigen::Vector3d& l, const Eigen::Matrix3d& P) const;
    const Eigen::Vector3d& normal() const { return n_; }
    double offset() const { return d_; }
    size_t inliers() const { return inliers_; }

   private:
    bool known_ = false;
    Eigen::Vector3d n_ = Eigen::Vector3d::UnitZ();  ///< up
    double d_ = 0;                                  ///< height = n . p + d
    size_t inliers_ = 0;
};

}  // namespace dekf::backend
