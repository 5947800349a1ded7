#pragma once
/// A small ray-cast scene for the static-map tests and benchmark: floor z = 0, walls x = 3,
/// y = -2, y = 2 and an axis-aligned box standing on the floor, seen by a camera on a planar
/// robot. Also a Backend with fixed robot, landmarks and associations.

#include <dekf/core/Stages.h>
#include <mrpt/poses/CPose3D.h>

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cmath>
#include <limits>
#include <memory>
#include <random>
#include <vector>

namespace dekf::mapping::test
{
enum Label : uint8_t
{
    kNothing = 0,
    kFloor = 1,
    kWall = 2,
    kBox = 3
};

struct Box
{
    Eigen::Vector3d lo{2.6, -0.25, 0.0}, hi{3.0, 0.25, 0.5};
    bool contains(const Eigen::Vector3d& p, double m) const
    {
        return (p.array() >= lo.array() - m).all() && (p.array() <= hi.array() + m).all();
    }
    /// Distance to the box surface.
    double surfaceDistance(const Eigen::Vector3d& p) const
    {
        const Eigen::Vector3d c = p.cwiseMax(lo).cwiseMin(hi);
        const double out = (p - c).norm();
        if (out > 0) return out;
        const Eigen::Vector3d a = p - lo, b = hi - p;
        return std::min(a.minCoeff(), b.minCoeff());
    }
};

struct Scene
{
    double wall_x = 3.0, wall_y = 2.0, ceiling_z = 2.5;
    bool has_box = true;
    Box box;
    double noise_coeff_per_m = 0.001;  ///< sigma = coeff * z^2

    /// Distance of p to the nearest true surface.
    double surfaceDistance(const Eigen::Vector3d& p) const
    {
        double d = std::min({std::abs(p.z()), std::abs(p.x() - wall_x),
                             std::abs(std::abs(p.y()) - wall_y), std::abs(p.z() - ceiling_z)});
        if (has_box) d = std::min(d, box.surfaceDistance(p));
        return d;
    }
};

inline mrpt::poses::CPose3D robotCamera(double height_m = 0.8, double tilt_down_deg = 15.0)
{
    return mrpt::poses::CPose3D(0, 0, height_m, 0, mrpt::DEG2RAD(tilt_down_deg), 0) +
           mrpt::poses::CPose3D(0, 0, 0, mrpt::DEG2RAD(-90.0), 0, mrpt::DEG2RAD(-90.0));
}

/// Renders the scene from robot pose (x, y, theta); labels per pixel (Label).
inline std::shared_ptr<core::RgbdFrame> renderFrame(const Scene& sc, const Eigen::Vector3d& robot,
                                                    int w, int h, uint32_t seed,
                                                    std::vector<uint8_t>* labels = nullptr)
{
    auto f = std::make_shared<core::RgbdFrame>();
    f->width = w;
    f->height = h;
    f->fx = f->fy = 525.0 * w / 640.0;
    f->cx = (w - 1) / 2.0;
    f->cy = (h - 1) / 2.0;
    f->T_robot_camera = robotCamera();
    f->depth_m.assign(static_cast<size_t>(w) * h, 0.0f);
    f->bgr.assign(static_cast<size_t>(w) * h * 3, 0);
    if (labels) labels->assign(static_cast<size_t>(w) * h, kNothing);
    const mrpt::poses::CPose3D T_wc =
        mrpt::poses::CPose3D(robot.x(), robot.y(), 0, robot.z(), 0, 0) + f->T_robot_camera;
    const Eigen::Matrix3d R = T_wc.getRotationMatrix().asEigen();
    const Eigen::Vector3d o(T_wc.x(), T_wc.y(), T_wc.z());
    std::mt19937 rng(seed);
    std::normal_distribution<double> n01(0.0, 1.0);
    for (int v = 0; v < h; ++v)
        for (int u = 0; u < w; ++u)
        {
            const Eigen::Vector3d dc((u - f->cx) / f->fx, (v - f->cy) / f->fy, 1.0);
            const Eigen::Vector3d dw = R * dc;  // t along dw equals the depth
            double best = std::numeric_limits<double>::infinity();
            uint8_t lab = kNothing;
            auto hitPlane = [&](int axis, double value, uint8_t l)
            {
                if (std::abs(dw[axis]) < 1e-12) return;
                const double t = (value - o[axis]) / dw[axis];
                if (t > 1e-6 && t < best)
                {
                    best = t;
                    lab = l;
                }
            };
            hitPlane(2, 0.0, kFloor);
            hitPlane(2, sc.ceiling_z, kWall);
            hitPlane(0, sc.wall_x, kWall);
            hitPlane(1, sc.wall_y, kWall);
            hitPlane(1, -sc.wall_y, kWall);
            if (sc.has_box)
            {
                double t0 = 0, t1 = std::numeric_limits<double>::infinity();
                bool ok = true;
                for (int a = 0; a < 3 && ok; ++a)
                {
                    if (std::abs(dw[a]) < 1e-12)
                    {
                        if (o[a] < sc.box.lo[a] || o[a] > sc.box.hi[a]) ok = false;
                        continue;
                    }
                    double ta = (sc.box.lo[a] - o[a]) / dw[a], tb = (sc.box.hi[a] - o[a]) / dw[a];
                    if (ta > tb) std::swap(ta, tb);
                    t0 = std::max(t0, ta);
                    t1 = std::min(t1, tb);
                    if (t0 > t1) ok = false;
                }
                if (ok && t0 > 1e-6 && t0 <= best)
                {
                    best = t0;
                    lab = kBox;
                }
            }
            const size_t i = static_cast<size_t>(v) * w + u;
            const double noise = sc.noise_coeff_per_m * best * best * n01(rng);
            if (std::isfinite(best) && best > 0.3 && best < 6.0)
                f->depth_m[i] = static_cast<float>(best + noise);
            const Eigen::Vector3d pw = o + best * dw;
            const bool checker = (static_cast<int>(std::floor(pw.x() * 5) + std::floor(pw.y() * 5) +
                                                   std::floor(pw.z() * 5)) &
                                  1) != 0;
            const uint8_t base = checker ? 200 : 90;
            f->bgr[3 * i + 0] = lab == kBox ? 30 : base;
            f->bgr[3 * i + 1] = lab == kFloor ? 60 : base;
            f->bgr[3 * i + 2] = lab == kBox ? 220 : base;
            if (labels) (*labels)[i] = lab;
        }
    return f;
}

/// A Backend with a fixed estimate, set by the test before each Mapping::update.
class FakeBackend : public core::Backend
{
   public:
    core::RobotEstimate robot_est;
    std::vector<core::LandmarkEstimate> lms;
    std::vector<core::LandmarkId> assoc;

    void configure(const core::Config&, const std::string&) override {}
    void process(const core::Step&) override {}
    core::RobotEstimate robot() const override { return robot_est; }
    std::vector<core::LandmarkEstimate> landmarks() const override { return lms; }
    std::vector<core::StateEvent> takeEvents() override { return {}; }
    core::BackendStats stats() const override { return {}; }
    std::string policy() const override { return "fake"; }
    std::vector<core::LandmarkId> associations() const override { return assoc; }
};

}  // namespace dekf::mapping::test
