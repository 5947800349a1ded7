/// \file Odometry.cpp
/// Wheel odometry into motions: the per-record converter of the 2-D frontend and the
/// interpolated track of the RGB-D frontend (see Odometry.h).

#include <dekf/frontend/Odometry.h>
#include <dekf/frontend/RawlogReader.h>
#include <mrpt/math/wrap2pi.h>
#include <mrpt/poses/CPosePDFGaussian.h>

#include <algorithm>
#include <cmath>

namespace dekf::frontend
{
namespace
{

constexpr double kDeg = M_PI / 180.0;
}  // namespace

void StepOdometryParams::load(const core::Config& cfg, const std::string& s)
{
    odometry = cfg.getChoice(s, "odometry", odometry, {"auto", "pose", "encoders"});
    odometry_noise =
        cfg.getChoice(s, "odometry_noise", odometry_noise, {"auto", "source", "params"});
    DEKF_LOAD(cfg, s, *this, odo_std_xy_m);
    DEKF_LOAD(cfg, s, *this, odo_std_phi_deg);
    DEKF_LOAD(cfg, s, *this, odo_std_xy_rel);
    DEKF_LOAD(cfg, s, *this, odo_std_phi_deg_per_m);
    DEKF_LOAD(cfg, s, *this, ticks_per_m);
    DEKF_LOAD(cfg, s, *this, wheel_base_m);
    DEKF_LOAD(cfg, s, *this, wheel_std_per_sqrt_m);
    core::checkNonNegative(cfg, s, "odo_std_xy_m", odo_std_xy_m);
    core::checkNonNegative(cfg, s, "odo_std_phi_deg", odo_std_phi_deg);
    core::checkNonNegative(cfg, s, "odo_std_xy_rel", odo_std_xy_rel);
    core::checkNonNegative(cfg, s, "odo_std_phi_deg_per_m", odo_std_phi_deg_per_m);
    core::checkPositive(cfg, s, "ticks_per_m", ticks_per_m);
    core::checkPositive(cfg, s, "wheel_base_m", wheel_base_m);
    core::checkNonNegative(cfg, s, "wheel_std_per_sqrt_m", wheel_std_per_sqrt_m);
}

int64_t tickDifference(int32_t before, int32_t after)
{
    // Modular difference: the counter's two's complement wrap-around cancels.
    const uint32_t d = static_cast<uint32_t>(after) - static_cast<uint32_t>(before);
    return static_cast<int64_t>(static_cast<int32_t>(d));
}

OdometryConverter::OdometryConverter(StepOdometryParams p) : p_(std::move(p)) {}

core::Motion OdometryConverter::increment(const mrpt::poses::CPose2D& inc,
                                          const std::optional<Eigen::Matrix3d>& cov,
                                          const std::string& where) const
{
    core::Motion m;
    m.kind = core::Motion::Kind::PoseIncrement;
    m.delta = Eigen::Vector3d(inc.x(), inc.y(), inc.phi());
    if (!m.delta.allFinite()) throwRawlogError(where, "odometry increment is not finite");
    const bool use_source =
        p_.odometry_noise == "source" || (p_.odometry_noise == "auto" && cov.has_value());
    if (use_source)
    {
        if (!cov)
            throwRawlogError(where,
                             "odometry has no covariance but [frontend] odometry_noise = source");
        if (!cov->allFinite() || (*cov)(0, 0) < 0 || (*cov)(1, 1) < 0 || (*cov)(2, 2) < 0)
            throwRawlogError(where, "odometry covariance is not finite or has a negative variance");
        m.cov = *cov;
    }
    else
    {
        const double d = std::hypot(m.delta[0], m.delta[1]);
        const double sxy = p_.odo_std_xy_m + p_.odo_std_xy_rel * d;
        const double sphi = (p_.odo_std_phi_deg + p_.odo_std_phi_deg_per_m * d) * M_PI / 180.0;
        m.cov = Eigen::Vector3d(sxy * sxy, sxy * sxy, sphi * sphi).asDiagonal();
    }
    m.has_cov = true;
    return m;
}

core::Motion OdometryConverter::wheels(double ticks_left, double ticks_right,
                                       const std::string& where) const
{
    core::Motion m;
    m.kind = core::Motion::Kind::WheelTravel;
    m.ds_left_m = ticks_left / p_.ticks_per_m;
    m.ds_right_m = ticks_right / p_.ticks_per_m;
    if (!std::isfinite(m.ds_left_m) || !std::isfinite(m.ds_right_m))
        throwRawlogError(where, "encoder travel is not finite");
    const double k2 = p_.wheel_std_per_sqrt_m * p_.wheel_std_per_sqrt_m;
    const double floor = 1e-12;
    m.wheel_cov << k2 * std::abs(m.ds_right_m) + floor, 0, 0, k2 * std::abs(m.ds_left_m) + floor;
    m.wheel_base_m = p_.wheel_base_m;
    return m;
}

core::Motion OdometryConverter::fromMovement(const mrpt::obs::CActionRobotMovement2D& mv,
                                             const std::string& where) const
{
    const bool enc = mv.hasEncodersInfo && (p_.odometry == "encoders" || p_.odometry == "auto");
    if (p_.odometry == "encoders" && !mv.hasEncodersInfo)
        throwRawlogError(where,
                         "[frontend] odometry = encoders but the action has no encoder ticks");
    if (enc) return wheels(mv.encoderLeftTicks, mv.encoderRightTicks, where);
    if (!mv.poseChange) throwRawlogError(where, "CActionRobotMovement2D without poseChange");
    mrpt::poses::CPose2D mean;
    mrpt::math::CMatrixDouble33 C;
    mv.poseChange->getCovarianceAndMean(C, mean);
    Eigen::Matrix3d cov;
    for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c) cov(r, c) = C(r, c);
    return increment(mean, cov, where);
}

