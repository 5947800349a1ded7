#include <dekf/core/Json.h>
#include <dekf/core/Progress.h>
#include <dekf/core/Trajectory.h>
#include <dekf/simulation/rgbd/RandomScene.h>
#include <dekf/simulation/rgbd/RgbdSimulator.h>
#include <mrpt/core/format.h>
#include <mrpt/img/CImage.h>
#include <mrpt/io/CStream.h>
#include <mrpt/obs/CObservationOdometry.h>
#include <mrpt/poses/CPose2D.h>
#include <mrpt/serialization/CArchive.h>
#include <mrpt/system/filesystem.h>
#include <zlib.h>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstring>
#include <future>
#include <limits>
#include <sstream>
#include <stdexcept>
#include <thread>

namespace dekf::sim
{
namespace
{
using Clock = std::chrono::steady_clock;
double secondsSince(Clock::time_point t0)
{
    return std::chrono::duration<double>(Clock::now() - t0).count();
}

uint64_t mix64(uint64_t z)
{
    z += 0x9E3779B97F4A7C15ULL;
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

ObjectPose poseAfter(const EventParams& e, const ObjectPose& before)
{
    ObjectPose p = before;
    if (e.action == "remove")
    {
        p.present = false;
        return p;
    }
    p.x = e.to[0];
    p.y = e.to[1];
    p.yaw = e.to[2] * M_PI / 180;
    if (e.to_base_z_m >= 0) p.base_z = e.to_base_z_m;
    p.present = true;
    return p;
}

std::string poseCsv(const ObjectPose& p, bool valid)
{
    if (!valid) return "nan,nan,nan,nan";
    return mrpt::format("%.6f,%.6f,%.6f,%.6f", p.x, p.y, p.base_z, p.yaw * 180 / M_PI);
}

void ensureDirectory(const std::string& dir)
{
    if (dir.empty() || mrpt::system::directoryExists(dir)) return;
    if (!mrpt::system::createDirectory(dir) && !mrpt::system::directoryExists(dir))
        throw std::runtime_error("cannot create directory '" + dir + "'");
}

/// A gzip output stream like mrpt::io::CFileGZOutputStream, plus zlib's Huffman-only strategy
/// (2-3 times faster on noisy images; still a plain gzip file for any MRPT reader).
class GzWriter : public mrpt::io::CStream
{
   public:
    GzWriter(const std::string& path, int level, bool huffman_only) : path_(path)
    {
        const std::string mode = "wb" + std::to_string(level) + (huffman_only ? "h" : "");
        f_ = gzopen(path.c_str(), mode.c_str());
        if (f_ == nullptr) throw std::runtime_error("cannot write rawlog '" + path + "'");
        gzbuffer(f_, 1 << 20);
    }
    GzWriter(const GzWriter&) = delete;
    GzWriter& operator=(const GzWriter&) = delete;
    ~GzWriter() override
    {
        if (f_ != nullptr) gzclose(f_);
    }
    void close()
    {
        if (f_ == nullptr) return;
        const int rc = gzclose(f_);
        f_ = nullptr;
        if (rc != Z_OK) throw std::runtime_error("error closing rawlog '" + path_ + "'");
    }
    size_t Read(void*, size_t) override { throw std::logic_error("GzWriter is write-only"); }
    size_t Write(const void* buf, size_t n) override
    {
        if (n == 0) return 0;
        if (f_ == nullptr) throw std::runtime_error("rawlog '" + path_ + "' is closed");
        if (gzwrite(f_, buf, static_cast<unsigned>(n)) != static_cast<int>(n))
        {
            // zlib's own message, or the system's (a full disk: "No space left on device").
            int code = Z_OK;
            const char* what = gzerror(f_, &code);
            const std::string reason = code == Z_ERRNO ? std::strerror(errno) : what;
            throw std::runtime_error("error writing rawlog '" + path_ + "': " + reason);
        }
        pos_ += n;
        return n;
    }
    uint64_t Seek(int64_t, CStream::TSeekOrigin) override
    {
        throw std::logic_error("GzWriter cannot seek");
    }
    uint64_t getTotalBytesCount() const override { return pos_; }
    uint64_t getPosition() const override { return pos_; }
    std::string getStreamDescription() const override { return "gzip file '" + path_ + "'"; }

   private:
    std::string path_;
    gzFile f_ = nullptr;
    uint64_t pos_ = 0;
};

bool containsLabel(const RenderBuffers& b, uint16_t id)
{
    return std::find(b.labels.begin(), b.labels.end(), id) != b.labels.end();
}
}  // namespace

RgbdOutputPaths RgbdOutputPaths::fromRawlog(const std::string& rawlog_path)
{
    RgbdOutputPaths p;
    p.rawlog = rawlog_path;
    const auto slash = rawlog_path.find_last_of('/');
    const auto dot = rawlog_path.find_last_of('.');
    p.stem = (dot != std::string::npos && (slash == std::string::npos || dot > slash + 1))
                 ? rawlog_path.substr(0, dot)
                 : rawlog_path;
    p.gt_tum = p.stem + ".gt.tum";
    p.gt_camera_tum = p.stem + ".gt_camera.tum";
    p.gt_objects_csv = p.stem + ".gt_objects.csv";
    p.gt_moves_csv = p.stem + ".gt_moves.csv";
    p.gt_frames_csv = p.stem + ".gt_frames.csv";
    p.gt_label_ids_csv = p.stem + ".gt_label_ids.csv";
    p.gt_scene_ini = p.stem + ".gt_scene.ini";
    p.labels_dir = p.stem + "_gt_labels";
    p.images_dir = p.stem + "_Images";
    return p;
}

RgbdSimulator::RgbdSimulator(RgbdScenario scenario, uint64_t seed)
    : mrpt::system::COutputLogger("dekf::sim::RgbdSimulator"), sc_(std::move(scenario)), seed_(seed)
{
    scene_ = std::make_unique<RgbdScene>(sc_.room, sc_.objects);
    for (size_t i = 0; i < scene_->numObjects(); ++i)
        initial_poses_.push_back(scene_->objectPose(i));
    std::mt19937_64 rng(mix64(seed ^ 0x0D0E0E7ULL));
    path_ = simulateRobotPath(sc_.robot, sc_.odometry, sc_.camera.frame_rate_hz, rng);
    const double max_ticks = static_cast<double>(std::numeric_limits<int32_t>::max());
    for (const auto& f : path_.frames)
        if (std::abs(static_cast<double>(f.ticks_left)) > max_ticks ||
            std::abs(static_cast<double>(f.ticks_right)) > max_ticks)
            throw core::ConfigError(
                "[odometry] ticks_per_m: the cumulative encoder count overflows 32 bits on this "
                "path");
}

int RgbdSimulator::threads() const
{
    if (sc_.output.threads > 0) return sc_.output.threads;
    return std::max(1, static_cast<int>(std::thread::hardware_concurrency()));
}

mrpt::Clock::time_point RgbdSimulator::stamp(size_t k) const
{
    // mrpt::Clock counts 100 ns ticks from its own epoch: start from fromDouble(), then add
    // whole ticks so that frame times are exact multiples of the frame period.
    return mrpt::Clock::fromDouble(sc_.output.start_time_s) +
           mrpt::Clock::duration(path_.frames.at(k).t_ns / 100);
}

size_t RgbdSimulator::eventFrame(size_t e) const
{
    const int64_t t_ns = std::llround(sc_.events.at(e).time_s * 1e9);
    const size_t k =
        static_cast<size_t>((t_ns + path_.frame_period_ns - 1) / path_.frame_period_ns);
    return std::min(k, path_.frames.size());
}

void RgbdSimulator::setSceneAtFrame(size_t k)
{
    for (size_t i = 0; i < initial_poses_.size(); ++i) scene_->setObjectPose(i, initial_poses_[i]);
    for (size_t e = 0; e < sc_.events.size(); ++e)
    {
        if (eventFrame(e) > k) continue;
        const auto i = static_cast<size_t>(sc_.objectIndex(sc_.events[e].object));
        scene_->setObjectPose(i, poseAfter(sc_.events[e], scene_->objectPose(i)));
    }
}

void RgbdSimulator::renderFrame(size_t k, RenderBuffers& out, bool labels_only) const
{
    const auto& f = path_.frames.at(k);
    scene_->render(pinholeFrom(sc_.camera),
                   cameraPoseInWorld(sc_.camera, f.x, f.y, f.theta, f.t_ns * 1e-9), out, threads(),
                   labels_only);
}

void RgbdSimulator::validate(const core::Config& cfg)
{
    const size_t n = path_.frames.size();
    const double duration = static_cast<double>(path_.frames.back().t_ns) * 1e-9;
    const double fp = static_cast<double>(path_.frame_period_ns) * 1e-9;
    RenderBuffers buf;

    // Events: inside the path's time, and out of view (old and new place) when they happen.
    for (size_t e = 0; e < sc_.events.size(); ++e)
    {
        const auto& ev = sc_.events[e];
        const std::string S = "event_" + ev.name;
        const size_t kf = eventFrame(e);
        if (kf >= n)
            cfg.fail(S, "time_s",
                     mrpt::format("after the end of the path (%.3f s long)", duration));
        // The scene just before this event: all earlier events applied.
        for (size_t i = 0; i < initial_poses_.size(); ++i)
            scene_->setObjectPose(i, initial_poses_[i]);
        for (size_t p = 0; p < e; ++p)
        {
            const auto i = static_cast<size_t>(sc_.objectIndex(sc_.events[p].object));
            scene_->setObjectPose(i, poseAfter(sc_.events[p], scene_->objectPose(i)));
        }
        const auto oi = static_cast<size_t>(sc_.objectIndex(ev.object));
        const uint16_t id = RgbdScene::objectLabel(oi);
        if (ev.action != "remove")
            scene_->setGhosts({RgbdScene::Ghost{oi, poseAfter(ev, scene_->objectPose(oi))}});
        auto inView = [&](size_t k)
        {
            renderFrame(k, buf, true);
            return containsLabel(buf, id);
        };
        // Frames checked: those within clearance_s of the event frame, and at least the frame
        // before it and the event frame itself.
        const auto reach = static_cast<size_t>(std::floor(sc_.event_clearance_s / fp + 1e-9));
        const size_t first = kf > std::max<size_t>(reach, 1) ? kf - std::max<size_t>(reach, 1) : 0;
        const size_t last = std::min(n - 1, kf + reach);
        for (size_t k = first; k <= last; ++k)
        {
            if (!inView(k)) continue;
            // Report where the object (old and new place) is out of view, to help fix the time.
            std::string clear;
            const size_t lo =
                kf > static_cast<size_t>(30 / fp) ? kf - static_cast<size_t>(30 / fp) : 0;
            const size_t hi = std::min(n, kf + static_cast<size_t>(30 / fp));
            size_t run_start = 0;
            bool in_run = false;
            for (size_t j = lo; j <= hi; ++j)
            {
                const bool ok = j < hi && !inView(j);
                if (ok && !in_run)
                {
                    run_start = j;
                    in_run = true;
                }
                else if (!ok && in_run)
                {
                    in_run = false;
                    if (static_cast<double>(j - run_start) * fp > 2 * sc_.event_clearance_s)
                        clear += mrpt::format(" [%.2f, %.2f]", static_cast<double>(run_start) * fp,
                                              static_cast<double>(j - 1) * fp);
                }
            }
            scene_->setGhosts({});
            cfg.fail(
                S, "time_s",
                mrpt::format("object '%s' (its place before or after the %s) is in view of the "
                             "camera at t = %.3f s (frame %zu), within clearance_s = %g s of the "
                             "event. Times within 30 s where it is out of view (s):%s",
                             ev.object.c_str(), ev.action.c_str(), static_cast<double>(k) * fp, k,
                             sc_.event_clearance_s, clear.empty() ? " none" : clear.c_str()));
        }
        scene_->setGhosts({});
    }

    // The robot never drives into an object.
    std::vector<std::string> placed_by;
    for (const auto& o : sc_.objects) placed_by.push_back("object_" + o.name + "|pose");
    for (size_t k = 0; k < n; ++k)
    {
        setSceneAtFrame(k);
        for (size_t e = 0; e < sc_.events.size(); ++e)
            if (eventFrame(e) == k)
                placed_by[static_cast<size_t>(sc_.objectIndex(sc_.events[e].object))] =
                    "event_" + sc_.events[e].name + "|to";
        const auto& f = path_.frames[k];
        for (size_t i = 0; i < scene_->numObjects(); ++i)
        {
            const auto& p = scene_->objectPose(i);
            if (!p.present || !scene_->footprintContains(i, p, f.x, f.y, sc_.robot.robot_radius_m))
                continue;
            const auto bar = placed_by[i].find('|');
            cfg.fail(placed_by[i].substr(0, bar), placed_by[i].substr(bar + 1),
                     mrpt::format("the robot (radius %g m) runs into object '%s' at t = %.3f s "
                                  "(%.2f, %.2f)",
                                  sc_.robot.robot_radius_m, scene_->objectName(i).c_str(),
                                  static_cast<double>(f.t_ns) * 1e-9, f.x, f.y));
        }
    }
    setSceneAtFrame(0);
}

RgbdRunStats RgbdSimulator::run(const std::string& out_rawlog_path)
{
    const auto t_start = Clock::now();
    RgbdRunStats stats;
    const auto P = RgbdOutputPaths::fromRawlog(out_rawlog_path);
    ensureDirectory(mrpt::system::extractFileDirectory(P.rawlog));
    if (sc_.output.write_labels) ensureDirectory(P.labels_dir);
    const bool external = sc_.output.image_storage == "external";
    const bool handheld = sc_.camera.path == "handheld";
    if (external) ensureDirectory(P.images_dir);

    mrpt::img::CImage::DISABLE_JPEG_COMPRESSION(true);
    GzWriter gz(P.rawlog, sc_.output.gz_level, sc_.output.gz_strategy == "huffman");
    auto arch = mrpt::serialization::archiveFrom(gz);

    const auto& cam = sc_.camera;
    std::ostringstream tum, tum_cam, objects, moves, frames;
    tum << "# timestamp tx ty tz qx qy qz qw\n";
    tum_cam << "# timestamp tx ty tz qx qy qz qw\n";
    objects << "time_s,frame,object_id,name,shape,present,x_m,y_m,base_z_m,yaw_deg,size_x_m,"
               "size_y_m,size_z_m\n";
    moves << "time_s,frame,event,object_id,name,action,from_x_m,from_y_m,from_base_z_m,"
             "from_yaw_deg,to_x_m,to_y_m,to_base_z_m,to_yaw_deg\n";
    frames << "frame,time_s,labels_png\n";
    auto objectRow = [&](double t, size_t k, size_t i)
    {
        const auto& p = scene_->objectPose(i);
        const auto sz = scene_->objectSize(i);
        objects << mrpt::format("%.9f,%zu,%u,%s,%s,%d,", t, k, RgbdScene::objectLabel(i),
                                sc_.objects[i].name.c_str(), sc_.objects[i].shape.c_str(),
                                p.present ? 1 : 0)
                << poseCsv(p, true) << mrpt::format(",%.6f,%.6f,%.6f\n", sz.x(), sz.y(), sz.z());
    };

    for (size_t i = 0; i < initial_poses_.size(); ++i) scene_->setObjectPose(i, initial_poses_[i]);
    const double t0 = mrpt::Clock::toDouble(stamp(0));
    for (size_t i = 0; i < scene_->numObjects(); ++i) objectRow(t0, 0, i);

    RenderBuffers buf;
    SensorFrame sf;
    std::future<void> pending;
    double write_s = 0;
    core::Progress progress("rgbd frames", path_.frames.size());
    for (size_t k = 0; k < path_.frames.size(); ++k)
    {
        const auto ts = stamp(k);
        const double t = mrpt::Clock::toDouble(ts);
        for (size_t e = 0; e < sc_.events.size(); ++e)
        {
            if (eventFrame(e) != k) continue;
            const auto& ev = sc_.events[e];
            const auto i = static_cast<size_t>(sc_.objectIndex(ev.object));
            const ObjectPose before = scene_->objectPose(i);
            const ObjectPose after = poseAfter(ev, before);
            scene_->setObjectPose(i, after);
            moves << mrpt::format("%.9f,%zu,%s,%u,%s,%s,", t, k, ev.name.c_str(),
                                  RgbdScene::objectLabel(i), ev.object.c_str(), ev.action.c_str())
                  << poseCsv(before, before.present) << "," << poseCsv(after, after.present)
                  << "\n";
            objectRow(t, k, i);
            MRPT_LOG_INFO_FMT("t = %.3f s (frame %zu): %s '%s'", t - t0, k, ev.action.c_str(),
                              ev.object.c_str());
        }

        const auto& f = path_.frames[k];
        auto t1 = Clock::now();
        const Eigen::Isometry3d T_world_cam =
            cameraPoseInWorld(cam, f.x, f.y, f.theta, f.t_ns * 1e-9);
        scene_->render(pinholeFrom(cam), T_world_cam, buf, threads(), false);
        stats.render_s += secondsSince(t1);

        t1 = Clock::now();
        applySensorModel(cam, buf, seed_, k, sf, threads());
        auto scan = makeRangeScan(cam, sf, ts);
        auto odo = mrpt::obs::CObservationOdometry::Create();
        odo->sensorLabel = "ODOMETRY";
        odo->timestamp = ts;
        odo->odometry = mrpt::poses::CPose2D(f.odo_x, f.odo_y, f.odo_theta);
        odo->hasEncodersInfo = true;
        odo->encoderLeftTicks = static_cast<int32_t>(f.ticks_left);
        odo->encoderRightTicks = static_cast<int32_t>(f.ticks_right);
        odo->hasVelocities = true;
        odo->velocityLocal = mrpt::math::TTwist2D(f.v_mps, 0, f.w_radps);
        stats.sensor_s += secondsSince(t1);

        // Serialisation, gzip and PNG run in one background task per frame while the next
        // frame renders; tasks run one after the other, so the file order is the frame order.
        const std::string label_name =
            sc_.output.write_labels ? mrpt::format("%06zu.png", k) : std::string();
        if (pending.valid()) pending.get();
        pending = std::async(
            std::launch::async,
            [&, k, scan, odo, label_name, labels = buf.labels,
             rgb = external ? sf.bgr : std::vector<uint8_t>()]() mutable
            {
                const auto t2 = Clock::now();
                if (external)
                {
                    const std::string name = mrpt::format("rgb_%06zu.png", k);
                    const std::string file = P.images_dir + "/" + name;
                    const cv::Mat bgr(cam.height_px, cam.width_px, CV_8UC3, rgb.data());
                    if (!cv::imwrite(file, bgr, {cv::IMWRITE_PNG_COMPRESSION, 1}))
                        throw std::runtime_error("cannot write image '" + file + "'");
                    scan->intensityImage.setExternalStorage(name);
                }
                if (!handheld) arch << *odo;  // a hand-held camera has no wheel odometry
                arch << *scan;
                if (!label_name.empty())
                {
                    const std::string file = P.labels_dir + "/" + label_name;
                    const cv::Mat lab(cam.height_px, cam.width_px, CV_16UC1, labels.data());
                    if (!cv::imwrite(file, lab, {cv::IMWRITE_PNG_COMPRESSION, 1}))
                        throw std::runtime_error("cannot write label image '" + file + "'");
                }
                write_s += secondsSince(t2);
            });

        const auto tumLine = [t](const Eigen::Isometry3d& T)
        {
            core::StampedPose p;
            p.t = t;
            p.p = T.translation();
            p.q = Eigen::Quaterniond(T.rotation());
            return core::formatTumLine(p) + "\n";
        };
        // The carrier: the robot base, or the tilted hand-held device.
        tum << (handheld ? tumLine(carrierPoseInWorld(cam, f.x, f.y, f.theta, f.t_ns * 1e-9))
                         : core::formatTumLine(core::planarPose(t, f.x, f.y, f.theta)) + "\n");
        tum_cam << tumLine(T_world_cam);
        frames << mrpt::format("%zu,%.9f,", k, t)
               << (label_name.empty()
                       ? std::string()
                       : P.labels_dir.substr(P.labels_dir.find_last_of('/') + 1) + "/" + label_name)
               << "\n";
        progress.update(k + 1);
    }
    if (pending.valid()) pending.get();
    stats.write_s = write_s;
    progress.finish();
    gz.close();

    std::ostringstream ids;
    ids << "label,name,kind\n0,none,none\n1,floor,room\n2,ceiling,room\n3,wall_x0,room\n"
           "4,wall_x1,room\n5,wall_y0,room\n6,wall_y1,room\n";
    for (size_t i = 0; i < sc_.objects.size(); ++i)
        ids << RgbdScene::objectLabel(i) << "," << sc_.objects[i].name << ","
            << sc_.objects[i].shape << "\n";
    core::writeFileAtomic(P.gt_tum, tum.str());
    core::writeFileAtomic(P.gt_camera_tum, tum_cam.str());
    core::writeFileAtomic(P.gt_objects_csv, objects.str());
    core::writeFileAtomic(P.gt_moves_csv, moves.str());
    core::writeFileAtomic(P.gt_frames_csv, frames.str());
    core::writeFileAtomic(P.gt_label_ids_csv, ids.str());

    stats.frames = path_.frames.size();
    stats.total_s = secondsSince(t_start);
    MRPT_LOG_INFO_FMT(
        "wrote %zu frames (%.1f s of path, %zu laps) to '%s' in %.2f s: render %.2f s, sensor "
        "%.2f s, write %.2f s",
        stats.frames, static_cast<double>(path_.frames.back().t_ns) * 1e-9, path_.lap_end_s.size(),
        P.rawlog.c_str(), stats.total_s, stats.render_s, stats.sensor_s, stats.write_s);
    return stats;
}

void simulateRgbd(const dekf::core::Config& file_cfg, const std::string& out_rawlog_path,
                  uint64_t seed, mrpt::system::VerbosityLevel verbosity)
{
    // With a [random] section the scene itself is drawn from the seed (RandomScene.h): the
    // sections it draws are added to a copy of the file's config, which the rest reads.
    core::Config cfg = file_cfg;
    const bool random = file_cfg.hasSection("random");
    if (random)
    {
        RandomSceneParams rp;
        rp.load(cfg);
        generateRandomScene(cfg, rp, seed);
    }
    auto scenario = RgbdScenario::load(cfg);
    {
        // Unknown keys in the simulator's own sections fail now, not after minutes of rendering
        // (the caller's final checkAllUsed() still covers the whole file).
        core::Config mine = cfg;
        for (const auto& s : cfg.sections())
            if (!RgbdScenario::isScenarioSection(s) && s != "random") mine.markSectionUsed(s);
        mine.checkAllUsed();
    }
    RgbdSimulator sim(std::move(scenario), seed);
    sim.setMinLoggingLevel(verbosity);
    std::string laps;
    for (double t : sim.path().lap_end_s) laps += mrpt::format(" %.2f", t);
    sim.logFmt(mrpt::system::LVL_INFO, "path: %zu frames, %.2f s, laps end at (s):%s",
               sim.path().frames.size(), static_cast<double>(sim.path().frames.back().t_ns) * 1e-9,
               laps.c_str());
    if (random)
    {
        std::string events;
        for (const auto& e : sim.scenario().events)
            events += mrpt::format(" %s at %.2f s;", e.name.c_str(), e.time_s);
        sim.logFmt(mrpt::system::LVL_INFO,
                   "random scene (seed %llu): %.2f m x %.2f m room, %zu objects, events:%s",
                   static_cast<unsigned long long>(seed), sim.scenario().room.size_x_m,
                   sim.scenario().room.size_y_m, sim.scenario().objects.size(), events.c_str());
    }
    sim.validate(cfg);
    sim.run(out_rawlog_path);
    // The scenario in effect (all of its keys were read by RgbdScenario::load above), for the
    // evaluation's ray casts (dekf::app::RgbdEvaluator).
    core::writeFileAtomic(
        RgbdOutputPaths::fromRawlog(out_rawlog_path).gt_scene_ini,
        "; dekf-simulate rgbd: scenario in effect (for the evaluation)\n" + cfg.effective());
    // The caller checks the file's keys: the simulator's sections were checked on the copy.
    for (const auto& s : file_cfg.sections())
        if (RgbdScenario::isScenarioSection(s) || s == "random") file_cfg.markSectionUsed(s);
}
}  // namespace dekf::sim
