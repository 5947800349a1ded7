#include <dekf/mapping/StaticMap.h>

#include <octomap/OcTree.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <set>
#include <stdexcept>

#include "ChangeDetection.h"
#include "Exporters.h"
#include "KeyframeWorker.h"
#include "OctoMapLayer.h"
#include "Segmentation.h"
#include "StructureModel.h"
#include "VoxelMap.h"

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
// Composition: the units of src/static_map (docs/mapping.md "Source layout")
// --------------------------------------------------------------------------------------------
namespace
{
using Clock = std::chrono::steady_clock;
using detail::secondsSince;
}  // namespace

struct StaticMap::Impl
{
    StaticMapParams p;
    // ---- The map (the worker's side while keyframes are queued).
    detail::VoxelMap voxels;
    detail::OctoMapLayer occupancy;
    detail::StructureModel structure;
    detail::AppearedSeeds seeds;
    Stats stats;
    double t_integration = 0, t_segmentation = 0, t_export = 0;
    /// Sub-stages: decimated grid and voxel insertion, plane detection, frame segmentation,
    /// removal from the voxel map (dynamic landmarks' places).
    double t_insert = 0, t_planes = 0, t_segment = 0, t_remove = 0;
    /// Part of t_insert spent growing appeared objects (also in stats.change_seconds).
    double t_appeared = 0;
    size_t fail_at_keyframe = 0;
    std::string fail_message;
    /// Per-keyframe scratch (the worker's), kept so that its memory is reused: the decimated
    /// grid, the points for the OctoMap.
    detail::FrameGrid grid;
    octomap::Pointcloud cloud;

    // ---- Caller's side (update(), write(), queries; never touched by the worker).
    /// The dynamic landmarks of the latest estimate: what write() applies (final exclusions).
    std::vector<core::LandmarkEstimate> last_dynamic;
    bool have_keyframe = false;
    mrpt::poses::CPose3D last_keyframe_pose;
    size_t frames_since_keyframe = 0;
    size_t frames = 0;
    core::MapPoints final_points;
    bool written = false;
    mrpt::system::COutputLogger* log = nullptr;

    /// The queue of keyframes (async): one worker thread processes them in order. Last member:
    /// its thread runs processKeyframe on the members above.
    detail::KeyframeWorker worker{[this](const detail::KeyframeJob& job) { processKeyframe(job); }};

    ~Impl() { worker.stop(); }