std::vector<core::Motion> OdometryConverter::fromActions(const mrpt::obs::CActionCollection& acts,
                                                         const std::string& where) const
{
    std::vector<core::Motion> out;
    for (size_t i = 0; i < acts.size(); ++i)
    {
        const auto* mv = dynamic_cast<const mrpt::obs::CActionRobotMovement2D*>(&acts.get(i));
        if (mv) out.push_back(fromMovement(*mv, where));
    }
    return out;
}

std::optional<core::Motion> OdometryConverter::fromOdometry(
    const mrpt::obs::CObservationOdometry& o, const std::string& where)
{
    const bool enc = o.hasEncodersInfo && (p_.odometry == "encoders" || p_.odometry == "auto");
    if (p_.odometry == "encoders" && !o.hasEncodersInfo)
        throwRawlogError(where,
                         "[frontend] odometry = encoders but CObservationOdometry has no ticks");
    if (!std::isfinite(o.odometry.x()) || !std::isfinite(o.odometry.y()) ||
        !std::isfinite(o.odometry.phi()))
        throwRawlogError(where, "odometry pose is not finite");
    std::optional<core::Motion> m;
    if (enc)
    {
        const std::pair<int32_t, int32_t> t{o.encoderLeftTicks, o.encoderRightTicks};
        if (last_ticks_)
            m = wheels(static_cast<double>(tickDifference(last_ticks_->first, t.first)),
                       static_cast<double>(tickDifference(last_ticks_->second, t.second)), where);
        last_ticks_ = t;
    }
    else if (last_pose_)
    {
        m = increment(o.odometry - *last_pose_, std::nullopt, where);
    }
    last_pose_ = o.odometry;
    return m;
}

// ---- OdometryTrack

