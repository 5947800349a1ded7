#include "Segmentation.h"

#include <algorithm>
#include <cmath>
#include <deque>
#include <limits>
#include <map>
#include <unordered_map>

namespace dekf::mapping::detail
{
void buildGrid(const core::RgbdFrame& f, const mrpt::poses::CPose3D& T_wc, int depth_stride_px,
               FrameGrid& g)
{
    const int s = depth_stride_px;
    g.gw = (f.width + s - 1) / s;
    g.gh = (f.height + s - 1) / s;
    const size_t n = static_cast<size_t>(g.gw) * g.gh;
    g.p_world.assign(n, Eigen::Vector3f::Zero());
    g.depth.assign(n, 0.0f);
    g.structure.assign(n, 0);
    g.member.assign(n, 0);
    const Eigen::Matrix3f R = T_wc.getRotationMatrix().asEigen().cast<float>();
    const Eigen::Vector3f t(static_cast<float>(T_wc.x()), static_cast<float>(T_wc.y()),
                            static_cast<float>(T_wc.z()));
    const float ifx = static_cast<float>(1.0 / f.fx), ify = static_cast<float>(1.0 / f.fy);
    const float cx = static_cast<float>(f.cx), cy = static_cast<float>(f.cy);
    for (int gy = 0; gy < g.gh; ++gy)
        for (int gx = 0; gx < g.gw; ++gx)
        {
            const int u = gx * s, v = gy * s;
            const float d = f.depth_m[static_cast<size_t>(v) * f.width + u];
            if (!(d > 0.0f) || !std::isfinite(d)) continue;
            const size_t i = g.index(gx, gy);
            g.depth[i] = d;
            const Eigen::Vector3f pc((u - cx) * ifx * d, (v - cy) * ify * d, d);
            g.p_world[i] = R * pc + t;
        }
}

void segmentFrame(const StaticMapParams& p, const core::RgbdFrame& f,
                  const mrpt::poses::CPose3D& T_wc, const std::vector<core::LandmarkEstimate>& lms,
                  const std::vector<std::pair<double, double>>& dynamic_px, FrameGrid& g)
{
    const int s = p.depth_stride_px;
    // Seeds: grid cells with a surface, and the 3-D places they stand for.
    std::vector<size_t> seed_cells;
    std::vector<Eigen::Vector3f> seed_points;
    std::map<core::LandmarkId, const core::LandmarkEstimate*> dyn;
    for (const auto& l : lms)
        if (l.cls == core::LandmarkClass::Dynamic) dyn[l.id] = &l;
    if (dyn.empty()) return;

    // (a) pixels of this frame's observations associated with a dynamic landmark
    for (const auto& [u_px, v_px] : dynamic_px)
    {
        const int gx0 = static_cast<int>(std::lround(u_px / s));
        const int gy0 = static_cast<int>(std::lround(v_px / s));
        // nearest valid cell within one cell
        size_t best = std::numeric_limits<size_t>::max();
        int best_d2 = 100;
        for (int dy = -1; dy <= 1; ++dy)
            for (int dx = -1; dx <= 1; ++dx)
            {
                const int gx = gx0 + dx, gy = gy0 + dy;
                if (gx < 0 || gy < 0 || gx >= g.gw || gy >= g.gh) continue;
                const size_t i = g.index(gx, gy);
                if (g.depth[i] <= 0) continue;
                if (dx * dx + dy * dy < best_d2)
                {
                    best_d2 = dx * dx + dy * dy;
                    best = i;
                }
            }
        if (best != std::numeric_limits<size_t>::max())
        {
            seed_cells.push_back(best);
            seed_points.push_back(g.p_world[best]);
        }
    }
    // (b) the places (new and old) of dynamic landmarks, where the frame shows a surface there
    const mrpt::poses::CPose3D T_cw = -T_wc;
    auto seedAtPlace = [&](const Eigen::Vector3d& pw)
    {
        double cxp, cyp, czp;
        T_cw.composePoint(pw.x(), pw.y(), pw.z(), cxp, cyp, czp);
        if (czp <= 0.05) return;
        const double u = f.fx * cxp / czp + f.cx, v = f.fy * cyp / czp + f.cy;
        const int gx0 = static_cast<int>(std::lround(u / s));
        const int gy0 = static_cast<int>(std::lround(v / s));
        const Eigen::Vector3f q = pw.cast<float>();
        size_t best = std::numeric_limits<size_t>::max();
        float best_dist = static_cast<float>(p.seed_surface_tol_m);
        for (int dy = -2; dy <= 2; ++dy)
            for (int dx = -2; dx <= 2; ++dx)
            {
                const int gx = gx0 + dx, gy = gy0 + dy;
                if (gx < 0 || gy < 0 || gx >= g.gw || gy >= g.gh) continue;
                const size_t i = g.index(gx, gy);
                if (g.depth[i] <= 0) continue;
                const float dist = (g.p_world[i] - q).norm();
                if (dist <= best_dist)
                {
                    best_dist = dist;
                    best = i;
                }
            }
        if (best == std::numeric_limits<size_t>::max()) return;
        seed_cells.push_back(best);
        seed_points.push_back(q);
    };
    for (const auto& kv : dyn)
    {
        const auto& l = *kv.second;
        if (l.located) seedAtPlace(l.p_world);
        if (l.has_old_place) seedAtPlace(l.p_old);
    }
    if (seed_cells.empty()) return;

    // Region growing on the decimated grid: 3-D link between 4-neighbours, bounded distance to
    // the nearest seed; structure cells (floor band, dominant planes) join but do not grow.
    const float r2 = static_cast<float>(p.segment_max_radius_m * p.segment_max_radius_m);
    auto nearSeed = [&](const Eigen::Vector3f& q)
    {
        for (const auto& sp : seed_points)
            if ((q - sp).squaredNorm() <= r2) return true;
        return false;
    };
    const float spacing_per_m = static_cast<float>(s / f.fx);
    std::deque<size_t> queue;
    for (size_t c : seed_cells)
    {
        if (g.member[c]) continue;
        g.member[c] = 1;
        if (!g.structure[c]) queue.push_back(c);
    }
    const int dxs[4] = {1, -1, 0, 0}, dys[4] = {0, 0, 1, -1};
    while (!queue.empty())
    {
        const size_t c = queue.front();
        queue.pop_front();
        const int gx = static_cast<int>(c % g.gw), gy = static_cast<int>(c / g.gw);
        const float link =
            static_cast<float>(p.segment_link_m) +
            static_cast<float>(p.segment_link_footprints) * spacing_per_m * g.depth[c];
        for (int k = 0; k < 4; ++k)
        {
            const int nx = gx + dxs[k], ny = gy + dys[k];
            if (nx < 0 || ny < 0 || nx >= g.gw || ny >= g.gh) continue;
            const size_t nb = g.index(nx, ny);
            if (g.member[nb] || g.depth[nb] <= 0) continue;
            if ((g.p_world[nb] - g.p_world[c]).norm() > link) continue;
            if (!nearSeed(g.p_world[nb])) continue;
            g.member[nb] = 1;
            if (!g.structure[nb]) queue.push_back(nb);
        }
    }
}

SeedBall::SeedBall(const std::vector<Eigen::Vector3f>& seed_points, double radius_m)
    : points(seed_points), r2(static_cast<float>(radius_m * radius_m))
{
    lo = Eigen::Vector3f::Constant(std::numeric_limits<float>::max());
    hi = -lo;
    for (const auto& sp : points)
    {
        lo = lo.cwiseMin(sp);
        hi = hi.cwiseMax(sp);
    }
    lo.array() -= static_cast<float>(radius_m);
    hi.array() += static_cast<float>(radius_m);
}

bool SeedBall::contains(const Eigen::Vector3f& c) const
{
    if ((c.array() < lo.array()).any() || (c.array() > hi.array()).any()) return false;
    for (const auto& sp : points)
        if ((c - sp).squaredNorm() <= r2) return true;
    return false;
}

void growInMap(const StaticMapParams& p, const VoxelMap& voxels, const StructureModel& structure,
               const std::vector<uint64_t>& seed_keys, const SeedBall& ball,
               std::vector<MapCand>& members)
{
    // Candidates: voxels within segment_max_radius_m of a seed point. Growth from the seed
    // voxels over centroids closer than map_link_m, structure voxels terminal. The neighbours of
    // a voxel are looked up in the voxel map at the index offsets whose voxel boxes are closer
    // than the link, so the cost follows the region grown, not the map size (the region is the
    // same as over all candidates: reachability does not depend on the visiting order).
    members.clear();
    const float link2 = static_cast<float>(p.map_link_m * p.map_link_m);
    const int reach = static_cast<int>(std::floor(p.map_link_m / p.voxel_size_m)) + 1;
    std::vector<VoxelIndex> offsets;
    for (int dz = -reach; dz <= reach; ++dz)
        for (int dy = -reach; dy <= reach; ++dy)
            for (int dx = -reach; dx <= reach; ++dx)
            {
                auto gap = [&](int d) { return std::max(0, std::abs(d) - 1) * p.voxel_size_m; };
                const double g2 = gap(dx) * gap(dx) + gap(dy) * gap(dy) + gap(dz) * gap(dz);
                if (g2 <= p.map_link_m * p.map_link_m && (dx || dy || dz))
                    offsets.push_back({dx, dy, dz});
            }
    std::unordered_map<uint64_t, uint8_t> seen;  // 1 = member, 0 = outside the balls
    std::deque<size_t> queue;
    auto take = [&](uint64_t key, const Eigen::Vector3f& c)
    {
        const bool is_structure = structure.isStructure(c);
        members.push_back({key, c, is_structure, true});
        if (!is_structure) queue.push_back(members.size() - 1);
    };
    for (uint64_t k : seed_keys)
    {
        const Voxel* v = voxels.find(k);
        if (v == nullptr || seen.count(k)) continue;
        const Eigen::Vector3f c = v->centroid();
        if (!ball.contains(c)) continue;
        seen[k] = 1;
        take(k, c);
    }
    while (!queue.empty())
    {
        const size_t i = queue.front();
        queue.pop_front();
        const Eigen::Vector3f ci = members[i].c;
        const VoxelIndex vi = unpackKey(members[i].key);
        for (const auto& o : offsets)
        {
            const uint64_t nk = packKey(vi.x + o.x, vi.y + o.y, vi.z + o.z);
            const Voxel* v = voxels.find(nk);
            if (v == nullptr) continue;
            if (seen.count(nk)) continue;  // a member, or outside the seeds' balls
            const Eigen::Vector3f cj = v->centroid();
            if ((cj - ci).squaredNorm() > link2) continue;
            const bool candidate = ball.contains(cj);
            seen.emplace(nk, candidate ? 1 : 0);
            if (candidate) take(nk, cj);
        }
    }
    // Sorted, so that the result does not depend on the visiting order.
    std::sort(members.begin(), members.end(),
              [](const MapCand& a, const MapCand& b) { return a.key < b.key; });
}

std::optional<RemovedRegion> removeMappedObjects(const StaticMapParams& p, VoxelMap& voxels,
                                                 const StructureModel& structure,
                                                 const std::vector<core::LandmarkEstimate>& lms)
{
    // Seeds: the places of dynamic landmarks where the map has a surface (a voxel centroid
    // within seed_surface_tol_m).
    std::vector<uint64_t> seed_keys;
    std::vector<Eigen::Vector3f> seed_points;
    const int reach = static_cast<int>(std::ceil(p.seed_surface_tol_m / p.voxel_size_m));
    auto seedAt = [&](const Eigen::Vector3d& pw)
    {
        const Eigen::Vector3f q = pw.cast<float>();
        const auto c = voxels.indexOf(q);
        float best = static_cast<float>(p.seed_surface_tol_m);
        uint64_t best_key = 0;
        bool found = false;
        for (int64_t dz = -reach; dz <= reach; ++dz)
            for (int64_t dy = -reach; dy <= reach; ++dy)
                for (int64_t dx = -reach; dx <= reach; ++dx)
                {
                    const uint64_t k = packKey(c.x + dx, c.y + dy, c.z + dz);
                    const Voxel* v = voxels.find(k);
                    if (v == nullptr) continue;
                    const float dist = (v->centroid() - q).norm();
                    if (dist <= best)
                    {
                        best = dist;
                        best_key = k;
                        found = true;
                    }
                }
        if (!found) return;
        seed_keys.push_back(best_key);
        seed_points.push_back(q);
    };
    for (const auto& l : lms)
    {
        if (l.cls != core::LandmarkClass::Dynamic) continue;
        if (l.located) seedAt(l.p_world);
        if (l.has_old_place) seedAt(l.p_old);
    }
    if (seed_keys.empty()) return std::nullopt;
    std::vector<MapCand> cands;
    const SeedBall ball(seed_points, p.segment_max_radius_m);
    growInMap(p, voxels, structure, seed_keys, ball, cands);
    // Remove the members (the caller frees their OctoMap cells: OctoMapLayer::releaseCells).
    RemovedRegion r{{}, ball};
    r.centroids.reserve(cands.size());
    for (const auto& c : cands)
    {
        voxels.erase(c.key);
        r.centroids.push_back(c.c);
    }
    return r;
}
}  // namespace dekf::mapping::detail
