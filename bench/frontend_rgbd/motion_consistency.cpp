/// \file motion_consistency.cpp
/// Consistency of the motion a frontend hands the filter: on a rawlog with the robot's ground
/// truth beside it (NAME.gt.tum), the NEES of each step's planar motion (x, y, yaw) against the
/// true increment, per step and over windows of W steps composed (errors correlated from step
/// to step show as a window NEES above the per-step one). 3 is consistent. Prints one line per
/// window length.
#include <dekf/backend/Models.h>
#include <dekf/core/Config.h>
#include <dekf/core/Trajectory.h>
#include <dekf/frontend/rgbd/RgbdFrontend.h>

#include <cmath>
#include <cstdio>
#include <stdexcept>
#include <string>
#include <vector>

using namespace dekf;

int main(int argc, char** argv)
{
    if (argc < 2)
    {
        std::fprintf(stderr,
                     "usage: motion_consistency RAWLOG [--config FILE.ini] "
                     "[--set section.key=value]... [--dump FILE.csv]\n");
        return 2;
    }
    const std::string rawlog = argv[1];
    std::string config = std::string(DEKF_SOURCE_DIR) + "/config/rgbd.ini";
    std::vector<std::string> sets;
    std::string dump;
    for (int i = 2; i + 1 < argc; i += 2)
    {
        const std::string a = argv[i];
        if (a == "--config")
            config = argv[i + 1];
        else if (a == "--dump")
            dump = argv[i + 1];
        else if (a == "--set")
            sets.push_back(argv[i + 1]);
        else
        {
            std::fprintf(stderr, "motion_consistency: unknown option '%s'\n", a.c_str());
            return 2;
        }
    }
    try
    {
        const std::string stem = rawlog.substr(0, rawlog.rfind('.'));
        const core::Trajectory gt = core::readTum(stem + ".gt.tum");
        const auto cfg = core::Config::fromFile(config, sets);
        frontend::RgbdFrontend fe;
        fe.configure(cfg, "frontend");
        fe.open(rawlog);
        struct Inc
        {
            Eigen::Vector3d d, g;
            Eigen::Matrix3d P;
            bool ok;
        };
        std::vector<Inc> inc;
        core::Step s;
        size_t gi = 0;
        Eigen::Vector3d prev_g;
        bool first = true;
        while (fe.next(s))
        {
            const double ts = core::toSeconds(s.stamp);
            while (gi + 1 < gt.size() && gt[gi].t < ts - 1e-4) ++gi;
            const auto& g = gt[gi];
            const Eigen::Vector3d gp(g.p.x(), g.p.y(), g.yaw());
            if (!first)
            {
                Inc c;
                const double cth = std::cos(prev_g[2]), sth = std::sin(prev_g[2]);
                const Eigen::Vector2d dw = gp.head<2>() - prev_g.head<2>();
                c.g = {cth * dw.x() + sth * dw.y(), -sth * dw.x() + cth * dw.y(),
                       backend::wrapAngle(gp[2] - prev_g[2])};
                c.ok = s.motions.size() == 1 &&
                       s.motions[0].kind == core::Motion::Kind::PoseIncrement &&
                       s.motions[0].has_cov;
                if (c.ok) c.d = s.motions[0].delta, c.P = s.motions[0].cov;
                inc.push_back(c);
            }
            first = false;
            prev_g = gp;
        }
        std::printf("%s: %zu steps\n", rawlog.c_str(), inc.size());
        if (!dump.empty())
        {
            // One row per step: the increment, the true one and the covariance's diagonal.
            std::FILE* f = std::fopen(dump.c_str(), "w");
            if (!f) throw std::runtime_error("cannot write '" + dump + "'");
            std::fprintf(f, "step,ok,dx,dy,dyaw,true_dx,true_dy,true_dyaw,var_x,var_y,var_yaw\n");
            for (size_t k = 0; k < inc.size(); ++k)
            {
                const auto& c = inc[k];
                std::fprintf(f, "%zu,%d,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g\n", k + 1,
                             c.ok ? 1 : 0, c.ok ? c.d.x() : NAN, c.ok ? c.d.y() : NAN,
                             c.ok ? c.d.z() : NAN, c.g.x(), c.g.y(), c.g.z(),
                             c.ok ? c.P(0, 0) : NAN, c.ok ? c.P(1, 1) : NAN,
                             c.ok ? c.P(2, 2) : NAN);
            }
            std::fclose(f);
        }
        {
            // The per-step errors (x forward, y left, yaw) of the steps with a motion, once.
            std::vector<Eigen::Vector3d> e;
            double fwd = 0;  // true forward path of those steps
            for (const auto& c : inc)
            {
                if (!c.ok) continue;
                Eigen::Vector3d d = c.d - c.g;
                d[2] = backend::wrapAngle(d[2]);
                e.push_back(d);
                fwd += c.g.x();
            }
            // Bias: the mean per-step error against its spread, and the path-length scale
            // error (sum of forward errors over sum of true forward steps).
            Eigen::Vector3d mean = Eigen::Vector3d::Zero(), sq = Eigen::Vector3d::Zero();
            double fwd_err = 0;
            for (const auto& d : e)
            {
                mean += d;
                sq += d.cwiseProduct(d);
                fwd_err += d.x();
            }
            if (!e.empty())
            {
                const double n = static_cast<double>(e.size());
                mean /= n;
                const Eigen::Vector3d rms = (sq / n).cwiseSqrt();
                std::printf(
                    "per-step error: mean x %.2e y %.2e m yaw %.2e rad; rms x %.2e y %.2e m yaw "
                    "%.2e rad; forward scale error %.3f %%\n",
                    mean.x(), mean.y(), mean.z(), rms.x(), rms.y(), rms.z(),
                    fwd != 0 ? 100.0 * fwd_err / fwd : NAN);
            }
            // Step-to-step correlation of the errors: the autocorrelation at a few lags of each
            // component, over consecutive valid steps.
            if (e.size() > 20)
            {
                Eigen::Vector3d var = Eigen::Vector3d::Zero();
                for (const auto& d : e) var += (d - mean).cwiseProduct(d - mean);
                std::printf("error autocorrelation (x y yaw):");
                for (size_t lag : {1, 2, 5, 10})
                {
                    Eigen::Vector3d c = Eigen::Vector3d::Zero();
                    for (size_t k = lag; k < e.size(); ++k)
                        c += (e[k] - mean).cwiseProduct(e[k - lag] - mean);
                    c = c.cwiseQuotient(var);
                    std::printf("  lag %zu: %.2f %.2f %.2f", lag, c.x(), c.y(), c.z());
                }
                std::printf("\n");
            }
        }
        for (size_t w : {1, 5, 20, 50})
        {
            double sum = 0, sum_xy = 0, sum_th = 0;
            size_t n = 0;
            for (size_t a = 0; a + w <= inc.size(); a += w)
            {
                Eigen::Vector3d x = Eigen::Vector3d::Zero(), xg = Eigen::Vector3d::Zero();
                Eigen::Matrix3d P = Eigen::Matrix3d::Zero();
                bool ok = true;
                for (size_t k = a; k < a + w && ok; ++k)
                {
                    ok = inc[k].ok;
                    if (!ok) break;
                    Eigen::Matrix3d Fx, Fu;
                    x = backend::composePose(x, inc[k].d, &Fx, &Fu);
                    P = Fx * P * Fx.transpose() + Fu * inc[k].P * Fu.transpose();
                    xg = backend::composePose(xg, inc[k].g);
                }
                if (!ok) continue;
                Eigen::Vector3d e = x - xg;
                e[2] = backend::wrapAngle(e[2]);
                sum += e.dot(P.ldlt().solve(e));
                sum_xy += e.head<2>().dot(P.topLeftCorner<2, 2>().ldlt().solve(e.head<2>()));
                sum_th += e[2] * e[2] / P(2, 2);
                ++n;
            }
            std::printf(
                "window %3zu steps: %4zu windows, NEES %.2f (3 dof), xy %.2f (2), yaw %.2f (1)\n",
                w, n, n ? sum / n : NAN, n ? sum_xy / n : NAN, n ? sum_th / n : NAN);
        }
    }
    catch (const std::exception& e)
    {
        std::fprintf(stderr, "motion_consistency: %s\n", e.what());
        return 1;
    }
    return 0;
}