void OdometryParams::load(const core::Config& cfg, const std::string& s)
{
    odometry = cfg.getChoice(s, "odometry", odometry, {"auto", "pose", "encoders"});
    DEKF_LOAD(cfg, s, *this, odo_std_xy_per_sqrt_m);
    DEKF_LOAD(cfg, s, *this, odo_std_phi_deg_per_sqrt_m);
    DEKF_LOAD(cfg, s, *this, odo_std_phi_deg_per_sqrt_rad);
    DEKF_LOAD(cfg, s, *this, odo_std_xy_per_sqrt_s);
    DEKF_LOAD(cfg, s, *this, odo_std_phi_deg_per_sqrt_s);
    DEKF_LOAD(cfg, s, *this, wheel_std_per_sqrt_m);
    DEKF_LOAD(cfg, s, *this, max_gap_s);
    core::checkNonNegative(cfg, s, "odo_std_xy_per_sqrt_m", odo_std_xy_per_sqrt_m);
    core::checkNonNegative(cfg, s, "odo_std_phi_deg_per_sqrt_m", odo_std_phi_deg_per_sqrt_m);
    core::checkNonNegative(cfg, s, "odo_std_phi_deg_per_sqrt_rad", odo_std_phi_deg_per_sqrt_rad);
    core::checkNonNegative(cfg, s, "odo_std_xy_per_sqrt_s", odo_std_xy_per_sqrt_s);
    core::checkNonNegative(cfg, s, "odo_std_phi_deg_per_sqrt_s", odo_std_phi_deg_per_sqrt_s);
    core::checkNonNegative(cfg, s, "wheel_std_per_sqrt_m", wheel_std_per_sqrt_m);
    core::checkPositive(cfg, s, "max_gap_s", max_gap_s);
    if (odometry == "encoders")
    {
        // Another robot's encoders: no default could be right, so both are required.
        for (const char* k : {"ticks_per_m", "wheel_base_m"})
            if (!cfg.hasKey(s, k))
                cfg.fail(s, k,
                         "required with odometry = encoders (this robot's own calibration; "
                         "odometry = auto uses the pose the rawlog carries instead)");
        DEKF_LOAD(cfg, s, *this, ticks_per_m);
        DEKF_LOAD(cfg, s, *this, wheel_base_m);
        core::checkPositive(cfg, s, "ticks_per_m", ticks_per_m);
        core::checkPositive(cfg, s, "wheel_base_m", wheel_base_m);
    }
    else
    {
        for (const char* k : {"ticks_per_m", "wheel_base_m"})
            if (cfg.hasKey(s, k))
                cfg.fail(s, k,
                         std::string("only used with odometry = encoders (odometry = ") + odometry +
                             " uses the pose the rawlog carries)");
    }
}

OdometryTrack::OdometryTrack(OdometryParams p) : p_(std::move(p)) {}

mrpt::Clock::time_point OdometryTrack::newest() const
{
    return mrpt::Clock::fromDouble(samples_.back().t);
}

void OdometryTrack::push(Sample s)
{
    if (!samples_.empty())
    {
        const Sample& b = samples_.back();
        if (!(s.t >= b.t))
        {
            ++skipped_;  // out of order: the track must stay monotonic in time
            return;
        }
        if (s.t == b.t)
        {
            samples_.back() = s;  // same instant: the newer reading wins
            return;
        }
    }
    samples_.push_back(s);
}

void OdometryTrack::addOdometry(const mrpt::obs::CObservationOdometry& o, const std::string& where)
{
    ++samples_seen_;
    const bool enc = p_.odometry == "encoders";
    if (enc && !o.hasEncodersInfo)
        throwRawlogError(where,
                         "[frontend] odometry = encoders but CObservationOdometry has no ticks");
    if (!std::isfinite(o.odometry.x()) || !std::isfinite(o.odometry.y()) ||
        !std::isfinite(o.odometry.phi()))
        throwRawlogError(where, "odometry pose is not finite");
    if (o.timestamp == INVALID_TIMESTAMP)
        throwRawlogError(
            where,
            "CObservationOdometry without a timestamp (needed to interpolate it to the "
            "images)");
    Sample s;
    s.t = mrpt::Clock::toDouble(o.timestamp);
    const Sample* prev = samples_.empty() ? nullptr : &samples_.back();
    if (enc)
    {
        const std::pair<int32_t, int32_t> raw{o.encoderLeftTicks, o.encoderRightTicks};
        double dl = 0, dr = 0;
        if (prev && last_raw_ticks_)
        {
            dl = static_cast<double>(tickDifference(last_raw_ticks_->first, raw.first));
            dr = static_cast<double>(tickDifference(last_raw_ticks_->second, raw.second));
        }
        last_raw_ticks_ = raw;
        if (prev)
        {
            // Integrate the wheel travel (midpoint heading) for the path length and heading.
            const double sl = dl / p_.ticks_per_m, sr = dr / p_.ticks_per_m;
            const double ds = 0.5 * (sl + sr), dphi = (sr - sl) / p_.wheel_base_m;
            s.ticks_l = prev->ticks_l + dl;
            s.ticks_r = prev->ticks_r + dr;
            s.x = prev->x + ds * std::cos(prev->phi + 0.5 * dphi);
            s.y = prev->y + ds * std::sin(prev->phi + 0.5 * dphi);
            s.phi = prev->phi + dphi;
            s.path_m = prev->path_m + std::abs(ds);
            s.turn_rad = prev->turn_rad + std::abs(dphi);
        }
    }
    else
    {
        s.x = o.odometry.x();
        s.y = o.odometry.y();
        s.phi = o.odometry.phi();
        if (prev)
        {
            // Unwrap the heading so that it can be interpolated linearly.
            s.phi = prev->phi + mrpt::math::wrapToPi(s.phi - prev->phi);
            s.path_m = prev->path_m + std::hypot(s.x - prev->x, s.y - prev->y);
            s.turn_rad = prev->turn_rad + std::abs(s.phi - prev->phi);
        }
    }
    push(s);
}

