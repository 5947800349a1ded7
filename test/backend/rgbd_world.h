#pragma once
// A synthetic 3-D world for the RGB-D backend tests and benchmark: a room (axis-aligned box
// seen from inside), box objects and pillars, point landmarks on their surfaces with random
// unit descriptors, a robot on a circle with a forward-looking camera, depth rendered by ray
// casting (so occlusion is real), observations with 3-D noise, random misses and optional
// wrong descriptors and clutter.
#include <dekf/backend/Models.h>
#include <dekf/core/Types.h>
#include <mrpt/math/CMatrixFixed.h>

#include <Eigen/Core>
#include <cmath>
#include <memory>
#include <random>
#include <vector>

namespace dekf::rgbdsim
{
struct Box
{
    Eigen::Vector3d lo, hi;
    bool present = true;
};

struct WorldLandmark
{
    Eigen::Vector3d p;
    std::vector<float> desc;
    int object = -1;  ///< index into boxes, -1 = room wall
};

struct WorldConfig
{
    int width = 160, height = 120;
    double f = 130;
    double radius_m = 2.5, step_m = 0.05;
    int steps = 628;
    double detect_prob = 0.7;
    double wrong_desc_prob = 0.0;
    int clutter_per_step = 0;
    int wall_landmarks = 240;
    double desc_noise = 0.01;
    int desc_dim = 64;
    Eigen::Vector3d odo_sd{0.005, 0.005, 0.004};
    /// Share of each observation's error variance that is correlated from step to step (the
    /// rest is white): per landmark a first-order Gauss-Markov error in the sensor frame whose
    /// correlation falls as exp(-d / correlation_length_m) with the camera travel d. The
    /// observation's R stays the total variance. 0: white only (and the random stream of the
    /// white-only world unchanged).
    double correlated_share = 0.0;
    double correlation_length_m = 0.5;
    /// Where a landmark's keypoint lands on its surface moves with the view: per landmark a
    /// world-frame offset of this standard deviation (metres), a first-order Gauss-Markov
    /// process in the camera travel with correlation length view_wander_length_m, added to
    /// the observed point and not to R (the frontend does not know it). 0: none (and the
    /// random streams of the world unchanged).
    double view_wander_m = 0.0;
    double view_wander_length_m = 1.0;
};

class RgbdWorld
{
   public:
    Eigen::Vector3d room_lo{-5, -4, 0}, room_hi{5, 4, 3};
    std::vector<Box> boxes;
    std::vector<WorldLandmark> lms;
    WorldConfig cfg;
    mrpt::poses::CPose3D T_rc;
    Eigen::Vector3d x_true{0, 0, 0};
    std::vector<int> last_truth;  ///< ground-truth landmark per observation (-1 clutter)
    std::vector<std::vector<int>> visible_log;
    std::vector<std::vector<int>> hidden_log;  ///< in the frustum and range, occluded

