// Static map on the simulated room (issue 5, Mapping; scene of issue 4): integration with the
// true poses, the moved objects' landmarks reported dynamic by a fake backend (seeds from the
// ground-truth label images), map contamination with and without exclusion; the worker thread
// (async) gives the same map as processing in update().
#include <dekf/mapping/StaticMap.h>
#include <dekf/simulation/rgbd/RgbdGroundTruth.h>
#include <dekf/simulation/rgbd/RgbdSimulator.h>
#include <gtest/gtest.h>
#include <mrpt/io/CFileGZInputStream.h>
#include <mrpt/obs/CObservation3DRangeScan.h>
#include <mrpt/serialization/CArchive.h>
#include <unistd.h>

#include <filesystem>
#include <map>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "SyntheticScene.h"

using namespace dekf;
using namespace dekf::mapping;

namespace
{
struct SimFrame
{
    std::shared_ptr<core::RgbdFrame> rgbd;
    cv::Mat labels;  ///< CV_16U
    Eigen::Vector3d robot;
    double t_s = 0;
};

/// Reads the rawlog's RGB-D observations as RgbdFrames (depth in metres, BGR).
std::vector<SimFrame> readFrames(const std::string& rawlog, const sim::RgbdGroundTruth& gt)
{
    std::vector<SimFrame> out;
    mrpt::io::CFileGZInputStream in(rawlog);
    auto ar = mrpt::serialization::archiveFrom(in);
    const std::string dir = std::filesystem::path(rawlog).parent_path().string();
    for (;;)
    {
        mrpt::serialization::CSerializable::Ptr obj;
        try
        {
            obj = ar.ReadObject();
        }
        catch (const std::exception&)
        {
            break;
        }
        auto obs = std::dynamic_pointer_cast<mrpt::obs::CObservation3DRangeScan>(obj);
        if (!obs) continue;
        const size_t k = out.size();
        SimFrame sf;
        auto f = std::make_shared<core::RgbdFrame>();
        const auto& cam = obs->cameraParamsIntensity;
        f->width = static_cast<int>(obs->rangeImage.cols());
        f->height = static_cast<int>(obs->rangeImage.rows());
        f->fx = cam.fx();
        f->fy = cam.fy();
        f->cx = cam.cx();
        f->cy = cam.cy();
        f->T_robot_camera = obs->sensorPose + obs->relativePoseIntensityWRTDepth;
        f->depth_m.resize(static_cast<size_t>(f->width) * f->height);
        for (int v = 0; v < f->height; ++v)
            for (int u = 0; u < f->width; ++u)
                f->depth_m[static_cast<size_t>(v) * f->width + u] =
                    static_cast<float>(obs->rangeImage(v, u) * obs->rangeUnits);
        const cv::Mat img = obs->intensityImage.asCvMat<cv::Mat>(mrpt::img::SHALLOW_COPY);
        if (img.channels() == 3 && img.cols == f->width && img.rows == f->height)
        {
            f->bgr.resize(static_cast<size_t>(f->width) * f->height * 3);
            for (int v = 0; v < f->height; ++v)
                std::memcpy(&f->bgr[static_cast<size_t>(v) * f->width * 3], img.ptr<uint8_t>(v),
                            static_cast<size_t>(f->width) * 3);
        }
        sf.rgbd = f;
        EXPECT_LT(k, gt.robot.size());
        EXPECT_LT(k, gt.frames.size());
        const auto& rp = gt.robot.at(k);
        sf.robot = {rp.p.x(), rp.p.y(), rp.yaw()};
        sf.t_s = rp.t;
        sf.labels = cv::imread(dir + "/" + gt.frames.at(k).labels_png, cv::IMREAD_UNCHANGED);
        EXPECT_EQ(sf.labels.type(), CV_16U);
        out.push_back(std::move(sf));
    }
    return out;
}

/// Camera pose of a frame.
mrpt::poses::CPose3D cameraPose(const SimFrame& f)
{
    return mrpt::poses::CPose3D(f.robot.x(), f.robot.y(), 0, f.robot.z(), 0, 0) +
           f.rgbd->T_robot_camera;
}

/// Pixels of `label` with depth, on a coarse grid (deterministic order).
std::vector<std::pair<int, int>> labelPixels(const SimFrame& f, uint16_t label, int step)
{
    std::vector<std::pair<int, int>> px;
    for (int v = step / 2; v < f.rgbd->height; v += step)
        for (int u = step / 2; u < f.rgbd->width; u += step)
            if (f.labels.at<uint16_t>(v, u) == label && f.rgbd->depthAt(u, v) > 0)
                px.emplace_back(u, v);
    return px;
}

Eigen::Vector3d pixelToWorld(const SimFrame& f, int u, int v)
{
    const auto& r = *f.rgbd;
    const double d = r.depthAt(u, v);
    const Eigen::Vector3d pc((u - r.cx) / r.fx * d, (v - r.cy) / r.fy * d, d);
    Eigen::Vector3d pw;
    cameraPose(f).composePoint(pc.x(), pc.y(), pc.z(), pw.x(), pw.y(), pw.z());
    return pw;
}

/// `n` points spread over the object's pixels in the frame where it shows most, among frames
/// [from, to).
std::vector<Eigen::Vector3d> objectPoints(const std::vector<SimFrame>& frames, uint16_t label,
                                          size_t from, size_t to, size_t n)
{
    size_t best = to, best_count = 0;
    for (size_t k = from; k < to; ++k)
    {
        const size_t c = labelPixels(frames[k], label, 4).size();
        if (c > best_count)
        {
            best_count = c;
            best = k;
        }
    }
    std::vector<Eigen::Vector3d> pts;
    if (best == to || best_count < 20) return pts;
    const auto px = labelPixels(frames[best], label, 4);
    for (size_t i = 0; i < n; ++i)
    {
        const auto& q = px[(i * px.size()) / n + px.size() / (2 * n)];
        pts.push_back(pixelToWorld(frames[best], q.first, q.second));
    }
    return pts;
}

struct MovedObject
{
    uint16_t id = 0;
    size_t event_frame = 0, detect_frame = 0;
    bool removed = false;
    std::vector<Eigen::Vector3d> old_pts, new_pts;
    std::vector<sim::GtObjectBox> boxes;  ///< old and new place
};

/// Share of map points inside a moved object's true box (old or new place) grown by 1 cm,
/// ignoring the floor band z < 2 cm and, with `wall_band_m` > 0, points that close to the room's
/// walls (the wall behind a wall-mounted object lies within 1 cm of its box).
double contamination(const core::MapPoints& m, const std::vector<MovedObject>& moved,
                     size_t* inside = nullptr, double wall_band_m = 0.0,
                     const Eigen::Vector3d& room = Eigen::Vector3d::Zero())
{
    size_t n = 0;
    std::map<uint16_t, size_t> per_object;
    for (const auto& q : m.xyz)
    {
        const Eigen::Vector3d p = q.cast<double>();
        if (p.z() < 0.02) continue;
        if (wall_band_m > 0 && (p.x() < wall_band_m || p.y() < wall_band_m ||
                                p.x() > room.x() - wall_band_m || p.y() > room.y() - wall_band_m))
            continue;
        bool in = false;
        for (const auto& o : moved)
            for (const auto& b : o.boxes)
                if (!in && b.contains(p, 0.01))
                {
                    in = true;
                    ++per_object[o.id];
                }
        if (in) ++n;
    }
    for (const auto& kv : per_object) std::printf("  object %u: %zu points\n", kv.first, kv.second);
    if (inside) *inside = n;
    return m.xyz.empty() ? 0.0 : static_cast<double>(n) / m.xyz.size();
}
}  // namespace