void OdometryTrack::addMovement(const mrpt::obs::CActionRobotMovement2D& mv,
                                mrpt::Clock::time_point start, mrpt::Clock::time_point stamp,
                                const std::string& where)
{
    ++samples_seen_;
    const bool enc = p_.odometry == "encoders";
    if (enc && !mv.hasEncodersInfo)
        throwRawlogError(where,
                         "[frontend] odometry = encoders but the action has no encoder ticks");
    if (samples_.empty()) push(Sample{mrpt::Clock::toDouble(start)});
    const Sample prev = samples_.back();
    Sample s = prev;
    s.t = mrpt::Clock::toDouble(stamp);
    double ds = 0, dphi = 0, dx = 0, dy = 0;
    if (enc)
    {
        const double sl = mv.encoderLeftTicks / p_.ticks_per_m;
        const double sr = mv.encoderRightTicks / p_.ticks_per_m;
        ds = 0.5 * (sl + sr);
        dphi = (sr - sl) / p_.wheel_base_m;
        dx = ds * std::cos(0.5 * dphi);
        dy = ds * std::sin(0.5 * dphi);
        s.ticks_l += mv.encoderLeftTicks;
        s.ticks_r += mv.encoderRightTicks;
    }
    else
    {
        if (!mv.poseChange) throwRawlogError(where, "CActionRobotMovement2D without poseChange");
        const mrpt::poses::CPose2D inc = mv.poseChange->getMeanVal();
        dx = inc.x();
        dy = inc.y();
        dphi = inc.phi();
        ds = std::hypot(dx, dy);
    }
    if (!std::isfinite(dx) || !std::isfinite(dy) || !std::isfinite(dphi))
        throwRawlogError(where, "odometry increment is not finite");
    const double c = std::cos(prev.phi), sn = std::sin(prev.phi);
    s.x = prev.x + c * dx - sn * dy;
    s.y = prev.y + sn * dx + c * dy;
    s.phi = prev.phi + dphi;
    s.path_m = prev.path_m + std::abs(ds);
    s.turn_rad = prev.turn_rad + std::abs(dphi);
    if (!(s.t > prev.t))
    {
        // Several increments for one frame interval: they accumulate at the same instant.
        samples_.back() = s;
        return;
    }
    push(s);
}

OdometryTrack::Sample OdometryTrack::at(double t) const
{
    // First sample with time >= t.
    auto it = std::lower_bound(samples_.begin(), samples_.end(), t,
                               [](const Sample& s, double v) { return s.t < v; });
    if (it == samples_.begin()) return *it;
    if (it == samples_.end()) return samples_.back();
    const Sample& b = *it;
    const Sample& a = *(it - 1);
    const double f = (t - a.t) / (b.t - a.t);
    auto lerp = [f](double u, double v) { return u + f * (v - u); };
    Sample s;
    s.t = t;
    s.x = lerp(a.x, b.x);
    s.y = lerp(a.y, b.y);
    s.phi = lerp(a.phi, b.phi);
    s.path_m = lerp(a.path_m, b.path_m);
    s.turn_rad = lerp(a.turn_rad, b.turn_rad);
    s.ticks_l = lerp(a.ticks_l, b.ticks_l);
    s.ticks_r = lerp(a.ticks_r, b.ticks_r);
    return s;
}