    RgbdWorld(const WorldConfig& c, uint32_t seed)
        : cfg(c), rng_(seed), corr_rng_(seed ^ 0x5bd1e995u), wander_rng_(seed ^ 0x27d4eb2fu)
    {
        mrpt::math::CMatrixDouble33 R;
        // camera Z = robot X, camera X = -robot Y, camera Y = -robot Z
        R(0, 0) = 0, R(0, 1) = 0, R(0, 2) = 1;
        R(1, 0) = -1, R(1, 1) = 0, R(1, 2) = 0;
        R(2, 0) = 0, R(2, 1) = -1, R(2, 2) = 0;
        mrpt::math::CVectorFixedDouble<3> t;
        t[0] = 0, t[1] = 0, t[2] = 1.0;
        T_rc = mrpt::poses::CPose3D::FromRotationAndTranslation(R, t);
        std::uniform_real_distribution<double> u(0, 1);
        for (int i = 0; i < cfg.wall_landmarks; ++i)
        {
            const int w = i % 4;
            const double s = u(rng_), h = 0.3 + 2.4 * u(rng_);
            Eigen::Vector3d p;
            if (w == 0) p = {-4.8 + 9.6 * s, room_hi.y(), h};
            if (w == 1) p = {-4.8 + 9.6 * s, room_lo.y(), h};
            if (w == 2) p = {room_hi.x(), -3.8 + 7.6 * s, h};
            if (w == 3) p = {room_lo.x(), -3.8 + 7.6 * s, h};
            add(p, -1);
        }
        // Pillars (static occluders).
        boxes.push_back({{2.8, 1.8, 0}, {3.2, 2.2, 3}});
        boxes.push_back({{-2.4, -3.1, 0}, {-2.0, -2.7, 3}});
        // Object A (moved): a 0.5 m cube against the y = -4 wall; 10 landmarks on its front.
        a_ = static_cast<int>(boxes.size());
        boxes.push_back({{-1.75, -4.0, 0}, {-1.25, -3.5, 0.5}});
        for (int i = 0; i < 10; ++i) add({-1.7 + 0.4 * u(rng_), -3.5, 0.05 + 0.4 * u(rng_)}, a_);
        // Object B (removed): a 0.4 m cube against the y = +4 wall; 5 landmarks on its front.
        b_ = static_cast<int>(boxes.size());
        boxes.push_back({{-1.2, 3.6, 0}, {-0.8, 4.0, 0.4}});
        for (int i = 0; i < 5; ++i) add({-1.15 + 0.3 * u(rng_), 3.6, 0.05 + 0.3 * u(rng_)}, b_);
        x_true = {cfg.radius_m, 0, M_PI / 2};
        if (cfg.correlated_share > 0)
            for (size_t j = 0; j < lms.size(); ++j)
                corr_.emplace_back(n_(corr_rng_), n_(corr_rng_), n_(corr_rng_));
        if (cfg.view_wander_m > 0)
            for (size_t j = 0; j < lms.size(); ++j)
                wander_.push_back(cfg.view_wander_m * Eigen::Vector3d(n_(wander_rng_),
                                                                      n_(wander_rng_),
                                                                      n_(wander_rng_)));
    }

    int objectA() const { return a_; }
    int objectB() const { return b_; }
    bool isMovedOrRemoved(int truth) const
    {
        return truth >= 0 && (lms[truth].object == a_ || lms[truth].object == b_);
    }

    /// Moves object A to the x = +5 wall and removes object B.
    void change()
    {
        const Eigen::Vector3d from = boxes[a_].lo;
        boxes[a_].lo = {4.5, 1.25, 0};
        boxes[a_].hi = {5.0, 1.75, 0.5};
        // Rigid move: the front face (y = -3.5, facing +y) becomes x = 4.5 facing -x.
        for (auto& l : lms)
            if (l.object == a_)
            {
                const Eigen::Vector3d r = l.p - from;  // in [0,0.5] x {0.5} x [0,0.5]
                l.p = {4.5, 1.25 + r.x(), r.z()};
            }
        boxes[b_].present = false;
        for (auto& l : lms)
            if (l.object == b_) l.p = {1e3, 1e3, 1e3};
    }

