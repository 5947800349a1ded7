/// \file RenderParams.cpp
/// [render] section: loading and checks.

#include <dekf/mapping/Render.h>

#include <cmath>
#include <sstream>

namespace dekf::mapping
{
namespace
{
std::string num(double v)
{
    std::ostringstream o;
    o << v;
    return o.str();
}

[[noreturn]] void violates(const std::string& section, const std::string& key, double v,
                           const std::string& rule)
{
    throw core::ConfigError(section + "." + key + " = " + num(v) + " violates " + rule);
}

void checkIn(const std::string& s, const std::string& key, double v, double lo, double hi)
{
    if (!(v >= lo && v <= hi)) violates(s, key, v, num(lo) + " <= " + key + " <= " + num(hi));
}
void checkOpenLow(const std::string& s, const std::string& key, double v, double lo, double hi)
{
    if (!(v > lo && v <= hi)) violates(s, key, v, num(lo) + " < " + key + " <= " + num(hi));
}
}  // namespace

void RenderParams::validate(const std::string& s) const
{
    checkIn(s, "width_px", width_px, 64, 8192);
    checkIn(s, "height_px", height_px, 64, 8192);
    checkOpenLow(s, "point_size_px", point_size_px, 0, 64);
    checkOpenLow(s, "landmark_size_px", landmark_size_px, 0, 64);
    checkIn(s, "topdown_margin_m", topdown_margin_m, 0, 1e4);
    checkIn(s, "topdown_max_z_m", topdown_max_z_m, -1e6, 1e6);
    checkIn(s, "view_azimuth_deg", view_azimuth_deg, -360, 360);
    checkIn(s, "view_elevation_deg", view_elevation_deg, -89, 89);
    if (!(view_fov_deg > 1 && view_fov_deg < 170))
        violates(s, "view_fov_deg", view_fov_deg, "1 < view_fov_deg < 170");
    checkOpenLow(s, "view_distance_factor", view_distance_factor, 0, 100);
    checkIn(s, "view_max_z_m", view_max_z_m, -1e6, 1e6);
}

void RenderParams::load(const core::Config& cfg, const std::string& s)
{
    DEKF_LOAD(cfg, s, *this, enabled);
    DEKF_LOAD(cfg, s, *this, width_px);
    DEKF_LOAD(cfg, s, *this, height_px);
    DEKF_LOAD(cfg, s, *this, point_size_px);
    DEKF_LOAD(cfg, s, *this, landmark_size_px);
    DEKF_LOAD(cfg, s, *this, topdown_margin_m);
    DEKF_LOAD(cfg, s, *this, topdown_max_z_m);
    DEKF_LOAD(cfg, s, *this, view_azimuth_deg);
    DEKF_LOAD(cfg, s, *this, view_elevation_deg);
    DEKF_LOAD(cfg, s, *this, view_fov_deg);
    DEKF_LOAD(cfg, s, *this, view_distance_factor);
    DEKF_LOAD(cfg, s, *this, view_max_z_m);
    try
    {
        validate(s);
    }
    catch (const core::ConfigError& e)
    {
        throw core::ConfigError(cfg.origin() + ": " + e.what());
    }
}

}  // namespace dekf::mapping
