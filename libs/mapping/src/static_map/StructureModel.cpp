#include "StructureModel.h"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <random>

namespace dekf::mapping::detail
{
bool StructureModel::isStructure(const Eigen::Vector3f& q) const
{
    if (has_floor_ && height(q) < p_.floor_band_m) return true;
    const Eigen::Vector3d x = q.cast<double>();
    // A point on a dominant plane is structure only near the extent the plane was fitted
    // on (its inliers' bounding box, one keyframe up to plane_max_depth_m): 0.2 m, ten
    // voxels of the default 2 cm grid, takes in the plane's noisy border without extending
    // a wall or a table top to other surfaces in its plane far away.
    constexpr double kBoxMargin = 0.2;
    for (const auto& pl : planes_)
    {
        if (std::abs(pl.n.dot(x) + pl.d) > p_.plane_band_m) continue;
        if ((x.array() < pl.lo.array() - kBoxMargin).any() ||
            (x.array() > pl.hi.array() + kBoxMargin).any())
            continue;
        return true;
    }
    return false;
}

void StructureModel::mergePlane(const StructurePlane& pl)
{
    for (auto& q : planes_)
    {
        const double c = q.n.dot(pl.n);
        if (std::abs(c) < std::cos(5.0 * M_PI / 180.0)) continue;
        const double d = c > 0 ? pl.d : -pl.d;
        if (std::abs(q.d - d) > 0.05) continue;
        // Same plane: keep the better supported equation, widen the box.
        if (pl.support > q.support)
        {
            q.n = c > 0 ? pl.n : Eigen::Vector3d(-pl.n);
            q.d = d;
            q.support = pl.support;
        }
        q.lo = q.lo.cwiseMin(pl.lo);
        q.hi = q.hi.cwiseMax(pl.hi);
        return;
    }
    constexpr size_t kMaxPlanes = 64;
    if (planes_.size() < kMaxPlanes) planes_.push_back(pl);
}

void StructureModel::detectPlanes(const std::vector<Eigen::Vector3f>& p_world,
                                  const std::vector<float>& depth, size_t frame_index)
{
    if (p_.max_planes_per_keyframe == 0) return;
    std::vector<Eigen::Vector3d> pts;
    pts.reserve(depth.size());
    for (size_t i = 0; i < depth.size(); ++i)
        if (depth[i] > 0 && depth[i] <= p_.plane_max_depth_m &&
            (!has_floor_ || height(p_world[i]) >= p_.floor_band_m))
            pts.push_back(p_world[i].cast<double>());
    const size_t n_all = pts.size();
    if (n_all < 50) return;
    // Evaluate hypotheses on at most 2000 points (a fixed stride keeps it deterministic).
    std::mt19937 rng(static_cast<uint32_t>(1000003u * (frame_index + 1)));
    // Walls and ceilings are level: a tilted plane through an object face and the wall strip
    // beside it must not pass as a wall.
    const double tilt = p_.plane_max_tilt_deg * M_PI / 180.0;
    const Eigen::Vector3d up_d = up_.cast<double>();
    const double cos_tol = std::cos(tilt), sin_tol = std::sin(tilt);
    std::vector<uint8_t> used(n_all, 0);
    for (int k = 0; k < p_.max_planes_per_keyframe; ++k)
    {
        std::vector<size_t> idx;
        for (size_t i = 0; i < n_all; ++i)
            if (!used[i]) idx.push_back(i);
        if (idx.size() < 50) break;
        const size_t step = std::max<size_t>(1, idx.size() / 2000);
        std::uniform_int_distribution<size_t> pick(0, idx.size() - 1);
        size_t best_count = 0;
        Eigen::Vector3d best_n = Eigen::Vector3d::UnitZ();
        double best_d = 0;
        for (int it = 0; it < p_.plane_ransac_iterations; ++it)
        {
            const Eigen::Vector3d& a = pts[idx[pick(rng)]];
            const Eigen::Vector3d& b = pts[idx[pick(rng)]];
            const Eigen::Vector3d& c = pts[idx[pick(rng)]];
            Eigen::Vector3d nrm = (b - a).cross(c - a);
            const double len = nrm.norm();
            if (len < 1e-9) continue;
            nrm /= len;
            const double nz = up_d.dot(nrm);  // against up: level planes
            const bool vertical = std::abs(nz) < sin_tol;
            const bool horizontal = std::abs(nz) > cos_tol;
            if (!vertical && !horizontal) continue;
            const double d = -nrm.dot(a);
            size_t count = 0;
            for (size_t j = 0; j < idx.size(); j += step)
                if (std::abs(nrm.dot(pts[idx[j]]) + d) < p_.plane_ransac_dist_m) ++count;
            if (count > best_count)
            {
                best_count = count;
                best_n = nrm;
                best_d = d;
            }
        }
        if (best_count == 0) break;
        // Inliers over all points, least-squares refit (PCA), extent along the plane.
        std::vector<size_t> in;
        for (size_t i : idx)
            if (std::abs(best_n.dot(pts[i]) + best_d) < p_.plane_ransac_dist_m) in.push_back(i);
        if (in.size() < 3 || static_cast<double>(in.size()) < p_.plane_min_share * n_all) break;
        Eigen::Vector3d mean = Eigen::Vector3d::Zero();
        for (size_t i : in) mean += pts[i];
        mean /= static_cast<double>(in.size());
        Eigen::Matrix3d C = Eigen::Matrix3d::Zero();
        for (size_t i : in) C += (pts[i] - mean) * (pts[i] - mean).transpose();
        Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(C);
        Eigen::Vector3d nrm = es.eigenvectors().col(0).normalized();
        for (size_t i : in) used[i] = 1;
        const double nz = up_d.dot(nrm);
        const bool vertical = std::abs(nz) < sin_tol;
        const bool horizontal = std::abs(nz) > cos_tol;
        if (!vertical && !horizontal) continue;
        StructurePlane pl;
        pl.n = nrm;
        pl.d = -nrm.dot(mean);
        pl.lo = Eigen::Vector3d::Constant(std::numeric_limits<double>::max());
        pl.hi = -pl.lo;
        for (size_t i : in)
        {
            pl.lo = pl.lo.cwiseMin(pts[i]);
            pl.hi = pl.hi.cwiseMax(pts[i]);
        }
        // Extent: the longest run of occupied 10 cm bins along an in-plane horizontal axis, so
        // that coplanar pieces far apart (a box face and a strip of a side wall) do not add up.
        auto longestRun = [&](const Eigen::Vector3d& axis)
        {
            constexpr double kBin = 0.10;
            std::map<int64_t, int> bins;
            for (size_t i : in) ++bins[static_cast<int64_t>(std::floor(axis.dot(pts[i]) / kBin))];
            // a bin counts when it holds at least a quarter of the mean bin count (a plane
            // grazing the noise tail of another surface leaves sparse bins)
            double mean = 0;
            for (const auto& kv : bins) mean += kv.second;
            mean /= static_cast<double>(std::max<size_t>(1, bins.size()));
            const double min_count = std::max(3.0, 0.25 * mean);
            double best_run = 0, run = 0;
            int64_t prev = std::numeric_limits<int64_t>::min();
            for (const auto& kv : bins)
            {
                if (kv.second < min_count) continue;
                run = (kv.first == prev + 1) ? run + kBin : kBin;
                prev = kv.first;
                best_run = std::max(best_run, run);
            }
            return best_run;
        };
        // Horizontal axes: x and y of a level world, else two orthogonal to up.
        const Eigen::Vector3d h1 =
            up_d == Eigen::Vector3d::UnitZ()
                ? Eigen::Vector3d::UnitX()
                : (std::abs(up_d.x()) < 0.9 ? up_d.cross(Eigen::Vector3d::UnitX())
                                            : up_d.cross(Eigen::Vector3d::UnitY()))
                      .normalized();
        const Eigen::Vector3d h2 =
            up_d == Eigen::Vector3d::UnitZ() ? Eigen::Vector3d::UnitY() : up_d.cross(h1);
        const double extent = vertical ? longestRun(nrm.cross(up_d).normalized())
                                       : std::max(longestRun(h1), longestRun(h2));
        if (extent < p_.plane_min_extent_m) continue;
        pl.support = in.size();
        mergePlane(pl);
    }
}
}  // namespace dekf::mapping::detail