    /// Clears map and queue state (the worker must be stopped).
    void reset()
    {
        worker.clearError();
        frames = 0;
        last_dynamic.clear();
        written = false;
        final_points = {};
        voxels.reset(p.voxel_size_m);
        occupancy = detail::OctoMapLayer(p);
        structure = detail::StructureModel(p);
        seeds = {};
        have_keyframe = false;
        frames_since_keyframe = 0;
        stats = {};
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

    /// Processes one keyframe (in the worker when async).
    void processKeyframe(const detail::KeyframeJob& job);
    /// Voxel insertion with appeared evidence, then the OctoMap (ray casting).
    void integrate(const core::RgbdFrame& f, const mrpt::poses::CPose3D& T_wc,
                   detail::FrameGrid& g);
    /// Removes the mapped objects of the dynamic landmarks of `lms` from the voxel map and
    /// releases their OctoMap cells.
    void removeMappedObjects(const std::vector<core::LandmarkEstimate>& lms);
};

void StaticMap::Impl::integrate(const core::RgbdFrame& f, const mrpt::poses::CPose3D& T_wc,
                                detail::FrameGrid& g)
{
    const int s = p.depth_stride_px;
    cloud.clear();
    cloud.reserve(g.depth.size());
    const bool colour = p.use_colour && f.hasColour();
    const bool appear = p.exclude_dynamic && p.detect_appeared;
    const auto stamp = static_cast<uint16_t>(stats.keyframes & 0xffff);
    const auto min_kf = static_cast<uint8_t>(p.change_min_keyframes);
    detail::AppearedCellCache cell_cache;
    // The voxels of the left and the upper neighbour: at the map's stride and voxel size most
    // points share a voxel with one of them, and this skips the hash lookup (a cache miss) for
    // those. Voxel addresses are stable while nothing is erased (VoxelMap.h).
    constexpr uint64_t kNoKey = ~uint64_t(0);
    struct Memo
    {
        uint64_t key = kNoKey;
        detail::Voxel* v = nullptr;
    };
    std::vector<Memo> up(static_cast<size_t>(std::max(g.gw, 0)));
    for (int gy = 0; gy < g.gh; ++gy)
    {
        Memo left;
        for (int gx = 0; gx < g.gw; ++gx)
        {
            Memo& above = up[static_cast<size_t>(gx)];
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
            const uint64_t key = voxels.keyOf(q);
            detail::Voxel* vp = key == left.key    ? left.v
                                : key == above.key ? above.v
                                                   : voxels.find(key);
            const bool is_new = vp == nullptr;
            if (is_new)
            {
                if (voxels.size() >= static_cast<size_t>(p.max_map_voxels))
                {
                    ++stats.voxels_dropped;
                    continue;
                }
                vp = &voxels.insert(key);
            }
            detail::Voxel& v = *vp;
            // Appeared evidence (before this keyframe enters the OctoMap): a new voxel in a
            // confidently free cell, or a voxel with such evidence seen again.
            if (appear && !v.changed && !g.structure[i] && g.depth[i] <= p.change_max_depth_m &&
                (is_new ? detail::inAppearedCell(p, *occupancy.octree, q, cell_cache)
                        : (v.evidence_kf > 0 && v.last_evidence_kf != stamp)))
                detail::addAppearedEvidence(v, key, stamp, min_kf, seeds);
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
            left = above = Memo{key, vp};
        }
    }
    if (appear && !seeds.pending.empty())
    {
        const auto t_app = Clock::now();
        detail::excludeAppeared(p, structure, false, seeds, voxels, stats);
        t_appeared += secondsSince(t_app);
        stats.change_seconds += secondsSince(t_app);
    }
    const auto t_oct = Clock::now();
    occupancy.insertRays(
        cloud, octomap::point3d(static_cast<float>(T_wc.x()), static_cast<float>(T_wc.y()),
                                static_cast<float>(T_wc.z())));
    // Lazy evaluation skips inner nodes and pruning per insertion; catch up regularly so that
    // the tree stays pruned (memory) and inner occupancies are valid.
    constexpr size_t kPruneEvery = 20;
    if (stats.keyframes % kPruneEvery == 0) occupancy.prune();
    stats.octomap_seconds += secondsSince(t_oct);
}

void StaticMap::Impl::removeMappedObjects(const std::vector<core::LandmarkEstimate>& lms)
{
    const auto removed = detail::removeMappedObjects(p, voxels, structure, lms);
    if (!removed) return;
    occupancy.releaseCells(removed->centroids, voxels, removed->ball);
    stats.voxels_removed += removed->centroids.size();
}

void StaticMap::Impl::processKeyframe(const detail::KeyframeJob& job)
{
    ++stats.keyframes;
    if (fail_at_keyframe != 0 && stats.keyframes == fail_at_keyframe)
        throw std::runtime_error(fail_message);
    structure.setFloor(job.up.cast<float>(), static_cast<float>(job.floor_offset), job.has_floor);
    const core::RgbdFrame& f = *job.frame;
    const mrpt::poses::CPose3D& T_world_camera = job.T_world_camera;

    auto t0 = Clock::now();
    detail::FrameGrid& g = grid;
    detail::buildGrid(f, T_world_camera, p.depth_stride_px, g);
    t_integration += secondsSince(t0);
    t_insert += secondsSince(t0);

    t0 = Clock::now();
    structure.detectPlanes(g.p_world, g.depth, job.step_index);
    for (size_t i = 0; i < g.depth.size(); ++i)
        if (g.depth[i] > 0) g.structure[i] = structure.isStructure(g.p_world[i]) ? 1 : 0;
    t_planes += secondsSince(t0);
    if (p.exclude_dynamic)
    {
        const auto t1 = Clock::now();
        detail::segmentFrame(p, f, T_world_camera, job.dynamic, job.dynamic_px, g);
        const auto t2 = Clock::now();
        removeMappedObjects(job.dynamic);
        t_segment += std::chrono::duration<double>(t2 - t1).count();
        t_remove += secondsSince(t2);
    }
    t_segmentation += secondsSince(t0);

    t0 = Clock::now();
    if (p.exclude_dynamic && p.detect_vanished &&
        stats.keyframes % static_cast<size_t>(p.vanish_every_n_keyframes) == 0)
        detail::seeThrough(p, voxels, f, T_world_camera, g);
    stats.change_seconds += secondsSince(t0);
    t_segmentation += secondsSince(t0);

    t0 = Clock::now();
    integrate(f, T_world_camera, g);
    t_integration += secondsSince(t0);
    t_insert += secondsSince(t0);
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
    impl_->worker.stop();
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
    impl_->worker.stop();
    impl_->p = p;
    impl_->reset();
}

const StaticMapParams& StaticMap::params() const
{
    return impl_->p;
}

void StaticMap::failAtKeyframeForTest(size_t keyframe, const std::string& message)
{
    impl_->worker.drain();
    impl_->fail_at_keyframe = keyframe;
    impl_->fail_message = message;
}

void StaticMap::update(const core::Step& step, const core::Backend& backend)
{
    auto& m = *impl_;
    m.worker.throwIfFailed();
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
    detail::KeyframeJob job;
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
    m.worker.submit(std::move(job), m.p.async, static_cast<size_t>(m.p.async_max_queued_keyframes));
}

std::vector<std::string> StaticMap::write(const std::string& out_dir)
{
    auto& m = *impl_;
    m.worker.finish();
    auto t0 = Clock::now();
    if (m.p.exclude_dynamic)
    {
        m.removeMappedObjects(m.last_dynamic);
        if (m.p.detect_appeared)
            detail::excludeAppeared(m.p, m.structure, true, m.seeds, m.voxels, m.stats);
        if (m.p.detect_vanished) m.stats.voxels_vanished += detail::dropVanished(m.p, m.voxels);
    }
    m.t_segmentation += secondsSince(t0);

    t0 = Clock::now();
    detail::checkOutputFolder(out_dir);
    m.final_points = m.voxels.points(m.p.min_points_per_voxel);
    m.written = true;
    detail::writeMapFiles(out_dir + "/map_static", m.final_points, m.occupancy);
    m.t_export += secondsSince(t0);
    for (const auto& pl : m.structure.planes())
        MRPT_LOG_DEBUG_STREAM("structure plane n="
                              << pl.n.transpose() << " d=" << pl.d << " lo=" << pl.lo.transpose()
                              << " hi=" << pl.hi.transpose() << " support=" << pl.support);
    MRPT_LOG_INFO_STREAM("static map: "
                         << m.final_points.xyz.size() << " points, "
                         << m.occupancy.octree->getNumLeafNodes() << " octree leaves, "
                         << m.stats.keyframes << " keyframes of " << m.frames << " frames, "
                         << m.stats.voxels_removed << " voxels removed as dynamic, "
                         << m.stats.voxels_changed << " as appeared (" << m.seeds.accepted.size()
                         << " seeds), " << m.stats.voxels_vanished
                         << " as vanished; change detection " << m.stats.change_seconds << " s");
    return {"map_static.pcd", "map_static.ply", "map_static.bt", "map_static.ot"};
}

core::MapPoints StaticMap::staticPoints() const
{
    impl_->worker.drain();
    if (impl_->written) return impl_->final_points;
    return {};
}

core::MapPoints StaticMap::currentPoints() const
{
    impl_->worker.drain();
    return impl_->voxels.points(impl_->p.min_points_per_voxel);
}

core::StageSeconds StaticMap::stageSeconds() const
{
    const auto& m = *impl_;
    m.worker.drain();
    return {{"integration", m.t_integration},
            {"segmentation", m.t_segmentation},
            {"export", m.t_export},
            {"map_insert", m.t_insert - m.stats.octomap_seconds - m.t_appeared},
            {"map_octomap", m.stats.octomap_seconds},
            {"map_planes", m.t_planes},
            {"map_segment", m.t_segment},
            {"map_remove", m.t_remove},
            {"map_change", m.stats.change_seconds},
            {"map_worker_cpu", m.worker.cpuSeconds()},
            {"map_queue_wait", m.worker.queueWaitSeconds()}};
}

StaticMap::Stats StaticMap::stats() const
{
    impl_->worker.drain();
    Stats s = impl_->stats;
    s.frames = impl_->frames;
    s.voxels = impl_->voxels.size();
    s.structure_planes = impl_->structure.planes().size();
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