TEST(StaticMapSim, ContaminationWithAndWithoutExclusion)
{
    const std::string ini = std::string(DEKF_SOURCE_DIR) + "/config/sim/rgbd_test.ini";
    const auto dir =
        std::filesystem::temp_directory_path() / ("dekf_map_sim_" + std::to_string(::getpid()));
    std::filesystem::remove_all(dir);
    std::filesystem::create_directories(dir);
    const std::string rawlog = (dir / "room.rawlog").string();
    {
        auto cfg = core::Config::fromFile(ini);
        cfg.getString("simulation", "mode", "");
        sim::simulateRgbd(cfg, rawlog, 3);
    }
    const auto gt = sim::RgbdGroundTruth::load(rawlog);
    const auto frames = readFrames(rawlog, gt);
    ASSERT_EQ(frames.size(), gt.frames.size());

    // The moved objects: landmarks on their surfaces (old place before the event, new place
    // after it), reported dynamic a few frames after the object (or its empty place) is seen.
    std::vector<MovedObject> moved;
    for (const auto& mv : gt.moves)
    {
        MovedObject o;
        o.id = mv.object_id;
        o.event_frame = mv.frame;
        o.removed = mv.action == "remove";
        const uint16_t label = mv.object_id;
        o.old_pts = objectPoints(frames, label, 0, mv.frame, 4);
        ASSERT_EQ(o.old_pts.size(), 4u) << mv.name;
        size_t first_seen = frames.size();
        if (!o.removed)
        {
            o.new_pts = objectPoints(frames, label, mv.frame, frames.size(), 4);
            for (size_t k = mv.frame; k < frames.size() && first_seen == frames.size(); ++k)
                if (labelPixels(frames[k], label, 4).size() >= 20) first_seen = k;
        }
        else
        {
            // the empty place comes into view: an old point projects inside the image
            for (size_t k = mv.frame; k < frames.size() && first_seen == frames.size(); ++k)
            {
                double x, y, z;
                (-cameraPose(frames[k]))
                    .composePoint(o.old_pts[0].x(), o.old_pts[0].y(), o.old_pts[0].z(), x, y, z);
                const auto& r = *frames[k].rgbd;
                const double u = r.fx * x / z + r.cx, v = r.fy * y / z + r.cy;
                if (z > 0.4 && u >= 0 && v >= 0 && u < r.width && v < r.height) first_seen = k;
            }
        }
        o.detect_frame = std::min(first_seen + 5, frames.size() - 1);
        for (const auto& b : gt.objects)
            if (b.object_id == mv.object_id) o.boxes.push_back(b);
        std::printf("moved object %s (%s): event frame %zu, detected at %zu, %zu boxes\n",
                    mv.name.c_str(), mv.action.c_str(), o.event_frame, o.detect_frame,
                    o.boxes.size());
        moved.push_back(o);
    }
    ASSERT_FALSE(moved.empty());

    StaticMap::Stats stats_async, stats_sync;
    auto run = [&](bool exclude, bool async)
    {
        StaticMap map;
        StaticMapParams p;
        p.exclude_dynamic = exclude;
        p.async = async;
        map.setParams(p);
        mapping::test::FakeBackend be;
        for (size_t k = 0; k < frames.size(); ++k)
        {
            core::Step step;
            step.index = k;
            step.source = rawlog + " frame " + std::to_string(k);
            step.rgbd = frames[k].rgbd;
            be.robot_est.x = frames[k].robot;
            be.lms.clear();
            be.assoc.clear();
            for (const auto& o : moved)
            {
                const bool dyn = k >= o.detect_frame;
                for (size_t j = 0; j < o.old_pts.size(); ++j)
                {
                    core::LandmarkEstimate l;
                    l.id = 1000 * o.id + static_cast<core::LandmarkId>(j);
                    l.cls = dyn ? core::LandmarkClass::Dynamic : core::LandmarkClass::Static;
                    l.p_world = o.old_pts[j];
                    if (dyn)
                    {
                        l.has_old_place = true;
                        l.p_old = o.old_pts[j];
                        l.located = j < o.new_pts.size();
                        if (l.located) l.p_world = o.new_pts[j];
                    }
                    be.lms.push_back(l);
                }
                if (!dyn) continue;
                // observations of this frame on the object, associated with its landmarks
                const auto px = labelPixels(frames[k], o.id, 8);
                for (size_t i = 0; i < px.size() && i < 24; i += 4)
                {
                    core::LandmarkObservation ob;
                    ob.u_px = px[i].first;
                    ob.v_px = px[i].second;
                    step.observations.push_back(ob);
                    be.assoc.push_back(1000 * o.id + static_cast<core::LandmarkId>(i % 4));
                }
            }
            map.update(step, be);
        }
        const auto out = dir / ((exclude ? "with" : "without") + std::string(async ? "" : "_sync"));
        std::filesystem::create_directories(out);
        map.write(out.string());
        const auto st = map.stats();
        if (exclude) (async ? stats_async : stats_sync) = st;
        const auto sec = map.stageSeconds();
        std::printf(
            "exclude=%d: %zu keyframes, %zu points, %zu voxels removed, %zu points excluded, "
            "integration %.2f s, segmentation %.2f s, export %.2f s\n",
            exclude, st.keyframes, map.staticPoints().xyz.size(), st.voxels_removed,
            st.points_excluded, sec.at("integration"), sec.at("segmentation"), sec.at("export"));
        return map.staticPoints();
    };
    const auto with = run(true, true);
    const auto without = run(false, true);
    // The worker thread changes nothing: the same map, bit for bit, as processing in update().
    const auto with_sync = run(true, false);
    ASSERT_EQ(with_sync.xyz.size(), with.xyz.size());
    for (size_t i = 0; i < with.xyz.size(); ++i)
    {
        ASSERT_EQ(with_sync.xyz[i], with.xyz[i]) << i;
        ASSERT_EQ(with_sync.bgr[i], with.bgr[i]) << i;
    }
    EXPECT_EQ(stats_sync.keyframes, stats_async.keyframes);
    EXPECT_EQ(stats_sync.voxels, stats_async.voxels);
    EXPECT_EQ(stats_sync.points_integrated, stats_async.points_integrated);
    EXPECT_EQ(stats_sync.points_excluded, stats_async.points_excluded);
    EXPECT_EQ(stats_sync.voxels_removed, stats_async.voxels_removed);
    EXPECT_EQ(stats_sync.voxels_changed, stats_async.voxels_changed);
    EXPECT_EQ(stats_sync.voxels_vanished, stats_async.voxels_vanished);
    EXPECT_GT(stats_async.voxels_removed, 0u);
    size_t in_with = 0, in_without = 0;
    const double c_with = contamination(with, moved, &in_with);
    const double c_without = contamination(without, moved, &in_without);
    std::printf("map contamination: %.4f (%zu of %zu) with exclusion, %.4f (%zu of %zu) without\n",
                c_with, in_with, with.xyz.size(), c_without, in_without, without.xyz.size());
    const Eigen::Vector3d room(5.0, 4.0, 2.5);  // [room] of rgbd_test.ini
    const double w_with = contamination(with, moved, nullptr, 0.01, room);
    const double w_without = contamination(without, moved, nullptr, 0.01, room);
    std::printf("without the 1 cm wall band: %.4f with exclusion, %.4f without\n", w_with,
                w_without);
    EXPECT_LE(c_with, 0.01);
    EXPECT_LE(w_with, 0.005);
    EXPECT_GT(c_without, 2.0 * c_with);
    // Exclusion removes the moved objects, not the room: most points stay.
    EXPECT_GE(static_cast<double>(with.xyz.size()), 0.9 * without.xyz.size());
    std::filesystem::remove_all(dir);
}
