/// Issue 11: odometry as the rawlog gives it. The interpolated odometry track of the RGB-D
/// frontend (OdometryTrack): interpolation to image timestamps, noise per metre / radian /
/// second (independent of the odometry rate), wrapping 32-bit encoder counters, gaps, and the
/// required encoder calibration.

#include <dekf/core/Config.h>
#include <dekf/frontend/Odometry.h>
#include <dekf/frontend/RawlogReader.h>
#include <gtest/gtest.h>
#include <mrpt/obs/CObservationOdometry.h>

#include <cmath>
#include <limits>
#include <string>

namespace dekf::frontend
{
namespace
{
mrpt::obs::CObservationOdometry odometryAt(double t, double x, double y, double phi,
                                           int32_t left = 0, int32_t right = 0)
{
    mrpt::obs::CObservationOdometry o;
    o.timestamp = mrpt::Clock::fromDouble(t);
    o.odometry = mrpt::poses::CPose2D(x, y, phi);
    o.hasEncodersInfo = true;
    o.encoderLeftTicks = left;
    o.encoderRightTicks = right;
    return o;
}

mrpt::Clock::time_point T(double t)
{
    return mrpt::Clock::fromDouble(t);
}

/// A robot driving an arc of radius r at speed v from the origin, sampled at `rate_hz` for
/// `duration_s`.
OdometryTrack arcTrack(double rate_hz, double duration_s, double v, double r, OdometryParams p = {})
{
    OdometryTrack track(p);
    const int n = static_cast<int>(std::lround(duration_s * rate_hz));
    for (int i = 0; i <= n; ++i)
    {
        const double t = 1000.0 + i / rate_hz;
        const double a = v * (i / rate_hz) / r;
        track.addOdometry(odometryAt(t, r * std::sin(a), r * (1 - std::cos(a)), a), "test");
    }
    return track;
}
}  // namespace

TEST(Odometry, TickDifferenceWrapsAround32Bits)
{
    EXPECT_EQ(tickDifference(100, 250), 150);
    EXPECT_EQ(tickDifference(250, 100), -150);
    const int32_t max = std::numeric_limits<int32_t>::max();
    const int32_t min = std::numeric_limits<int32_t>::min();
    EXPECT_EQ(tickDifference(max - 5, min + 4), 10);   // forward across the wrap
    EXPECT_EQ(tickDifference(min + 4, max - 5), -10);  // backward across it
}

TEST(Odometry, InterpolatesToTheImageTime)
{
    OdometryTrack track;
    track.addOdometry(odometryAt(10.0, 0, 0, 0), "r1");
    track.addOdometry(odometryAt(11.0, 1, 0, 0.2), "r2");
    track.addOdometry(odometryAt(12.0, 2, 0, 0.4), "r3");
    // Images between the records: half of each interval.
    const auto m = track.between(T(10.5), T(11.5));
    ASSERT_TRUE(m);
    ASSERT_EQ(m->kind, core::Motion::Kind::PoseIncrement);
    // From (0.5, 0, 0.1) to (1.5, 0, 0.3), in the frame of the first.
    EXPECT_NEAR(m->delta.z(), 0.2, 1e-9);
    EXPECT_NEAR(m->delta.x(), std::cos(0.1), 1e-6);
    EXPECT_NEAR(m->delta.y(), -std::sin(0.1), 1e-6);
    // Outside the track: no motion, with the reason.
    std::string why;
    EXPECT_FALSE(track.between(T(11.0), T(12.5), &why));
    EXPECT_NE(why.find("ends before"), std::string::npos) << why;
    EXPECT_FALSE(track.between(T(9.0), T(11.0), &why));
    EXPECT_NE(why.find("starts after"), std::string::npos) << why;
}

TEST(Odometry, HeadingIsUnwrappedAcrossPi)
{
    OdometryTrack track;
    track.addOdometry(odometryAt(0.0, 0, 0, M_PI - 0.05), "r1");
    track.addOdometry(odometryAt(1.0, 0, 0, -M_PI + 0.05), "r2");  // +0.1 rad, wrapped
    const auto m = track.between(T(0.0), T(1.0));
    ASSERT_TRUE(m);
    EXPECT_NEAR(m->delta.z(), 0.1, 1e-9);
}

TEST(Odometry, NoiseDoesNotDependOnTheOdometryRate)
{
    // The same arc logged at 5 Hz and at 50 Hz gives the same motion and the same covariance
    // between two image times that fall between records of both.
    const auto slow = arcTrack(5, 4, 0.5, 2.0);
    const auto fast = arcTrack(50, 4, 0.5, 2.0);
    const auto a = slow.between(T(1000.4), T(1002.4));
    const auto b = fast.between(T(1000.4), T(1002.4));
    ASSERT_TRUE(a && b);
    EXPECT_LT((a->delta - b->delta).norm(), 2e-3);
    EXPECT_NEAR(a->cov(0, 0), b->cov(0, 0), 0.01 * a->cov(0, 0));
    EXPECT_NEAR(a->cov(2, 2), b->cov(2, 2), 0.01 * a->cov(2, 2));
    // And it is the random walk of the defaults: 1 m of path, 0.5 rad of turn, 2 s.
    const OdometryParams p;
    const double d = 1.0, turn = 0.5, dt = 2.0, deg = M_PI / 180;
    EXPECT_NEAR(a->cov(0, 0),
                p.odo_std_xy_per_sqrt_m * p.odo_std_xy_per_sqrt_m * d +
                    p.odo_std_xy_per_sqrt_s * p.odo_std_xy_per_sqrt_s * dt,
                0.01 * a->cov(0, 0));
    const double bm = p.odo_std_phi_deg_per_sqrt_m * deg, br = p.odo_std_phi_deg_per_sqrt_rad * deg,
                 bs = p.odo_std_phi_deg_per_sqrt_s * deg;
    EXPECT_NEAR(a->cov(2, 2), bm * bm * d + br * br * turn + bs * bs * dt, 0.01 * a->cov(2, 2));
}

TEST(Odometry, EncoderTicksWrapSafely)
{
    OdometryParams p;
    p.odometry = "encoders";
    p.ticks_per_m = 8000;
    p.wheel_base_m = 0.335;
    OdometryTrack track(p);
    const int32_t start = std::numeric_limits<int32_t>::max() - 1000;
    // 0.5 m straight ahead in one second: 4000 ticks on each wheel, across the wrap.
    track.addOdometry(odometryAt(0.0, 0, 0, 0, start, start), "r1");
    const int32_t end = static_cast<int32_t>(static_cast<uint32_t>(start) + 4000u);
    ASSERT_LT(end, 0);  // the counter did wrap
    track.addOdometry(odometryAt(1.0, 0, 0, 0, end, end), "r2");
    const auto m = track.between(T(0.0), T(1.0));
    ASSERT_TRUE(m);
    ASSERT_EQ(m->kind, core::Motion::Kind::WheelTravel);
    EXPECT_NEAR(m->ds_left_m, 0.5, 1e-12);
    EXPECT_NEAR(m->ds_right_m, 0.5, 1e-12);
    EXPECT_DOUBLE_EQ(m->wheel_base_m, 0.335);
    // Interpolated to half-way.
    const auto h = track.between(T(0.0), T(0.5));
    ASSERT_TRUE(h);
    EXPECT_NEAR(h->ds_left_m, 0.25, 1e-12);
}

TEST(Odometry, AGapGivesNoMotionAndSaysSo)
{
    OdometryTrack track;
    track.addOdometry(odometryAt(0.0, 0, 0, 0), "r1");
    track.addOdometry(odometryAt(0.2, 0.1, 0, 0), "r2");
    track.addOdometry(odometryAt(5.0, 2.0, 0, 0), "r3");
    std::string why;
    EXPECT_TRUE(track.between(T(0.0), T(0.2)));
    EXPECT_FALSE(track.between(T(0.2), T(1.0), &why));
    EXPECT_NE(why.find("gap"), std::string::npos) << why;
    EXPECT_NE(why.find("max_gap_s"), std::string::npos) << why;
}

TEST(Odometry, BadRecordsNameTheRecord)
{
    OdometryTrack track;
    auto o = odometryAt(0.0, std::numeric_limits<double>::quiet_NaN(), 0, 0);
    try
    {
        track.addOdometry(o, "x.rawlog record 7");
        FAIL() << "no error";
    }
    catch (const RawlogError& e)
    {
        EXPECT_NE(std::string(e.what()).find("x.rawlog record 7"), std::string::npos);
        EXPECT_NE(std::string(e.what()).find("not finite"), std::string::npos);
    }
    // Out-of-order records are skipped and counted, the track stays monotonic.
    OdometryTrack t2;
    t2.addOdometry(odometryAt(1.0, 0, 0, 0), "a");
    t2.addOdometry(odometryAt(0.5, 5, 0, 0), "b");
    t2.addOdometry(odometryAt(2.0, 1, 0, 0), "c");
    EXPECT_EQ(t2.samplesSkipped(), 1u);
    const auto m = t2.between(T(1.0), T(2.0));
    ASSERT_TRUE(m);
    EXPECT_NEAR(m->delta.x(), 1.0, 1e-9);
}

TEST(Odometry, EncodersNeedThisRobotsCalibration)
{
    auto err = [](const std::string& ini)
    {
        try
        {
            OdometryParams p;
            const auto cfg = core::Config::fromText("[frontend]\n" + ini, "t.ini");
            p.load(cfg, "frontend");
            return std::string();
        }
        catch (const std::exception& e)
        {
            return std::string(e.what());
        }
    };
    EXPECT_EQ(err(""), "");
    EXPECT_NE(err("odometry = encoders\n").find("ticks_per_m"), std::string::npos);
    EXPECT_NE(err("odometry = encoders\nticks_per_m = 8000\n").find("wheel_base_m"),
              std::string::npos);
    EXPECT_EQ(err("odometry = encoders\nticks_per_m = 8000\nwheel_base_m = 0.335\n"), "");
    EXPECT_NE(err("ticks_per_m = 8000\n").find("only used with odometry = encoders"),
              std::string::npos);
    EXPECT_NE(err("odo_std_xy_per_sqrt_m = -1\n").find("odo_std_xy_per_sqrt_m"), std::string::npos);
}

}  // namespace dekf::frontend
