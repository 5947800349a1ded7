#include <dekf/mapping/StaticMap.h>

#include <octomap/ColorOcTree.h>
#include <octomap/OcTree.h>

#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <ctime>
#include <deque>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <mutex>
#include <random>
#include <set>
#include <sstream>
#include <stdexcept>
#include <thread>
#include <unordered_map>

#include "OctoKeySet.h"
#include "PclExport.h"

namespace dekf::mapping
{
// --------------------------------------------------------------------------------------------
// Parameters
// --------------------------------------------------------------------------------------------
void StaticMapParams::load(const core::Config& cfg, const std::string& s)
{
    DEKF_LOAD(cfg, s, *this, keyframe_min_translation_m);
    DEKF_LOAD(cfg, s, *this, keyframe_min_rotation_deg);
    DEKF_LOAD(cfg, s, *this, keyframe_every_n_frames);
    DEKF_LOAD(cfg, s, *this, depth_stride_px);
    DEKF_LOAD(cfg, s, *this, max_depth_m);
    DEKF_LOAD(cfg, s, *this, voxel_size_m);
    DEKF_LOAD(cfg, s, *this, min_points_per_voxel);
    DEKF_LOAD(cfg, s, *this, max_map_voxels);
    DEKF_LOAD(cfg, s, *this, octomap_resolution_m);
    DEKF_LOAD(cfg, s, *this, octomap_ray_stride);
    DEKF_LOAD(cfg, s, *this, use_colour);
    DEKF_LOAD(cfg, s, *this, exclude_dynamic);
    DEKF_LOAD(cfg, s, *this, seed_surface_tol_m);
    DEKF_LOAD(cfg, s, *this, segment_max_radius_m);
    DEKF_LOAD(cfg, s, *this, segment_link_m);
    DEKF_LOAD(cfg, s, *this, segment_link_footprints);
    DEKF_LOAD(cfg, s, *this, map_link_m);
    DEKF_LOAD(cfg, s, *this, floor_band_m);
    DEKF_LOAD(cfg, s, *this, plane_band_m);
    DEKF_LOAD(cfg, s, *this, plane_min_extent_m);
    DEKF_LOAD(cfg, s, *this, plane_min_share);
    DEKF_LOAD(cfg, s, *this, plane_max_tilt_deg);
    DEKF_LOAD(cfg, s, *this, plane_max_depth_m);
    DEKF_LOAD(cfg, s, *this, plane_ransac_dist_m);
    DEKF_LOAD(cfg, s, *this, plane_ransac_iterations);
    DEKF_LOAD(cfg, s, *this, max_planes_per_keyframe);
    DEKF_LOAD(cfg, s, *this, detect_appeared);
    DEKF_LOAD(cfg, s, *this, detect_vanished);
    DEKF_LOAD(cfg, s, *this, appear_free_max_probability);
    DEKF_LOAD(cfg, s, *this, vanish_margin_m);
    DEKF_LOAD(cfg, s, *this, vanish_min_keyframes);
    DEKF_LOAD(cfg, s, *this, vanish_every_n_keyframes);
    DEKF_LOAD(cfg, s, *this, appear_margin_cells);
    DEKF_LOAD(cfg, s, *this, change_max_depth_m);
    DEKF_LOAD(cfg, s, *this, change_min_keyframes);
    DEKF_LOAD(cfg, s, *this, change_min_cluster_voxels);
    DEKF_LOAD(cfg, s, *this, async);
    DEKF_LOAD(cfg, s, *this, async_max_queued_keyframes);
    validate(cfg, s);
}

void StaticMapParams::validate(const core::Config& cfg, const std::string& s) const
{
    using core::checkNonNegative;
    using core::checkPositive;
    using core::checkRange;
    checkNonNegative(cfg, s, "keyframe_min_translation_m", keyframe_min_translation_m);
    checkRange(cfg, s, "keyframe_min_rotation_deg", keyframe_min_rotation_deg, 0.0, 180.0);
    checkRange(cfg, s, "keyframe_every_n_frames", keyframe_every_n_frames, 0, 1e6);
    checkRange(cfg, s, "depth_stride_px", depth_stride_px, 1, 64);
    checkPositive(cfg, s, "max_depth_m", max_depth_m);
    checkRange(cfg, s, "voxel_size_m", voxel_size_m, 0.002, 1.0);
    checkRange(cfg, s, "min_points_per_voxel", min_points_per_voxel, 1, 1e6);
    checkRange(cfg, s, "max_map_voxels", max_map_voxels, 1, 1e9);
    checkRange(cfg, s, "octomap_resolution_m", octomap_resolution_m, 0.005, 2.0);
    checkRange(cfg, s, "octomap_ray_stride", octomap_ray_stride, 1, 16);
    checkPositive(cfg, s, "seed_surface_tol_m", seed_surface_tol_m);
    checkPositive(cfg, s, "segment_max_radius_m", segment_max_radius_m);
    checkPositive(cfg, s, "segment_link_m", segment_link_m);
    checkNonNegative(cfg, s, "segment_link_footprints", segment_link_footprints);
    checkPositive(cfg, s, "map_link_m", map_link_m);
    checkNonNegative(cfg, s, "floor_band_m", floor_band_m);
    checkNonNegative(cfg, s, "plane_band_m", plane_band_m);
    checkPositive(cfg, s, "plane_min_extent_m", plane_min_extent_m);
    checkRange(cfg, s, "plane_min_share", plane_min_share, 0.0, 1.0);
    checkRange(cfg, s, "plane_max_tilt_deg", plane_max_tilt_deg, 0.1, 45.0);
    checkPositive(cfg, s, "plane_max_depth_m", plane_max_depth_m);
    checkPositive(cfg, s, "plane_ransac_dist_m", plane_ransac_dist_m);
    checkRange(cfg, s, "plane_ransac_iterations", plane_ransac_iterations, 1, 100000);
    checkRange(cfg, s, "max_planes_per_keyframe", max_planes_per_keyframe, 0, 32);
    // Below 0.5 (free), above OctoMap's default clamping minimum 0.1192 (reachable).
    checkRange(cfg, s, "appear_free_max_probability", appear_free_max_probability, 0.12, 0.5);
    checkPositive(cfg, s, "vanish_margin_m", vanish_margin_m);
    checkRange(cfg, s, "vanish_min_keyframes", vanish_min_keyframes, 1, 250);
    checkRange(cfg, s, "vanish_every_n_keyframes", vanish_every_n_keyframes, 1, 1000);
    checkRange(cfg, s, "appear_margin_cells", appear_margin_cells, 0, 4);
    checkPositive(cfg, s, "change_max_depth_m", change_max_depth_m);
    checkRange(cfg, s, "change_min_keyframes", change_min_keyframes, 1, 250);
    checkRange(cfg, s, "change_min_cluster_voxels", change_min_cluster_voxels, 1, 1e6);
    checkRange(cfg, s, "async_max_queued_keyframes", async_max_queued_keyframes, 1, 64);
    if (map_link_m < voxel_size_m)
        cfg.fail(s, "map_link_m",
                 "violates map_link_m >= voxel_size_m (" + std::to_string(voxel_size_m) + ")");
}

// --------------------------------------------------------------------------------------------
// Internals
// --------------------------------------------------------------------------------------------
namespace
{
using Clock = std::chrono::steady_clock;
double secondsSince(Clock::time_point t0)
{
    return std::chrono::duration<double>(Clock::now() - t0).count();
}

constexpr int kKeyBits = 21;
constexpr int64_t kKeyOffset = int64_t(1) << (kKeyBits - 1);
constexpr int64_t kKeyMask = (int64_t(1) << kKeyBits) - 1;

struct VoxelIndex
{
    int64_t x, y, z;
};

uint64_t packKey(int64_t x, int64_t y, int64_t z)
{
    return (static_cast<uint64_t>((x + kKeyOffset) & kKeyMask) << (2 * kKeyBits)) |
           (static_cast<uint64_t>((y + kKeyOffset) & kKeyMask) << kKeyBits) |
           static_cast<uint64_t>((z + kKeyOffset) & kKeyMask);
}

VoxelIndex unpackKey(uint64_t k)
{
    return {static_cast<int64_t>((k >> (2 * kKeyBits)) & kKeyMask) - kKeyOffset,
            static_cast<int64_t>((k >> kKeyBits) & kKeyMask) - kKeyOffset,
            static_cast<int64_t>(k & kKeyMask) - kKeyOffset};
}

/// Accumulated depth points of one voxel.
struct Voxel
{
    float sum_x = 0, sum_y = 0, sum_z = 0;
    float sum_b = 0, sum_g = 0, sum_r = 0;
    uint32_t count = 0;
    uint16_t last_evidence_kf = 0;  ///< keyframe stamp (mod 2^16) of the last appeared evidence
    uint8_t evidence_kf = 0;        ///< keyframes with appeared evidence (saturating)
    uint8_t changed = 0;            ///< part of an appeared object: kept, never exported
    uint8_t through_kf = 0;         ///< keyframes that saw through it since its last point
    Eigen::Vector3f centroid() const
    {
        const float k = 1.0f / static_cast<float>(count);
        return {sum_x * k, sum_y * k, sum_z * k};
    }
};

/// A dominant plane of the room (wall, ceiling): n.p + d = 0, applied inside its box.
struct StructurePlane
{
    Eigen::Vector3d n = Eigen::Vector3d::UnitZ();
    double d = 0;
    Eigen::Vector3d lo, hi;  ///< box of its inliers (grown when applied)
    size_t support = 0;
};

/// A voxel near a segment's seeds (region growing in the voxel map).
struct MapCand
{
    uint64_t key;
    Eigen::Vector3f c;
    bool structure;
    bool member;
};

/// The extent bound of a region grown in the voxel map: within radius of a seed point (and in
/// the seeds' box grown by the radius, a cheap test first).
struct SeedBall
{
    SeedBall(const std::vector<Eigen::Vector3f>& seed_points, double radius_m);
    bool contains(const Eigen::Vector3f& c) const;
    std::vector<Eigen::Vector3f> points;
    float r2;
    Eigen::Vector3f lo, hi;
};

/// The decimated points of one keyframe.
struct FrameGrid
{
    int gw = 0, gh = 0;
    std::vector<Eigen::Vector3f> p_world;
    std::vector<float> depth;  ///< 0 = invalid
    std::vector<uint8_t> structure;
    std::vector<uint8_t> member;
    size_t index(int gx, int gy) const { return static_cast<size_t>(gy) * gw + gx; }
};
}  // namespace

namespace
{
/// What the processing of a keyframe needs, taken in update() (a snapshot: the worker never
/// touches the backend or the step).
struct KeyframeJob
{
    std::shared_ptr<const core::RgbdFrame> frame;
    mrpt::poses::CPose3D T_world_camera;
    size_t step_index = 0;  ///< seeds the plane RANSAC
    std::string source;     ///< names the step in errors
    /// The dynamic landmarks of the estimate, in the backend's order.
    std::vector<core::LandmarkEstimate> dynamic;
    /// Pixels (u, v) of the step's observations associated with a dynamic landmark, in order.
    std::vector<std::pair<double, double>> dynamic_px;
    /// Up and the floor at this keyframe (core::RobotEstimate): height = up . p + floor_offset.
    Eigen::Vector3d up = Eigen::Vector3d::UnitZ();
    double floor_offset = 0;
    bool has_floor = true;
};

/// CPU seconds of the calling thread.
double threadCpuSeconds()
{
    timespec ts{};
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}
}  // namespace

struct StaticMap::Impl
{
    StaticMapParams p;
    std::unordered_map<uint64_t, Voxel> voxels;
    std::unique_ptr<octomap::OcTree> octree;
    std::vector<StructurePlane> planes;
    // ---- Caller's side (update(), write(), queries; never touched by the worker).
    /// The dynamic landmarks of the latest estimate: what write() applies (final exclusions).
    std::vector<core::LandmarkEstimate> last_dynamic;
    bool have_keyframe = false;
    mrpt::poses::CPose3D last_keyframe_pose;
    size_t frames_since_keyframe = 0;
    size_t frames = 0;
    core::MapPoints final_points;
    bool written = false;
    /// Seconds the caller waited for the worker (full queue in update(), drain in write()).
    double t_queue_wait = 0;

