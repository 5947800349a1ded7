#pragma once
/// \file Visibility.h
/// The visibility model that defines the expected set Z^e_t (method.md section 3): a landmark is
/// expected when its predicted observation lies inside the sensor's range limits and field of
/// view, shrunk by a margin of `sigma_margin` standard deviations of the predicted observation
/// plus fixed margins. Landmarks near the border are thus neither expected nor penalised.

#include <dekf/core/Config.h>
#include <dekf/core/Types.h>

#include <Eigen/Core>

namespace dekf::backend
{
struct VisibilityParams
{
    /// Standard deviations of the predicted observation kept away from every border.
    double sigma_margin = 3.0;
    /// Fixed margin inside the range limits, metres.
    double range_margin_m = 0.0;
    /// Fixed margin inside the field of view, degrees.
    double angle_margin_deg = 0.0;

    void load(const core::Config& cfg, const std::string& section);
};

/// True when the landmark predicted at z_hat (with covariance S) should be seen by the sensor.
/// For RangeBearing2D z_hat = (range, bearing). For Point3D z_hat is in the optical frame of the
/// sensor (Z forward, X right, Y down): range is the depth z, angles atan2(x, z), atan2(y, z).
bool expectedVisible(core::ObservationModel model, const Eigen::VectorXd& z_hat,
                     const Eigen::MatrixXd& S, const core::SensorFieldOfView& fov,
                     const VisibilityParams& p);

/// The same test on a noiseless position (no sigma margin): for ground-truth visibility.
bool insideFieldOfView(core::ObservationModel model, const Eigen::VectorXd& z,
                       const core::SensorFieldOfView& fov, double range_margin_m = 0.0,
                       double angle_margin_rad = 0.0);

}  // namespace dekf::backend