    core::Step next(size_t k)
    {
        core::Step s;
        s.index = k;
        s.stamp = mrpt::Clock::fromDouble(0.1 * static_cast<double>(k));
        s.source = "rgbd world step " + std::to_string(k);
        s.model = core::ObservationModel::Point3D;
        s.T_robot_sensor = T_rc;
        s.fov.min_range_m = 0.3;
        s.fov.max_range_m = 7.0;
        s.fov.fov_h_rad = 2 * std::atan(0.5 * cfg.width / cfg.f);
        s.fov.fov_v_rad = 2 * std::atan(0.5 * cfg.height / cfg.f);
        if (k > 0)
        {
            const double dth = cfg.step_m / cfg.radius_m;
            const Eigen::Vector3d u(2 * cfg.radius_m * std::sin(dth / 2), 0, dth);
            x_true = backend::composePose(x_true, u);
            if (cfg.correlated_share > 0)
            {
                const double rho = std::exp(-cfg.step_m / cfg.correlation_length_m);
                const double w = std::sqrt(1 - rho * rho);
                for (auto& b : corr_)
                    b = rho * b + w * Eigen::Vector3d(n_(corr_rng_), n_(corr_rng_), n_(corr_rng_));
            }
            if (cfg.view_wander_m > 0)
            {
                const double rho = std::exp(-cfg.step_m / cfg.view_wander_length_m);
                const double w = cfg.view_wander_m * std::sqrt(1 - rho * rho);
                for (auto& b : wander_)
                    b = rho * b +
                        w * Eigen::Vector3d(n_(wander_rng_), n_(wander_rng_), n_(wander_rng_));
            }
            core::Motion m;
            m.delta = u + Eigen::Vector3d(cfg.odo_sd[0] * n_(rng_), cfg.odo_sd[1] * n_(rng_),
                                          cfg.odo_sd[2] * n_(rng_));
            m.cov = cfg.odo_sd.cwiseProduct(cfg.odo_sd).asDiagonal();
            s.motions.push_back(m);
        }
        auto f = std::make_shared<core::RgbdFrame>();
        f->width = cfg.width, f->height = cfg.height;
        f->fx = f->fy = cfg.f;
        f->cx = 0.5 * (cfg.width - 1), f->cy = 0.5 * (cfg.height - 1);
        f->T_robot_camera = T_rc;
        render(*f);
        std::uniform_real_distribution<double> u(0, 1);
        last_truth.clear();
        std::vector<int> vis, hid;
        for (size_t j = 0; j < lms.size(); ++j)
        {
            const Eigen::Vector3d pc = backend::pointInSensor(x_true, lms[j].p, T_rc);
            if (pc.z() < 0.3 || pc.z() > 7.0) continue;
            const double uu = f->fx * pc.x() / pc.z() + f->cx, vv = f->fy * pc.y() / pc.z() + f->cy;
            const int ui = static_cast<int>(std::lround(uu)),
                      vi = static_cast<int>(std::lround(vv));
            if (ui < 0 || vi < 0 || ui >= cfg.width || vi >= cfg.height) continue;
            if (std::abs(f->depthAt(ui, vi) - pc.z()) > 0.03 + 0.01 * pc.z())
            {
                hid.push_back(static_cast<int>(j));
                continue;
            }
            vis.push_back(static_cast<int>(j));
            if (u(rng_) > cfg.detect_prob) continue;
            const double sxy = 0.002 + 0.002 * pc.z(), sz = 0.003 + 0.003 * pc.z() * pc.z();
            core::LandmarkObservation o;
            o.z = pc + Eigen::Vector3d(sxy * n_(rng_), sxy * n_(rng_), sz * n_(rng_));
            if (cfg.correlated_share > 0)
            {
                // Same total variance: white share sqrt(1 - c), correlated share sqrt(c).
                const double c = cfg.correlated_share;
                o.z = pc + std::sqrt(1 - c) * (o.z - pc) +
                      std::sqrt(c) * corr_[j].cwiseProduct(Eigen::Vector3d(sxy, sxy, sz));
            }
            if (cfg.view_wander_m > 0)
                o.z += backend::pointInSensor(x_true, lms[j].p + wander_[j], T_rc) - pc;
            o.R = Eigen::Vector3d(sxy * sxy, sxy * sxy, sz * sz).asDiagonal();
            size_t dj = j;
            if (cfg.wrong_desc_prob > 0 && u(rng_) < cfg.wrong_desc_prob)
                dj = static_cast<size_t>(u(rng_) * static_cast<double>(lms.size())) % lms.size();
            o.descriptor = noisy(lms[dj].desc);
            o.u_px = uu, o.v_px = vv;
            o.response = 100 + 1000 * u(rng_);
            o.size_px = 10;
            s.observations.push_back(std::move(o));
            last_truth.push_back(static_cast<int>(j));
        }
        for (int c = 0; c < cfg.clutter_per_step; ++c)
        {
            // A spurious feature: random pixel on the depth image, random descriptor, seen once.
            const int ui = static_cast<int>(u(rng_) * cfg.width) % cfg.width;
            const int vi = static_cast<int>(u(rng_) * cfg.height) % cfg.height;
            const double d = f->depthAt(ui, vi);
            if (!(d > 0.3 && d < 7.0)) continue;
            core::LandmarkObservation o;
            o.z = Eigen::Vector3d((ui - f->cx) / f->fx * d, (vi - f->cy) / f->fy * d, d);
            const double sxy = 0.002 + 0.002 * d, sz = 0.003 + 0.003 * d * d;
            o.R = Eigen::Vector3d(sxy * sxy, sxy * sxy, sz * sz).asDiagonal();
            o.descriptor = randomDesc();
            o.u_px = ui, o.v_px = vi;
            o.response = 50 * u(rng_);
            s.observations.push_back(std::move(o));
            last_truth.push_back(-1);
        }
        visible_log.push_back(vis);
        hidden_log.push_back(hid);
        s.rgbd = f;
        return s;
    }