    // ---- The queue of keyframes (async): one worker thread processes them in order.
    std::thread worker;
    mutable std::mutex mtx;
    mutable std::condition_variable cv_job, cv_done;
    std::deque<KeyframeJob> queue;
    bool busy = false, stop = false;
    /// The first failure of the keyframe processing (sticky until reset): thrown by update()
    /// and write(). Later keyframes are dropped.
    std::string error;
    /// CPU seconds of the keyframe processing (worker thread, or caller when not async).
    double t_worker_cpu = 0;
    size_t fail_at_keyframe = 0;
    std::string fail_message;

    ~Impl() { stopWorker(); }
    void submit(KeyframeJob&& job);
    void workerLoop();
    /// Processes one keyframe; throws runtime_error naming the step.
    void runJob(const KeyframeJob& job);
    /// Waits until the queue is empty and the worker idle.
    void drain() const
    {
        std::unique_lock<std::mutex> lk(mtx);
        cv_done.wait(lk, [&] { return queue.empty() && !busy; });
    }
    void throwIfFailed() const
    {
        std::lock_guard<std::mutex> lk(mtx);
        if (!error.empty()) throw std::runtime_error(error);
    }
    /// Ends the worker (the keyframe in progress is finished, queued ones are dropped).
    void stopWorker()
    {
        {
            std::lock_guard<std::mutex> lk(mtx);
            stop = true;
            queue.clear();
        }
        cv_job.notify_all();
        if (worker.joinable()) worker.join();
        std::lock_guard<std::mutex> lk(mtx);
        stop = false;
        busy = false;
    }

    // ---- The map (the worker's side while keyframes are queued).
    void processKeyframe(const KeyframeJob& job);
    /// Appeared: voxels that reached change_min_keyframes, not yet in a large enough cluster;
    /// and the seeds of accepted clusters (grown again in write()). Ordered: deterministic.
    std::set<uint64_t> pending_seeds, change_seeds;
    /// Voxels by block of 16^3 voxels (element pointers of `voxels` are stable until erased),
    /// so that the see-through test visits only blocks in the view.
    std::unordered_map<uint64_t, std::vector<Voxel*>> blocks;
    static constexpr int kBlockShift = 4;
    uint64_t blockOf(uint64_t key) const
    {
        const int64_t x = static_cast<int64_t>((key >> (2 * kKeyBits)) & kKeyMask) - kKeyOffset;
        const int64_t y = static_cast<int64_t>((key >> kKeyBits) & kKeyMask) - kKeyOffset;
        const int64_t z = static_cast<int64_t>(key & kKeyMask) - kKeyOffset;
        return packKey(x >> kBlockShift, y >> kBlockShift, z >> kBlockShift);
    }
    void eraseVoxel(uint64_t key)
    {
        const auto it = voxels.find(key);
        if (it == voxels.end()) return;
        auto& b = blocks[blockOf(key)];
        const auto bi = std::find(b.begin(), b.end(), &it->second);
        if (bi != b.end())
        {
            *bi = b.back();
            b.pop_back();
        }
        voxels.erase(it);
    }
    Stats stats;
    double t_integration = 0, t_segmentation = 0, t_export = 0;
    /// Sub-stages: decimated grid and voxel insertion, plane detection, frame segmentation,
    /// removal from the voxel map (dynamic landmarks' places).
    double t_insert = 0, t_planes = 0, t_segment = 0, t_remove = 0;
    /// Part of t_insert spent growing appeared objects (also in stats.change_seconds).
    double t_appeared = 0;
    mrpt::system::COutputLogger* log = nullptr;

