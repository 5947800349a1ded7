#include <dekf/backend/Visibility.h>

#include <cmath>

namespace dekf::backend
{
void VisibilityParams::load(const core::Config& cfg, const std::string& section)
{
    cfg.read(section, "visibility_sigma_margin", sigma_margin);
    cfg.read(section, "visibility_range_margin_m", range_margin_m);
    cfg.read(section, "visibility_angle_margin_deg", angle_margin_deg);
    core::checkNonNegative(cfg, section, "visibility_sigma_margin", sigma_margin);
    core::checkNonNegative(cfg, section, "visibility_range_margin_m", range_margin_m);
    core::checkRange(cfg, section, "visibility_angle_margin_deg", angle_margin_deg, 0.0, 90.0);
}

namespace
{
struct Polar
{
    double range, h, v;        // range (or depth), horizontal and vertical angles
    double s_range, s_h, s_v;  // their standard deviations
};

Polar toPolar(core::ObservationModel model, const Eigen::VectorXd& z, const Eigen::MatrixXd* S)
{
    Polar p{};
    if (model == core::ObservationModel::RangeBearing2D)
    {
        p.range = z[0];
        p.h = z[1];
        p.v = 0;
        if (S)
        {
            p.s_range = std::sqrt(std::max(0.0, (*S)(0, 0)));
            p.s_h = std::sqrt(std::max(0.0, (*S)(1, 1)));
        }
        return p;
    }
    p.range = z[2];
    p.h = std::atan2(z[0], z[2]);
    p.v = std::atan2(z[1], z[2]);
    if (S)
    {
        const double depth = std::max(std::abs(z[2]), 1e-6);
        p.s_range = std::sqrt(std::max(0.0, (*S)(2, 2)));
        p.s_h = std::sqrt(std::max(0.0, (*S)(0, 0))) / depth;
        p.s_v = std::sqrt(std::max(0.0, (*S)(1, 1))) / depth;
    }
    return p;
}

bool inside(core::ObservationModel model, const Polar& p, const core::SensorFieldOfView& fov,
            double k, double range_margin, double angle_margin)
{
    const double dr = k * p.s_range + range_margin;
    if (p.range - dr < fov.min_range_m || p.range + dr > fov.max_range_m) return false;
    if (fov.fov_h_rad < 2 * M_PI && std::abs(p.h) + k * p.s_h + angle_margin > 0.5 * fov.fov_h_rad)
        return false;
    if (model == core::ObservationModel::Point3D &&
        std::abs(p.v) + k * p.s_v + angle_margin > 0.5 * fov.fov_v_rad)
        return false;
    return true;
}
}  // namespace

bool expectedVisible(core::ObservationModel model, const Eigen::VectorXd& z_hat,
                     const Eigen::MatrixXd& S, const core::SensorFieldOfView& fov,
                     const VisibilityParams& p)
{
    return inside(model, toPolar(model, z_hat, &S), fov, p.sigma_margin, p.range_margin_m,
                  p.angle_margin_deg * M_PI / 180.0);
}

bool insideFieldOfView(core::ObservationModel model, const Eigen::VectorXd& z,
                       const core::SensorFieldOfView& fov, double range_margin_m,
                       double angle_margin_rad)
{
    return inside(model, toPolar(model, z, nullptr), fov, 0.0, range_margin_m, angle_margin_rad);
}

}  // namespace dekf::backend
