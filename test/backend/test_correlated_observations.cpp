// Issue 14, item 6: a landmark seen again from almost the same place brings almost the same
// error, and the filter must not count it as new (BackendParams::observation_decorrelation_m).
//
// The synthetic RGB-D world (rgbd_world.h) with a share of each observation's error variance
// correlated along the camera's path (a Gauss-Markov error per landmark, correlation length
// 0.5 m) and the camera moving 2 cm per frame: consecutive frames see nearly the same errors.
// Nothing moves. Over several seeds, the mean robot NEES (3 dof) is compared with and without
// the decorrelation: without it the filter is overconfident, far above 3; with it, near 3.
// With white errors only, the decorrelation makes the filter conservative (NEES below 3),
// never overconfident, and costs little accuracy.

#include "rgbd_world.h"

#include <dekf/backend/DynamicEkfBackend.h>
#include <dekf/backend/MainUpdate.h>
#include <dekf/core/Config.h>
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>

using namespace dekf;
using namespace dekf::backend;

namespace
{
const std::string kRgbdIni = std::string(DEKF_SOURCE_DIR) + "/config/rgbd.ini";

struct Outcome
{
    double nees = 0, rms_m = 0;
};

/// The world's unmodelled errors and the filter's keys of one run.
struct RunSetup
{
    double share = 0, decorrelation_m = 0;
    double world_wander_m = 0;  ///< WorldConfig::view_wander_m
    double wander_m = 0;        ///< BackendParams::landmark_view_wander_m
    int steps = 300;
    double step_m = 0.02;
};

/// Mean robot NEES over steps 50.. and seeds, and the RMS position error.
Outcome run(const RunSetup& su, uint32_t first_seed, int seeds)
{
    Outcome o;
    size_t n = 0;
    double se = 0;
    for (uint32_t seed = first_seed; seed < first_seed + static_cast<uint32_t>(seeds); ++seed)
    {
        rgbdsim::WorldConfig wc;
        wc.steps = su.steps;
        wc.step_m = su.step_m;
        wc.odo_sd = {0.002, 0.002, 0.002};
        wc.correlated_share = su.share;
        wc.correlation_length_m = 0.5;
        wc.view_wander_m = su.world_wander_m;
        rgbdsim::RgbdWorld w(wc, seed);
        BackendParams p;
        p.load(core::Config::fromFile(kRgbdIni), "backend");
        p.initial_x_m = 2.5;  // the world's start pose
        p.initial_theta_deg = 90;
        p.observation_decorrelation_m = su.decorrelation_m;
        p.landmark_view_wander_m = su.wander_m;
        DynamicEkfBackend be;
        be.setParams(p);
        for (int k = 0; k < wc.steps; ++k)
        {
            be.process(w.next(static_cast<size_t>(k)));
            if (k < 50) continue;
            const auto r = be.robot();
            Eigen::Vector3d e = r.x - w.x_true;
            e[2] = wrapAngle(e[2]);
            o.nees += e.dot(r.P.ldlt().solve(e));
            se += e.head<2>().squaredNorm();
            ++n;
        }
    }
    o.nees /= static_cast<double>(n);
    o.rms_m = std::sqrt(se / static_cast<double>(n));
    std::printf(
        "correlated share %.2f, decorrelation %.2f m, view wander %.3f m (filter %.3f m): robot "
        "NEES %.2f, RMS error %.4f m\n",
        su.share, su.decorrelation_m, su.world_wander_m, su.wander_m, o.nees, o.rms_m);
    return o;
}

}  // namespace

TEST(CorrelatedObservations, DecorrelationFactor)
{
    const Eigen::Vector3d a(0, 0, 2), b(0.05, 0, 2);
    EXPECT_DOUBLE_EQ(decorrelationFactor(0.0, b, true, a), 1.0);   // off
    EXPECT_DOUBLE_EQ(decorrelationFactor(0.5, b, false, a), 1.0);  // no earlier update
    EXPECT_NEAR(decorrelationFactor(0.5, b, true, a), 10.0, 1e-9);
    EXPECT_DOUBLE_EQ(decorrelationFactor(0.5, Eigen::Vector3d(0.6, 0, 2), true, a), 1.0);
    EXPECT_DOUBLE_EQ(decorrelationFactor(0.5, a, true, a), kMaxDecorrelationInflation);
    // Range-bearing in Cartesian form.
    const Eigen::Vector3d p =
        sensorPoint(core::ObservationModel::RangeBearing2D, Eigen::Vector2d(2.0, M_PI / 2));
    EXPECT_NEAR(p.x(), 0.0, 1e-12);
    EXPECT_NEAR(p.y(), 2.0, 1e-12);
}

TEST(CorrelatedObservations, DecorrelationKeepsTheRobotConsistent)
{
    const Outcome off = run({0.8, 0.0}, 1, 4);
    const Outcome on = run({0.8, 0.5}, 1, 4);
    EXPECT_GT(off.nees, 6.0);  // overconfident: the test can fail
    EXPECT_LT(on.nees, 4.5);
    EXPECT_LT(on.nees, 0.6 * off.nees);
    EXPECT_LT(on.rms_m, 1.2 * off.rms_m);
}

TEST(CorrelatedObservations, WhiteErrorsStayConservative)
{
    const Outcome off = run({0.0, 0.0}, 1, 4);
    const Outcome on = run({0.0, 0.5}, 1, 4);
    EXPECT_LT(on.nees, off.nees);
    EXPECT_LT(on.nees, 4.0);
    EXPECT_LT(on.rms_m, 1.6 * off.rms_m);  // measured 1.44: the price of the bound
}

TEST(CorrelatedObservations, ViewWanderVariance)
{
    EXPECT_DOUBLE_EQ(viewWanderVariance(0.0, 0.25, 1.0), 0.0);   // off
    EXPECT_DOUBLE_EQ(viewWanderVariance(0.01, 0.25, 0.0), 0.0);  // the same view
    EXPECT_NEAR(viewWanderVariance(0.01, 0.25, 0.05), 0.2e-4, 1e-15);
    EXPECT_DOUBLE_EQ(viewWanderVariance(0.01, 0.25, 0.25), 1e-4);  // a new view: all of it
    EXPECT_DOUBLE_EQ(viewWanderVariance(0.01, 0.25, 3.0), 1e-4);
    EXPECT_DOUBLE_EQ(viewWanderVariance(0.01, 0.0, 0.01), 1e-4);  // no decorrelation length
}

// Each landmark's observed point wanders on its surface with the view (2 cm, correlation
// length 1 m of camera travel) and R does not say so. After a lap the camera sees
// the first landmarks again, now elsewhere on their surface, while the filter holds them to
// millimetres: it turns the robot to fit them. landmark_view_wander_m at the world's wander
// keeps it consistent; without it the filter is overconfident.
TEST(CorrelatedObservations, ViewWanderKeepsTheRobotConsistentOnRevisits)
{
    RunSetup su;
    su.decorrelation_m = 0.25;  // as rgbd.ini
    su.world_wander_m = 0.02;
    su.steps = 700;
    su.step_m = 0.025;
    const Outcome off = run(su, 1, 3);
    su.wander_m = 0.02;
    const Outcome on = run(su, 1, 3);
    EXPECT_GT(off.nees, 5.0);  // overconfident: the test can fail
    EXPECT_LT(on.nees, 4.0);
    EXPECT_LT(on.rms_m, 1.2 * off.rms_m);
}