    /// Clears map and queue state (the worker must be stopped).
    void reset()
    {
        error.clear();
        frames = 0;
        last_dynamic.clear();
        written = false;
        final_points = {};
        voxels.clear();
        blocks.clear();
        octree = std::make_unique<octomap::OcTree>(p.octomap_resolution_m);
        planes.clear();
        pending_seeds.clear();
        change_seeds.clear();
        have_keyframe = false;
        frames_since_keyframe = 0;
        stats = {};
    }

    VoxelIndex indexOf(const Eigen::Vector3f& q) const
    {
        const double inv = 1.0 / p.voxel_size_m;
        return {static_cast<int64_t>(std::floor(q.x() * inv)),
                static_cast<int64_t>(std::floor(q.y() * inv)),
                static_cast<int64_t>(std::floor(q.z() * inv))};
    }
    uint64_t keyOf(const Eigen::Vector3f& q) const
    {
        const auto i = indexOf(q);
        return packKey(i.x, i.y, i.z);
    }

    bool isKeyframe(const mrpt::poses::CPose3D& T_world_camera)
    {
        ++frames_since_keyframe;
        if (!have_keyframe) return true;
        if (p.keyframe_every_n_frames > 0 &&
            frames_since_keyframe >= static_cast<size_t>(p.keyframe_every_n_frames))
            return true;
        const mrpt::poses::CPose3D rel = T_world_camera - last_keyframe_pose;
        if (rel.translation().norm() >= p.keyframe_min_translation_m) return true;
        const Eigen::Matrix3d R = rel.getRotationMatrix().asEigen();
        const double c = std::clamp((R.trace() - 1.0) / 2.0, -1.0, 1.0);
        return std::acos(c) * 180.0 / M_PI >= p.keyframe_min_rotation_deg;
    }

    /// Up and the floor of the keyframe being processed (KeyframeJob).
    Eigen::Vector3f up = Eigen::Vector3f::UnitZ();
    float floor_offset = 0;
    bool has_floor = true;
    float height(const Eigen::Vector3f& q) const { return up.dot(q) + floor_offset; }

    bool isStructure(const Eigen::Vector3f& q) const
    {
        if (has_floor && height(q) < p.floor_band_m) return true;
        const Eigen::Vector3d x = q.cast<double>();
        // A point on a dominant plane is structure only near the extent the plane was fitted
        // on (its inliers' bounding box, one keyframe up to plane_max_depth_m): 0.2 m, ten
        // voxels of the default 2 cm grid, takes in the plane's noisy border without extending
        // a wall or a table top to other surfaces in its plane far away.
        constexpr double kBoxMargin = 0.2;
        for (const auto& pl : planes)
        {
            if (std::abs(pl.n.dot(x) + pl.d) > p.plane_band_m) continue;
            if ((x.array() < pl.lo.array() - kBoxMargin).any() ||
                (x.array() > pl.hi.array() + kBoxMargin).any())
                continue;
            return true;
        }
        return false;
    }