std::optional<core::Motion> OdometryTrack::between(mrpt::Clock::time_point t0_,
                                                   mrpt::Clock::time_point t1_,
                                                   std::string* why) const
{
    auto fail = [why](const std::string& w) -> std::optional<core::Motion>
    {
        if (why) *why = w;
        return std::nullopt;
    };
    if (samples_.empty()) return fail("no odometry record");
    const double t0 = mrpt::Clock::toDouble(t0_), t1 = mrpt::Clock::toDouble(t1_);
    const double first = samples_.front().t, last = samples_.back().t;
    // Tolerance of one clock tick for records written at the image's own timestamp.
    const double eps = 1e-6;
    if (t0 < first - eps) return fail("odometry starts after the previous frame");
    if (t1 > last + eps) return fail("odometry ends before this frame");
    // Largest gap between samples within [t0, t1] (and around the ends).
    auto lo = std::upper_bound(samples_.begin(), samples_.end(), t0,
                               [](double v, const Sample& s) { return v < s.t; });
    if (lo != samples_.begin()) --lo;
    auto hi = std::lower_bound(samples_.begin(), samples_.end(), t1,
                               [](const Sample& s, double v) { return s.t < v; });
    if (hi == samples_.end()) --hi;
    double gap = 0;
    for (auto it = lo; it != hi; ++it) gap = std::max(gap, (it + 1)->t - it->t);
    if (gap > p_.max_gap_s)
        return fail("gap of " + std::to_string(gap) +
                    " s between odometry records ([frontend] "
                    "max_gap_s = " +
                    std::to_string(p_.max_gap_s) + ")");

    const Sample a = at(t0), b = at(t1);
    const double d = std::max(0.0, b.path_m - a.path_m);
    const double turn = std::max(0.0, b.turn_rad - a.turn_rad);
    const double dt = std::max(0.0, t1 - t0);
    core::Motion m;
    if (usesEncoders())
    {
        m.kind = core::Motion::Kind::WheelTravel;
        m.ds_left_m = (b.ticks_l - a.ticks_l) / p_.ticks_per_m;
        m.ds_right_m = (b.ticks_r - a.ticks_r) / p_.ticks_per_m;
        const double k2 = p_.wheel_std_per_sqrt_m * p_.wheel_std_per_sqrt_m;
        const double s2 = p_.odo_std_xy_per_sqrt_s * p_.odo_std_xy_per_sqrt_s * dt + 1e-12;
        m.wheel_cov << k2 * std::abs(m.ds_right_m) + s2, 0, 0, k2 * std::abs(m.ds_left_m) + s2;
        m.wheel_base_m = p_.wheel_base_m;
        return m;
    }
    m.kind = core::Motion::Kind::PoseIncrement;
    const mrpt::poses::CPose2D inc =
        mrpt::poses::CPose2D(b.x, b.y, b.phi) - mrpt::poses::CPose2D(a.x, a.y, a.phi);
    m.delta = Eigen::Vector3d(inc.x(), inc.y(), b.phi - a.phi);
    const double axy = p_.odo_std_xy_per_sqrt_m, sxy = p_.odo_std_xy_per_sqrt_s;
    const double bm = p_.odo_std_phi_deg_per_sqrt_m * kDeg,
                 br = p_.odo_std_phi_deg_per_sqrt_rad * kDeg,
                 bs = p_.odo_std_phi_deg_per_sqrt_s * kDeg;
    const double vxy = axy * axy * d + sxy * sxy * dt + 1e-12;
    const double vphi = bm * bm * d + br * br * turn + bs * bs * dt + 1e-12;
    m.cov = Eigen::Vector3d(vxy, vxy, vphi).asDiagonal();
    m.has_cov = true;
    return m;
}

void OdometryTrack::dropBefore(mrpt::Clock::time_point t_)
{
    const double t = mrpt::Clock::toDouble(t_);
    // Keep the last sample at or before t: it brackets t.
    while (samples_.size() >= 2 && samples_[1].t <= t) samples_.pop_front();
}

}  // namespace dekf::frontend