   private:
    void add(const Eigen::Vector3d& p, int object) { lms.push_back({p, randomDesc(), object}); }

    std::vector<float> randomDesc()
    {
        std::vector<float> d(static_cast<size_t>(cfg.desc_dim));
        double n = 0;
        for (auto& v : d) v = static_cast<float>(n_(rng_)), n += v * v;
        for (auto& v : d) v = static_cast<float>(v / std::sqrt(n));
        return d;
    }
    std::vector<float> noisy(const std::vector<float>& d0)
    {
        std::vector<float> d(d0);
        double n = 0;
        for (auto& v : d) v += static_cast<float>(cfg.desc_noise * n_(rng_)), n += v * v;
        for (auto& v : d) v = static_cast<float>(v / std::sqrt(n));
        return d;
    }

    /// Ray casting: the room's inner walls, then every present box.
    void render(core::RgbdFrame& f) const
    {
        const mrpt::poses::CPose3D Tw =
            mrpt::poses::CPose3D(x_true[0], x_true[1], 0, x_true[2], 0, 0) + T_rc;
        Eigen::Matrix3d Rw;
        for (int r = 0; r < 3; ++r)
            for (int c = 0; c < 3; ++c) Rw(r, c) = Tw.getRotationMatrix()(r, c);
        const Eigen::Vector3d o(Tw.x(), Tw.y(), Tw.z());
        f.depth_m.assign(static_cast<size_t>(f.width) * f.height, 0.0f);
        for (int v = 0; v < f.height; ++v)
            for (int u = 0; u < f.width; ++u)
            {
                const Eigen::Vector3d d =
                    Rw * Eigen::Vector3d((u - f.cx) / f.fx, (v - f.cy) / f.fy, 1.0);
                double t_best = slabExit(o, d, room_lo, room_hi);
                for (const auto& b : boxes)
                {
                    if (!b.present) continue;
                    const double t = slabEntry(o, d, b.lo, b.hi);
                    if (t > 0 && t < t_best) t_best = t;
                }
                f.depth_m[static_cast<size_t>(v) * f.width + u] = static_cast<float>(t_best);
            }
    }
    static double slabExit(const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                           const Eigen::Vector3d& lo, const Eigen::Vector3d& hi)
    {
        double t = 1e9;
        for (int a = 0; a < 3; ++a)
        {
            if (std::abs(d[a]) < 1e-12) continue;
            t = std::min(t, ((d[a] > 0 ? hi[a] : lo[a]) - o[a]) / d[a]);
        }
        return t;
    }
    static double slabEntry(const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                            const Eigen::Vector3d& lo, const Eigen::Vector3d& hi)
    {
        double t0 = -1e9, t1 = 1e9;
        for (int a = 0; a < 3; ++a)
        {
            if (std::abs(d[a]) < 1e-12)
            {
                if (o[a] < lo[a] || o[a] > hi[a]) return -1;
                continue;
            }
            double ta = (lo[a] - o[a]) / d[a], tb = (hi[a] - o[a]) / d[a];
            if (ta > tb) std::swap(ta, tb);
            t0 = std::max(t0, ta);
            t1 = std::min(t1, tb);
        }
        return t0 <= t1 ? t0 : -1;
    }

    std::mt19937 rng_;
    std::normal_distribution<double> n_{0, 1};
    std::mt19937 corr_rng_;                ///< the correlated errors' own stream
    std::mt19937 wander_rng_;              ///< the view wander's own stream
    std::vector<Eigen::Vector3d> corr_;    ///< per landmark, standard normal (correlated_share)
    std::vector<Eigen::Vector3d> wander_;  ///< per landmark, metres (view_wander_m)
    int a_ = -1, b_ = -1;
};

}  // namespace dekf::rgbdsim