    void buildGrid(const core::RgbdFrame& f, const mrpt::poses::CPose3D& T_wc, FrameGrid& g) const;
    void detectPlanes(const FrameGrid& g, size_t frame_index);
    void mergePlane(const StructurePlane& pl);
    void segmentFrame(const core::RgbdFrame& f, const mrpt::poses::CPose3D& T_wc,
                      const KeyframeJob& job, FrameGrid& g) const;
    void integrate(const core::RgbdFrame& f, const mrpt::poses::CPose3D& T_wc, FrameGrid& g);
    size_t removeMappedObjects(const std::vector<core::LandmarkEstimate>& lms);
    /// Region growing in the voxel map from seed voxels (seed_points bound the extent); returns
    /// the member keys, sorted.
    void growInMap(const std::vector<uint64_t>& seed_keys, const SeedBall& ball,
                   std::vector<MapCand>& members) const;
    /// Appeared evidence of a point: its OctoMap cell confidently free, no occupied neighbour.
    bool inAppearedCell(
        const Eigen::Vector3f& q,
        std::unordered_map<octomap::OcTreeKey, uint8_t, octomap::OcTreeKey::KeyHash>& cache) const;
    /// Clusters the pending seeds; grows the accepted ones (all = every accepted seed again).
    size_t excludeAppeared(bool all);
    /// Vanished evidence: counts the keyframe for every voxel it sees through.
    void seeThrough(const core::RgbdFrame& f, const mrpt::poses::CPose3D& T_wc, const FrameGrid& g);
    size_t dropVanished();
    void insertRays(const octomap::Pointcloud& cloud, const octomap::point3d& origin);
    /// insertRays' cell sets (worker side), kept so that their memory is reused.
    OctoKeySet ray_occupied, ray_free;
    core::MapPoints points() const;
};

void StaticMap::Impl::buildGrid(const core::RgbdFrame& f, const mrpt::poses::CPose3D& T_wc,
                                FrameGrid& g) const
{
    const int s = p.depth_stride_px;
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

void StaticMap::Impl::mergePlane(const StructurePlane& pl)
{
    for (auto& q : planes)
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
    if (planes.size() < kMaxPlanes) planes.push_back(pl);
}

void StaticMap::Impl::detectPlanes(const FrameGrid& g, size_t frame_index)
{
    if (p.max_planes_per_keyframe == 0) return;
    std::vector<Eigen::Vector3d> pts;
    pts.reserve(g.depth.size());
    for (size_t i = 0; i < g.depth.size(); ++i)
        if (g.depth[i] > 0 && g.depth[i] <= p.plane_max_depth_m &&
            (!has_floor || height(g.p_world[i]) >= p.floor_band_m))
            pts.push_back(g.p_world[i].cast<double>());
    const size_t n_all = pts.size();
    if (n_all < 50) return;
    // Evaluate hypotheses on at most 2000 points (a fixed stride keeps it deterministic).
    std::mt19937 rng(static_cast<uint32_t>(1000003u * (frame_index + 1)));
    // Walls and ceilings are level: a tilted plane through an object face and the wall strip
    // beside it must not pass as a wall.
    const double tilt = p.plane_max_tilt_deg * M_PI / 180.0;
    const Eigen::Vector3d up_d = up.cast<double>();
    const double cos_tol = std::cos(tilt), sin_tol = std::sin(tilt);
    std::vector<uint8_t> used(n_all, 0);
    for (int k = 0; k < p.max_planes_per_keyframe; ++k)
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
        for (int it = 0; it < p.plane_ransac_iterations; ++it)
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
                if (std::abs(nrm.dot(pts[idx[j]]) + d) < p.plane_ransac_dist_m) ++count;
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
            if (std::abs(best_n.dot(pts[i]) + best_d) < p.plane_ransac_dist_m) in.push_back(i);
        if (in.size() < 3 || static_cast<double>(in.size()) < p.plane_min_share * n_all) break;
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
        if (extent < p.plane_min_extent_m) continue;
        pl.support = in.size();
        mergePlane(pl);
    }
}

void StaticMap::Impl::segmentFrame(const core::RgbdFrame& f, const mrpt::poses::CPose3D& T_wc,
                                   const KeyframeJob& job, FrameGrid& g) const
{
    const auto& lms = job.dynamic;
    const int s = p.depth_stride_px;
    // Seeds: grid cells with a surface, and the 3-D places they stand for.
    std::vector<size_t> seed_cells;
    std::vector<Eigen::Vector3f> seed_points;
    std::map<core::LandmarkId, const core::LandmarkEstimate*> dyn;
    for (const auto& l : lms)
        if (l.cls == core::LandmarkClass::Dynamic) dyn[l.id] = &l;
    if (dyn.empty()) return;

    // (a) pixels of this frame's observations associated with a dynamic landmark
    for (const auto& [u_px, v_px] : job.dynamic_px)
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

void StaticMap::Impl::integrate(const core::RgbdFrame& f, const mrpt::poses::CPose3D& T_wc,
                                FrameGrid& g)
{
    const int s = p.depth_stride_px;
    octomap::Pointcloud cloud;
    cloud.reserve(g.depth.size());
    const bool colour = p.use_colour && f.hasColour();
    const bool appear = p.exclude_dynamic && p.detect_appeared;
    const auto stamp = static_cast<uint16_t>(stats.keyframes & 0xffff);
    const auto min_kf = static_cast<uint8_t>(p.change_min_keyframes);
    std::unordered_map<octomap::OcTreeKey, uint8_t, octomap::OcTreeKey::KeyHash> cell_cache;
    for (int gy = 0; gy < g.gh; ++gy)
        for (int gx = 0; gx < g.gw; ++gx)
        {
            const size_t i = g.index(gx, gy);
            if (g.depth[i] <= 0) continue;
            if (g.member[i])
            {
                ++stats.points_excluded;
                continue;
            }
            const auto& q = g.p_world[i];
            cloud.push_back(q.x(), q.y(), q.z());
            if (g.depth[i] > p.max_depth_m) continue;
            const uint64_t key = keyOf(q);
            auto it = voxels.find(key);
            const bool is_new = it == voxels.end();
            if (is_new)
            {
                if (voxels.size() >= static_cast<size_t>(p.max_map_voxels))
                {
                    ++stats.voxels_dropped;
                    continue;
                }
                it = voxels.emplace(key, Voxel{}).first;
                blocks[blockOf(key)].push_back(&it->second);
            }
            Voxel& v = it->second;
            // Appeared evidence (before this keyframe enters the OctoMap): a new voxel in a
            // confidently free cell, or a voxel with such evidence seen again.
            if (appear && !v.changed && !g.structure[i] && g.depth[i] <= p.change_max_depth_m &&
                (is_new ? inAppearedCell(q, cell_cache)
                        : (v.evidence_kf > 0 && v.last_evidence_kf != stamp)))
            {
                if (v.evidence_kf == 0 || v.last_evidence_kf != stamp)
                {
                    v.last_evidence_kf = stamp;
                    if (v.evidence_kf < 255) ++v.evidence_kf;
                    if (v.evidence_kf == min_kf) pending_seeds.insert(key);
                }
            }
            v.sum_x += q.x();
            v.sum_y += q.y();
            v.sum_z += q.z();
            if (colour)
            {
                const size_t pix = (static_cast<size_t>(gy * s) * f.width + gx * s) * 3;
                v.sum_b += f.bgr[pix];
                v.sum_g += f.bgr[pix + 1];
                v.sum_r += f.bgr[pix + 2];
            }
            else
            {
                v.sum_b += 160;
                v.sum_g += 160;
                v.sum_r += 160;
            }
            ++v.count;
            v.through_kf = 0;
            ++stats.points_integrated;
        }
    if (appear && !pending_seeds.empty())
    {
        const auto t_app = Clock::now();
        excludeAppeared(false);
        t_appeared += secondsSince(t_app);
        stats.change_seconds += secondsSince(t_app);
    }
    const auto t_oct = Clock::now();
    insertRays(cloud, octomap::point3d(static_cast<float>(T_wc.x()), static_cast<float>(T_wc.y()),
                                       static_cast<float>(T_wc.z())));
    // Lazy evaluation skips inner nodes and pruning per insertion; catch up regularly so that
    // the tree stays pruned (memory) and inner occupancies are valid.
    constexpr size_t kPruneEvery = 10;
    if (stats.keyframes % kPruneEvery == 0)
    {
        octree->updateInnerOccupancy();
        octree->prune();
    }
    stats.octomap_seconds += secondsSince(t_oct);
}

/// Ray-cast insertion: every endpoint within max_depth_m is occupied; free space along the rays
/// to one endpoint per cell of octomap_ray_stride x the resolution (all cells for stride 1),
/// clipped at max_depth_m. Lazy evaluation: inner nodes are updated when the tree is pruned.
void StaticMap::Impl::insertRays(const octomap::Pointcloud& cloud, const octomap::point3d& origin)
{
    // Sets of this keyframe's cells, their memory kept between keyframes. A cell's new log-odds
    // does not depend on the order of the updates within a keyframe: the tree is the same as
    // with octomap::KeySet's order.
    OctoKeySet& occupied = ray_occupied;
    OctoKeySet& free_cells = ray_free;
    occupied.clear();
    free_cells.clear();
    std::unordered_map<uint64_t, octomap::point3d> ray_ends;
    const double max_range = p.max_depth_m;
    const double coarse = p.octomap_resolution_m * p.octomap_ray_stride;
    for (size_t i = 0; i < cloud.size(); ++i)
    {
        octomap::point3d e = cloud[i];
        const octomap::point3d dir = e - origin;
        const double len = dir.norm();
        if (len > max_range)
            e = origin + dir * static_cast<float>(max_range / len);
        else
        {
            octomap::OcTreeKey k;
            if (octree->coordToKeyChecked(e, k)) occupied.insert(k);
        }
        const uint64_t ck = packKey(static_cast<int64_t>(std::floor(e.x() / coarse)),
                                    static_cast<int64_t>(std::floor(e.y() / coarse)),
                                    static_cast<int64_t>(std::floor(e.z() / coarse)));
        ray_ends.emplace(ck, e);  // first endpoint of a coarse cell, in image order
    }
    octomap::KeyRay ray;
    for (const auto& kv : ray_ends)
        if (octree->computeRayKeys(origin, kv.second, ray))
            for (const auto& k : ray) free_cells.insert(k);
    for (const auto& k : free_cells.keys())
        if (!occupied.contains(k)) octree->updateNode(k, false, true);
    for (const auto& k : occupied.keys()) octree->updateNode(k, true, true);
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

void StaticMap::Impl::growInMap(const std::vector<uint64_t>& seed_keys, const SeedBall& ball,
                                std::vector<MapCand>& members) const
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
        const bool structure = isStructure(c);
        members.push_back({key, c, structure, true});
        if (!structure) queue.push_back(members.size() - 1);
    };
    for (uint64_t k : seed_keys)
    {
        const auto it = voxels.find(k);
        if (it == voxels.end() || seen.count(k)) continue;
        const Eigen::Vector3f c = it->second.centroid();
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
            const auto it = voxels.find(nk);
            if (it == voxels.end()) continue;
            if (seen.count(nk)) continue;  // a member, or outside the seeds' balls
            const Eigen::Vector3f cj = it->second.centroid();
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

bool StaticMap::Impl::inAppearedCell(
    const Eigen::Vector3f& q,
    std::unordered_map<octomap::OcTreeKey, uint8_t, octomap::OcTreeKey::KeyHash>& cache) const
{
    octomap::OcTreeKey k;
    if (!octree->coordToKeyChecked(octomap::point3d(q.x(), q.y(), q.z()), k)) return false;
    const auto it = cache.find(k);
    if (it != cache.end()) return it->second != 0;
    const float free_max = octomap::logodds(p.appear_free_max_probability);
    bool appeared = false;
    const octomap::OcTreeNode* n = octree->search(k);
    if (n && n->getLogOdds() <= free_max)
    {
        // Margin: no occupied cell around it (a surface next to carved space: grazing rays,
        // depth noise in front of a wall).
        appeared = true;
        const int r = p.appear_margin_cells;
        for (int dz = -r; dz <= r && appeared; ++dz)
            for (int dy = -r; dy <= r && appeared; ++dy)
                for (int dx = -r; dx <= r && appeared; ++dx)
                {
                    if (dx == 0 && dy == 0 && dz == 0) continue;
                    octomap::OcTreeKey nk(static_cast<octomap::key_type>(k[0] + dx),
                                          static_cast<octomap::key_type>(k[1] + dy),
                                          static_cast<octomap::key_type>(k[2] + dz));
                    const octomap::OcTreeNode* nn = octree->search(nk);
                    if (nn && octree->isNodeOccupied(nn)) appeared = false;
                }
    }
    cache.emplace(k, appeared ? 1 : 0);
    return appeared;
}

size_t StaticMap::Impl::excludeAppeared(bool all)
{
    // Clusters of pending seeds: seeds within 2 voxel steps are linked.
    std::vector<uint64_t> accepted;
    std::set<uint64_t> left = pending_seeds;
    auto unpack = [](uint64_t k)
    {
        return VoxelIndex{static_cast<int64_t>((k >> (2 * kKeyBits)) & kKeyMask) - kKeyOffset,
                          static_cast<int64_t>((k >> kKeyBits) & kKeyMask) - kKeyOffset,
                          static_cast<int64_t>(k & kKeyMask) - kKeyOffset};
    };
    while (!left.empty())
    {
        std::vector<uint64_t> cluster{*left.begin()};
        left.erase(left.begin());
        for (size_t h = 0; h < cluster.size(); ++h)
        {
            const VoxelIndex c = unpack(cluster[h]);
            for (int64_t dz = -2; dz <= 2; ++dz)
                for (int64_t dy = -2; dy <= 2; ++dy)
                    for (int64_t dx = -2; dx <= 2; ++dx)
                    {
                        const auto it = left.find(packKey(c.x + dx, c.y + dy, c.z + dz));
                        if (it == left.end()) continue;
                        cluster.push_back(*it);
                        left.erase(it);
                    }
        }
        if (cluster.size() < static_cast<size_t>(p.change_min_cluster_voxels)) continue;
        for (uint64_t k : cluster)
        {
            pending_seeds.erase(k);
            change_seeds.insert(k);
            accepted.push_back(k);
        }
    }
    if (all) accepted.assign(change_seeds.begin(), change_seeds.end());
    // Seeds that still exist; their centroids, one per 10 cm cell, bound the extent.
    std::vector<uint64_t> seed_keys;
    std::map<uint64_t, Eigen::Vector3f> coarse;
    constexpr double kCoarse = 0.10;
    for (uint64_t k : accepted)
    {
        const auto it = voxels.find(k);
        if (it == voxels.end()) continue;
        seed_keys.push_back(k);
        const Eigen::Vector3f c = it->second.centroid();
        coarse.emplace(packKey(static_cast<int64_t>(std::floor(c.x() / kCoarse)),
                               static_cast<int64_t>(std::floor(c.y() / kCoarse)),
                               static_cast<int64_t>(std::floor(c.z() / kCoarse))),
                       c);
    }
    if (seed_keys.empty()) return 0;
    std::vector<Eigen::Vector3f> seed_points;
    for (const auto& kv : coarse) seed_points.push_back(kv.second);
    std::vector<MapCand> cands;
    growInMap(seed_keys, SeedBall(seed_points, p.segment_max_radius_m), cands);
    // The members stay in the voxel map (so that the object's later points land in excluded
    // voxels) but are never exported; the OctoMap keeps what ray casting gives.
    size_t n = 0;
    for (const auto& c : cands)
    {
        if (!c.member) continue;
        Voxel& v = voxels.at(c.key);
        if (v.changed) continue;
        v.changed = 1;
        ++n;
    }
    stats.change_seeds = change_seeds.size();
    stats.voxels_changed += n;
    return n;
}

void StaticMap::Impl::seeThrough(const core::RgbdFrame& f, const mrpt::poses::CPose3D& T_wc,
                                 const FrameGrid& g)
{
    const int s = p.depth_stride_px;
    const Eigen::Matrix3f R_cw = T_wc.getRotationMatrix().asEigen().cast<float>().transpose();
    const Eigen::Vector3f t_wc(static_cast<float>(T_wc.x()), static_cast<float>(T_wc.y()),
                               static_cast<float>(T_wc.z()));
    const float fx = static_cast<float>(f.fx / s), fy = static_cast<float>(f.fy / s);
    const float cx = static_cast<float>(f.cx / s), cy = static_cast<float>(f.cy / s);
    const float margin = static_cast<float>(p.vanish_margin_m);
    const float max_depth = static_cast<float>(p.change_max_depth_m);
    const float block_m = static_cast<float>(p.voxel_size_m * (1 << kBlockShift));
    const float block_r = 0.8660254f * block_m;  // half diagonal
    const float w = static_cast<float>(g.gw), h = static_cast<float>(g.gh);
    for (auto& bk : blocks)
    {
        if (bk.second.empty()) continue;
        // Block test: centre of the block in the camera, with its half diagonal.
        const uint64_t b = bk.first;
        const Eigen::Vector3f bc(
            (static_cast<float>(static_cast<int64_t>((b >> (2 * kKeyBits)) & kKeyMask) -
                                kKeyOffset) +
             0.5f) *
                block_m,
            (static_cast<float>(static_cast<int64_t>((b >> kKeyBits) & kKeyMask) - kKeyOffset) +
             0.5f) *
                block_m,
            (static_cast<float>(static_cast<int64_t>(b & kKeyMask) - kKeyOffset) + 0.5f) * block_m);
        const Eigen::Vector3f bp = R_cw * (bc - t_wc);
        if (bp.z() + block_r < 0.1f || bp.z() - block_r > max_depth) continue;
        if (bp.z() > block_r)
        {
            const float zn = bp.z() - block_r;  // nearest depth: widest projection
            const float ub = fx * bp.x() / bp.z() + cx, vb = fy * bp.y() / bp.z() + cy;
            const float ru = fx * block_r / zn + 1.0f, rv = fy * block_r / zn + 1.0f;
            if (ub + ru < 0 || ub - ru > w || vb + rv < 0 || vb - rv > h) continue;
        }
        for (Voxel* vp : bk.second)
        {
            Voxel& v = *vp;
            if (v.changed || v.through_kf == 255 ||
                v.count < static_cast<uint32_t>(p.min_points_per_voxel))
                continue;
            const Eigen::Vector3f pc = R_cw * (v.centroid() - t_wc);
            if (!(pc.z() > 0.1f) || pc.z() > max_depth) continue;
            const int gx = static_cast<int>(std::lround(fx * pc.x() / pc.z() + cx));
            const int gy = static_cast<int>(std::lround(fy * pc.y() / pc.z() + cy));
            if (gx < 1 || gy < 1 || gx >= g.gw - 1 || gy >= g.gh - 1) continue;
            // Seen through only when the whole 3x3 neighbourhood is farther (grazing views of a
            // surface and depth edges have a nearer neighbour); a segmented (dynamic) pixel is no
            // evidence.
            const float behind = pc.z() + margin;
            bool through = true;
            for (int dy = -1; dy <= 1 && through; ++dy)
                for (int dx = -1; dx <= 1 && through; ++dx)
                {
                    const size_t i = g.index(gx + dx, gy + dy);
                    if (!(g.depth[i] > behind) || g.member[i]) through = false;
                }
            if (through) ++v.through_kf;
        }
    }
}

size_t StaticMap::Impl::dropVanished()
{
    std::vector<uint64_t> gone;
    for (const auto& kv : voxels)
        if (!kv.second.changed && kv.second.through_kf >= p.vanish_min_keyframes)
            gone.push_back(kv.first);
    for (uint64_t k : gone) eraseVoxel(k);
    stats.voxels_vanished += gone.size();
    return gone.size();
}

size_t StaticMap::Impl::removeMappedObjects(const std::vector<core::LandmarkEstimate>& lms)
{
    // Seeds: the places of dynamic landmarks where the map has a surface (a voxel centroid
    // within seed_surface_tol_m).
    std::vector<uint64_t> seed_keys;
    std::vector<Eigen::Vector3f> seed_points;
    const int reach = static_cast<int>(std::ceil(p.seed_surface_tol_m / p.voxel_size_m));
    auto seedAt = [&](const Eigen::Vector3d& pw)
    {
        const Eigen::Vector3f q = pw.cast<float>();
        const auto c = indexOf(q);
        float best = static_cast<float>(p.seed_surface_tol_m);
        uint64_t best_key = 0;
        bool found = false;
        for (int64_t dz = -reach; dz <= reach; ++dz)
            for (int64_t dy = -reach; dy <= reach; ++dy)
                for (int64_t dx = -reach; dx <= reach; ++dx)
                {
                    const uint64_t k = packKey(c.x + dx, c.y + dy, c.z + dz);
                    const auto it = voxels.find(k);
                    if (it == voxels.end()) continue;
                    const float dist = (it->second.centroid() - q).norm();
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
    if (seed_keys.empty()) return 0;
    std::vector<MapCand> cands;
    const SeedBall ball(seed_points, p.segment_max_radius_m);
    growInMap(seed_keys, ball, cands);
    // Remove the members; their octree cells become free unless a remaining voxel of the grown
    // region's extent (a candidate that was not taken) has its centroid inside.
    std::map<octomap::OcTreeKey, bool,
             bool (*)(const octomap::OcTreeKey&, const octomap::OcTreeKey&)>
        cells([](const octomap::OcTreeKey& a, const octomap::OcTreeKey& b)
              { return std::lexicographical_compare(&a.k[0], &a.k[3], &b.k[0], &b.k[3]); });
    size_t removed = 0;
    for (const auto& c : cands)
    {
        eraseVoxel(c.key);
        ++removed;
        octomap::OcTreeKey ok;
        if (octree->coordToKeyChecked(octomap::point3d(c.c.x(), c.c.y(), c.c.z()), ok))
            cells[ok] = true;
    }
    const double res = octree->getResolution();
    const double inv = 1.0 / p.voxel_size_m;
    for (auto& kv : cells)
    {
        // the voxels that may hold a centroid in this cell (one voxel of margin for rounding)
        const octomap::point3d ctr = octree->keyToCoord(kv.first);
        int64_t lo[3], hi[3];
        for (int a = 0; a < 3; ++a)
        {
            lo[a] = static_cast<int64_t>(std::floor((ctr(a) - 0.5 * res) * inv)) - 1;
            hi[a] = static_cast<int64_t>(std::floor((ctr(a) + 0.5 * res) * inv)) + 1;
        }
        for (int64_t z = lo[2]; z <= hi[2] && kv.second; ++z)
            for (int64_t y = lo[1]; y <= hi[1] && kv.second; ++y)
                for (int64_t x = lo[0]; x <= hi[0] && kv.second; ++x)
                {
                    const auto it = voxels.find(packKey(x, y, z));
                    if (it == voxels.end()) continue;
                    const Eigen::Vector3f c = it->second.centroid();
                    if (!ball.contains(c)) continue;
                    octomap::OcTreeKey ok;
                    if (octree->coordToKeyChecked(octomap::point3d(c.x(), c.y(), c.z()), ok) &&
                        ok == kv.first)
                        kv.second = false;
                }
    }
    // Free, but not confidently free: the removal is no observation of empty space, so it gives
    // no appeared evidence (the surface still there) and no vanished drop; rays through the cell
    // make it confidently free when it is empty.
    const float removed_logodds =
        octomap::logodds(std::min(0.45, p.appear_free_max_probability + 0.07));
    for (const auto& kv : cells)
        if (kv.second) octree->setNodeValue(kv.first, removed_logodds, true);
    stats.voxels_removed += removed;
    return removed;
}

core::MapPoints StaticMap::Impl::points() const
{
    std::vector<std::pair<uint64_t, const Voxel*>> sorted;
    sorted.reserve(voxels.size());
    for (const auto& kv : voxels)
        if (kv.second.count >= static_cast<uint32_t>(p.min_points_per_voxel) && !kv.second.changed)
            sorted.emplace_back(kv.first, &kv.second);
    std::sort(sorted.begin(), sorted.end(),
              [](const auto& a, const auto& b) { return a.first < b.first; });
    core::MapPoints m;
    m.xyz.reserve(sorted.size());
    m.bgr.reserve(sorted.size());
    for (const auto& kv : sorted)
    {
        const Voxel& v = *kv.second;
        m.xyz.push_back(v.centroid());
        const float k = 1.0f / static_cast<float>(v.count);
        auto u8 = [&](float x)
        { return static_cast<uint8_t>(std::clamp(std::lround(x * k), 0L, 255L)); };
        m.bgr.push_back({u8(v.sum_b), u8(v.sum_g), u8(v.sum_r)});
    }
    return m;
}

// --------------------------------------------------------------------------------------------
// StaticMap
// --------------------------------------------------------------------------------------------
// --------------------------------------------------------------------------------------------
// Keyframe queue (docs/mapping.md "Worker thread")
// --------------------------------------------------------------------------------------------
void StaticMap::Impl::processKeyframe(const KeyframeJob& job)
{
    ++stats.keyframes;
    if (fail_at_keyframe != 0 && stats.keyframes == fail_at_keyframe)
        throw std::runtime_error(fail_message);
    up = job.up.cast<float>();
    floor_offset = static_cast<float>(job.floor_offset);
    has_floor = job.has_floor;
    const core::RgbdFrame& f = *job.frame;
    const mrpt::poses::CPose3D& T_world_camera = job.T_world_camera;

    auto t0 = Clock::now();
    FrameGrid g;
    buildGrid(f, T_world_camera, g);
    t_integration += secondsSince(t0);
    t_insert += secondsSince(t0);

    t0 = Clock::now();
    detectPlanes(g, job.step_index);
    for (size_t i = 0; i < g.depth.size(); ++i)
        if (g.depth[i] > 0) g.structure[i] = isStructure(g.p_world[i]) ? 1 : 0;
    t_planes += secondsSince(t0);
    if (p.exclude_dynamic)
    {
        const auto t1 = Clock::now();
        segmentFrame(f, T_world_camera, job, g);
        const auto t2 = Clock::now();
        removeMappedObjects(job.dynamic);
        t_segment += std::chrono::duration<double>(t2 - t1).count();
        t_remove += secondsSince(t2);
    }
    t_segmentation += secondsSince(t0);

    t0 = Clock::now();
    if (p.exclude_dynamic && p.detect_vanished &&
        stats.keyframes % static_cast<size_t>(p.vanish_every_n_keyframes) == 0)
        seeThrough(f, T_world_camera, g);
    stats.change_seconds += secondsSince(t0);
    t_segmentation += secondsSince(t0);

    t0 = Clock::now();
    integrate(f, T_world_camera, g);
    t_integration += secondsSince(t0);
    t_insert += secondsSince(t0);
}

void StaticMap::Impl::runJob(const KeyframeJob& job)
{
    const double c0 = threadCpuSeconds();
    std::string what;
    try
    {
        processKeyframe(job);
    }
    catch (const std::exception& e)
    {
        what = e.what();
    }
    catch (...)
    {
        what = "unknown exception";
    }
    std::lock_guard<std::mutex> lk(mtx);
    t_worker_cpu += threadCpuSeconds() - c0;
    if (!what.empty() && error.empty())
    {
        error = "static_map: keyframe of " + job.source + ": " + what;
        queue.clear();  // the map is incomplete: nothing more is integrated
    }
}

void StaticMap::Impl::workerLoop()
{
    std::unique_lock<std::mutex> lk(mtx);
    for (;;)
    {
        cv_job.wait(lk, [&] { return stop || !queue.empty(); });
        if (stop) break;
        KeyframeJob job = std::move(queue.front());
        queue.pop_front();
        busy = true;
        lk.unlock();
        cv_done.notify_all();  // room in the queue
        runJob(job);
        job = {};  // the frame is released outside the lock
        lk.lock();
        busy = false;
        cv_done.notify_all();
    }
    busy = false;
    cv_done.notify_all();
}

void StaticMap::Impl::submit(KeyframeJob&& job)
{
    if (!p.async)
    {
        runJob(job);
        throwIfFailed();
        return;
    }
    if (!worker.joinable()) worker = std::thread([this] { workerLoop(); });
    std::unique_lock<std::mutex> lk(mtx);
    const auto t0 = Clock::now();
    const size_t max_queued = static_cast<size_t>(p.async_max_queued_keyframes);
    cv_done.wait(lk, [&] { return queue.size() < max_queued || !error.empty(); });
    t_queue_wait += secondsSince(t0);
    if (!error.empty()) throw std::runtime_error(error);
    queue.push_back(std::move(job));
    lk.unlock();
    cv_job.notify_one();
}

// --------------------------------------------------------------------------------------------
// StaticMap
// --------------------------------------------------------------------------------------------
StaticMap::StaticMap() : impl_(std::make_unique<Impl>())
{
    impl_->log = this;
    impl_->reset();
}
StaticMap::~StaticMap() = default;  // ~Impl joins the worker

void StaticMap::configure(const core::Config& cfg, const std::string& section)
{
    impl_->stopWorker();
    impl_->p.load(cfg, section);
    impl_->reset();
}

void StaticMap::setParams(const StaticMapParams& p)
{
    const auto cfg = core::Config::fromText("", "StaticMap::setParams");
    try
    {
        p.validate(cfg, "mapping");
    }
    catch (const core::ConfigError& e)
    {
        throw std::invalid_argument(e.what());
    }
    impl_->stopWorker();
    impl_->p = p;
    impl_->reset();
}

const StaticMapParams& StaticMap::params() const
{
    return impl_->p;
}

void StaticMap::failAtKeyframeForTest(size_t keyframe, const std::string& message)
{
    impl_->drain();
    impl_->fail_at_keyframe = keyframe;
    impl_->fail_message = message;
}

void StaticMap::update(const core::Step& step, const core::Backend& backend)
{
    auto& m = *impl_;
    m.throwIfFailed();
    ++m.frames;
    // The latest estimate is what write() applies (final exclusions); only the dynamic
    // landmarks are used.
    m.last_dynamic.clear();
    for (auto& l : backend.landmarks())
        if (l.cls == core::LandmarkClass::Dynamic) m.last_dynamic.push_back(std::move(l));
    m.written = false;
    if (!step.rgbd) return;
    const core::RgbdFrame& f = *step.rgbd;
    if (f.width <= 0 || f.height <= 0 ||
        f.depth_m.size() != static_cast<size_t>(f.width) * f.height)
        throw std::runtime_error(step.source + ": RGB-D frame " + std::to_string(f.width) + "x" +
                                 std::to_string(f.height) + " with " +
                                 std::to_string(f.depth_m.size()) + " depth values");
    if (f.hasColour() && f.bgr.size() != f.depth_m.size() * 3)
        throw std::runtime_error(step.source + ": RGB-D frame colour size " +
                                 std::to_string(f.bgr.size()) + " != 3 x pixels");
    if (!(f.fx > 0) || !(f.fy > 0) || !std::isfinite(f.cx) || !std::isfinite(f.cy))
        throw std::runtime_error(step.source + ": RGB-D frame with invalid intrinsics");
    const auto r = backend.robot();
    if (!r.x.allFinite()) throw std::runtime_error(step.source + ": robot estimate is not finite");
    const mrpt::poses::CPose3D T_world_robot = core::worldRobotPose(r);
    const mrpt::poses::CPose3D T_world_camera = T_world_robot + f.T_robot_camera;
    if (!m.isKeyframe(T_world_camera)) return;
    m.have_keyframe = true;
    m.last_keyframe_pose = T_world_camera;
    m.frames_since_keyframe = 0;

    // The snapshot of what the keyframe needs.
    KeyframeJob job;
    job.frame = step.rgbd;
    job.T_world_camera = T_world_camera;
    job.step_index = step.index;
    job.source = step.source;
    job.up = r.up;
    job.floor_offset = r.floor_offset;
    job.has_floor = r.has_floor;
    if (m.p.exclude_dynamic && !m.last_dynamic.empty())
    {
        job.dynamic = m.last_dynamic;
        std::set<core::LandmarkId> ids;
        for (const auto& l : job.dynamic) ids.insert(l.id);
        const auto assoc = backend.associations();
        for (size_t k = 0; k < assoc.size() && k < step.observations.size(); ++k)
        {
            if (assoc[k] == core::kNoId || !ids.count(assoc[k])) continue;
            const auto& o = step.observations[k];
            if (!std::isfinite(o.u_px) || !std::isfinite(o.v_px)) continue;
            job.dynamic_px.emplace_back(o.u_px, o.v_px);
        }
    }
    m.submit(std::move(job));
}

namespace
{
/// Writes through `writer(tmp)` then renames to `final_path`.
template <class F>
void atomicWrite(const std::string& final_path, F&& writer)
{
    const std::string tmp = final_path + ".tmp";
    try
    {
        writer(tmp);
    }
    catch (...)
    {
        std::error_code ec;
        std::filesystem::remove(tmp, ec);
        throw;
    }
    std::error_code ec;
    std::filesystem::rename(tmp, final_path, ec);
    if (ec)
    {
        std::filesystem::remove(tmp, ec);
        throw std::runtime_error("cannot rename '" + tmp + "' to '" + final_path + "'");
    }
}

/// The tree's nodes in OctoMap's binary encoding (what OcTree::writeBinaryData writes). Called
/// through writeBinaryNode because liboctomap's writeBinaryData, built with debug output on in
/// Debian 12, prints "Writing N nodes to output stream..." to stderr on every call.
void writeOctomapNodes(const octomap::OcTree& tree, std::ostream& s)
{
    if (tree.getRoot() != nullptr) tree.writeBinaryNode(s, tree.getRoot());
}

/// OctoMap's first line of a binary file (a protected constant of the library's).
struct OctomapHeader : octomap::AbstractOccupancyOcTree
{
    static const std::string& text() { return binaryFileHeader; }
};

/// A `.bt` file: OctoMap's binary header (format of AbstractOccupancyOcTree::writeBinaryConst:
/// the file header line, a comment, id, size, res, data) and the nodes.
void writeOctomapBinary(const octomap::OcTree& tree, std::ostream& s)
{
    s << OctomapHeader::text()
      << "\n# (feel free to add / change comments, but leave the first line as it is!)\n#\n";
    s << "id " << tree.getTreeType() << "\n";
    s << "size " << tree.size() << "\n";
    s << "res " << tree.getResolution() << "\n";
    s << "data\n";
    writeOctomapNodes(tree, s);
}
}  // namespace

std::vector<std::string> StaticMap::write(const std::string& out_dir)
{
    auto& m = *impl_;
    auto t0 = Clock::now();
    m.drain();
    m.throwIfFailed();
    m.t_queue_wait += secondsSince(t0);
    t0 = Clock::now();
    if (m.p.exclude_dynamic)
    {
        m.removeMappedObjects(m.last_dynamic);
        if (m.p.detect_appeared) m.excludeAppeared(true);
        if (m.p.detect_vanished) m.dropVanished();
    }
    m.t_segmentation += secondsSince(t0);

    t0 = Clock::now();
    std::error_code ec;
    if (!std::filesystem::is_directory(out_dir, ec))
        throw std::runtime_error("static_map: output folder '" + out_dir +
                                 "' does not exist or is not a folder");
    {
        // Probe: a clear message for an unwritable folder before any PCL/OctoMap call.
        const std::string probe = out_dir + "/.map_static.probe";
        std::ofstream f(probe);
        if (!f)
            throw std::runtime_error("static_map: cannot write in output folder '" + out_dir + "'");
        f.close();
        std::filesystem::remove(probe, ec);
    }
    m.final_points = m.points();
    m.written = true;
    const std::string base = out_dir + "/map_static";
    atomicWrite(base + ".pcd",
                [&](const std::string& t) { detail::writePcdBinary(t, m.final_points); });
    atomicWrite(base + ".ply",
                [&](const std::string& t) { detail::writePlyBinary(t, m.final_points); });
    m.octree->updateInnerOccupancy();
    m.octree->prune();
    atomicWrite(base + ".bt",
                [&](const std::string& t)
                {
                    std::ofstream f(t, std::ios::binary);
                    writeOctomapBinary(*m.octree, f);
                    f.close();
                    if (!f) throw std::runtime_error("cannot write '" + t + "' (OctoMap)");
                });
    atomicWrite(base + ".ot",
                [&](const std::string& t)
                {
                    // The colour tree: the maximum-likelihood occupancy of the OcTree (occupied
                    // and free), coloured by the voxel map's points.
                    octomap::ColorOcTree ct(m.p.octomap_resolution_m);
                    std::stringstream ss;
                    writeOctomapNodes(*m.octree, ss);
                    ct.readBinaryData(ss);
                    for (size_t i = 0; i < m.final_points.xyz.size(); ++i)
                    {
                        const auto& q = m.final_points.xyz[i];
                        const auto& c = m.final_points.bgr[i];
                        octomap::OcTreeKey k;
                        if (!ct.coordToKeyChecked(octomap::point3d(q.x(), q.y(), q.z()), k))
                            continue;
                        auto* node = ct.search(k);
                        if (node && ct.isNodeOccupied(node))
                            ct.integrateNodeColor(k, c[2], c[1], c[0]);
                    }
                    ct.updateInnerOccupancy();
                    if (!ct.write(t))
                        throw std::runtime_error("cannot write '" + t + "' (OctoMap)");
                });
    m.t_export += secondsSince(t0);
    for (const auto& pl : m.planes)
        MRPT_LOG_DEBUG_STREAM("structure plane n="
                              << pl.n.transpose() << " d=" << pl.d << " lo=" << pl.lo.transpose()
                              << " hi=" << pl.hi.transpose() << " support=" << pl.support);
    MRPT_LOG_INFO_STREAM("static map: "
                         << m.final_points.xyz.size() << " points, " << m.octree->getNumLeafNodes()
                         << " octree leaves, " << m.stats.keyframes << " keyframes of " << m.frames
                         << " frames, " << m.stats.voxels_removed << " voxels removed as dynamic, "
                         << m.stats.voxels_changed << " as appeared (" << m.change_seeds.size()
                         << " seeds), " << m.stats.voxels_vanished
                         << " as vanished; change detection " << m.stats.change_seconds << " s");
    return {"map_static.pcd", "map_static.ply", "map_static.bt", "map_static.ot"};
}

core::MapPoints StaticMap::staticPoints() const
{
    impl_->drain();
    if (impl_->written) return impl_->final_points;
    return {};
}

core::MapPoints StaticMap::currentPoints() const
{
    impl_->drain();
    return impl_->points();
}

core::StageSeconds StaticMap::stageSeconds() const
{
    const auto& m = *impl_;
    m.drain();
    std::lock_guard<std::mutex> lk(m.mtx);
    return {{"integration", m.t_integration},
            {"segmentation", m.t_segmentation},
            {"export", m.t_export},
            {"map_insert", m.t_insert - m.stats.octomap_seconds - m.t_appeared},
            {"map_octomap", m.stats.octomap_seconds},
            {"map_planes", m.t_planes},
            {"map_segment", m.t_segment},
            {"map_remove", m.t_remove},
            {"map_change", m.stats.change_seconds},
            {"map_worker_cpu", m.t_worker_cpu},
            {"map_queue_wait", m.t_queue_wait}};
}

StaticMap::Stats StaticMap::stats() const
{
    impl_->drain();
    Stats s = impl_->stats;
    s.frames = impl_->frames;
    s.voxels = impl_->voxels.size();
    s.structure_planes = impl_->planes.size();
    return s;
}

std::map<std::string, size_t> StaticMap::counters() const
{
    const Stats s = stats();
    return {{"keyframes", s.keyframes},
            {"voxels", s.voxels},
            {"points_integrated", s.points_integrated},
            {"points_excluded", s.points_excluded},
            {"voxels_removed", s.voxels_removed},
            {"voxels_dropped", s.voxels_dropped},
            {"voxels_changed", s.voxels_changed},
            {"voxels_vanished", s.voxels_vanished},
            {"structure_planes", s.structure_planes}};
}

namespace
{
const core::Registrar<core::Mapping> kStaticMap(core::mappingRegistry(), "static_map",
                                                [] { return std::make_unique<StaticMap>(); });
}  // namespace

}  // namespace dekf::mapping
