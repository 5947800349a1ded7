#include <dekf/backend/Prediction.h>

#include <mrpt/system/datetime.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace dekf::backend
{
void predictMotion(EkfSlam& filter, const core::Motion& m)
{
    if (m.kind == core::Motion::Kind::PoseIncrement)
        filter.predictIncrement(m.delta, m.cov);
    else
    {
        if (!(m.wheel_base_m > 0))
            throw std::invalid_argument("backend: wheel motion with wheel base <= 0");
        filter.predictWheels(m.ds_right_m, m.ds_left_m, m.wheel_base_m, m.wheel_cov);
    }
}

void predictMotions(EkfSlam& filter, const std::vector<core::Motion>& motions)
{
    for (const auto& m : motions) predictMotion(filter, m);
    filter.checkHealth("after prediction");
}

void Se3Prediction::configure(double std_m_per_s, double std_deg_per_s)
{
    std_m_per_s_ = std_m_per_s;
    std_rad_per_s_ = std_deg_per_s * M_PI / 180.0;
    reset();
}

void Se3Prediction::reset()
{
    have_stamp_ = have_velocity_ = false;
    velocity_.setZero();
}

Se3MotionUsed Se3Prediction::predict(EkfSlam& filter, const core::Step& step)
{
    const bool first = !have_stamp_;
    double dt = 0;
    if (have_stamp_) dt = std::max(0.0, mrpt::system::timeDifference(last_stamp_, step.stamp));
    have_stamp_ = true;
    last_stamp_ = step.stamp;
    if (first) return Se3MotionUsed::None;
    const double st = std_m_per_s_ * dt, sr = std_rad_per_s_ * dt;
    Mat6 Q_prior = Mat6::Zero();
    Q_prior.diagonal() << st * st, st * st, st * st, sr * sr, sr * sr, sr * sr;
    if (step.motion6.valid)
    {
        filter.predictIncrementSe3(step.motion6.delta, step.motion6.cov);
        if (dt > 0)
        {
            velocity_ = step.motion6.delta / dt;
            have_velocity_ = true;
        }
        filter.checkHealth("after prediction");
        return Se3MotionUsed::Motion6;
    }
    // Planar odometry: composed in the plane, its covariance on (x, y, yaw), the prior's on
    // the axes it says nothing about.
    bool planar = false;
    for (const auto& m : step.motions)
    {
        Vec3 d;
        Mat3 C;
        if (m.kind == core::Motion::Kind::PoseIncrement)
        {
            d = m.delta;
            C = m.cov;
        }
        else
        {
            if (!(m.wheel_base_m > 0))
                throw std::invalid_argument("backend: wheel motion with wheel base <= 0");
            Mat32 F_w;
            d = wheelMotion(Vec3::Zero(), m.ds_right_m, m.ds_left_m, m.wheel_base_m, nullptr, &F_w);
            C = F_w * m.wheel_cov * F_w.transpose();
        }
        Vec6 u;
        u << d.x(), d.y(), 0, 0, 0, d.z();
        Mat6 Q = Q_prior;
        const int idx[3] = {0, 1, 5};
        for (int a = 0; a < 3; ++a)
            for (int b = 0; b < 3; ++b) Q(idx[a], idx[b]) = C(a, b);
        filter.predictIncrementSe3(u, Q);
        planar = true;
    }
    if (planar)
    {
        filter.checkHealth("after prediction");
        return Se3MotionUsed::Planar;
    }
    filter.predictIncrementSe3(have_velocity_ ? Vec6(velocity_ * dt) : Vec6::Zero(), Q_prior);
    filter.checkHealth("after prediction");
    return Se3MotionUsed::Velocity;
}

}  // namespace dekf::backend
