/// \file RgbdFrontend.cpp
/// Frontend stage "rgbd": RGB-D rawlogs into Point3D steps (see RgbdFrontend.h).

#include "dekf/frontend/rgbd/RgbdFrontend.h"

#include <dekf/core/Config.h>
#include <dekf/core/Trajectory.h>
#include <mrpt/img/CImage.h>
#include <mrpt/math/wrap2pi.h>
#include <mrpt/obs/CActionCollection.h>
#include <mrpt/obs/CActionRobotMovement2D.h>
#include <mrpt/obs/CObservationOdometry.h>
#include <mrpt/obs/CSensoryFrame.h>
#include <mrpt/system/filesystem.h>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <exception>
#include <mutex>
#include <numeric>
#include <sstream>
#include <thread>

namespace dekf::frontend
{
using mrpt::obs::CObservation3DRangeScan;
using Clock = std::chrono::steady_clock;

namespace
{
double secondsSince(Clock::time_point t0)
{
    return std::chrono::duration<double>(Clock::now() - t0).count();
}

std::string labelText(const std::string& label)
{
    return "'" + label + "'";
}
}  // namespace

void RgbdFrontendParams::load(const core::Config& cfg, const std::string& s)
{
    DEKF_LOAD(cfg, s, *this, sensor_label);
    DEKF_LOAD(cfg, s, *this, detector);
    DEKF_LOAD(cfg, s, *this, max_features);
    DEKF_LOAD(cfg, s, *this, threads);
    DEKF_LOAD(cfg, s, *this, prefetch);
    DEKF_LOAD(cfg, s, *this, max_image_pixels);
    if (!(max_image_pixels >= 1)) cfg.fail(s, "max_image_pixels", "must be >= 1");
    core::checkNonNegative(cfg, s, "max_features", max_features);
    core::checkRange(cfg, s, "threads", threads, 0, 256);
    if (!detectorRegistry().has(detector))
    {
        std::string known;
        for (const auto& n : detectorRegistry().names()) known += (known.empty() ? "" : ", ") + n;
        cfg.fail(s, "detector", "unknown detector (registered: " + known + ")");
    }

    motion = cfg.getChoice(s, "motion", motion, {"auto", "odometry", "visual", "fused"});
    odometry.load(cfg, s);
    DEKF_LOAD(cfg, s, *this, fusion_probability);
    DEKF_LOAD(cfg, s, *this, odometry_calibration);
    if (!(fusion_probability > 0 && fusion_probability < 1))
        cfg.fail(s, "fusion_probability", "violates 0 < fusion_probability < 1");
}

void rawDepthInIntensityFrame(const CObservation3DRangeScan& obs, int width, int height,
                              cv::Mat& out)
{
    const int rows = static_cast<int>(obs.rangeImage.rows());
    const int cols = static_cast<int>(obs.rangeImage.cols());
    if (out.rows != height || out.cols != width || out.type() != CV_32F)
        out.create(height, width, CV_32F);
    out.setTo(0.0f);
    const auto& kd = obs.cameraParams;
    const auto& ki = obs.cameraParamsIntensity;
    const double fx = kd.fx(), fy = kd.fy(), cx = kd.cx(), cy = kd.cy();
    const double units = obs.rangeUnits;
    // Per-column and per-row ray slopes of the depth camera (MRPT depth frame: X forward,
    // Y left, Z up): P = X (1, ky, kz).
    std::vector<double> ky(static_cast<size_t>(cols)), kz(static_cast<size_t>(rows));
    for (int c = 0; c < cols; ++c) ky[static_cast<size_t>(c)] = (cx - c) / fx;
    for (int r = 0; r < rows; ++r) kz[static_cast<size_t>(r)] = (cy - r) / fy;

    // T_depth_intensity; a point of the depth frame in the intensity optical frame is
    // R^T (P - t).
    const auto& T = obs.relativePoseIntensityWRTDepth;
    const Eigen::Matrix3d R = T.getRotationMatrix().asEigen();
    const Eigen::Vector3d t(T.x(), T.y(), T.z());
    Eigen::Matrix3d R0;  // the usual optical-frame rotation: x = -Y, y = -Z, z = X
    R0 << 0, 0, 1, -1, 0, 0, 0, -1, 0;
    const bool registered = (R - R0).cwiseAbs().maxCoeff() < 1e-9 && t.norm() < 1e-9 &&
                            rows == height && cols == width && ki.fx() == fx && ki.fy() == fy &&
                            ki.cx() == cx && ki.cy() == cy;

    for (int r = 0; r < rows; ++r)
    {
        const double kzr = kz[static_cast<size_t>(r)];
        float* orow = registered ? out.ptr<float>(r) : nullptr;
        for (int c = 0; c < cols; ++c)
        {
            const uint16_t raw = obs.rangeImage(r, c);
            if (raw == 0) continue;
            double X = raw * units;
            const double kyc = ky[static_cast<size_t>(c)];
            if (!obs.range_is_depth) X /= std::sqrt(1 + kyc * kyc + kzr * kzr);
            if (!(X > 0) || !std::isfinite(X)) continue;
            if (registered)
            {
                orow[c] = static_cast<float>(X);  // same grid: the depth is the optical z
                continue;
            }
            const Eigen::Vector3d P(X, kyc * X, kzr * X);
            const Eigen::Vector3d q = R.transpose() * (P - t);
            if (!(q.z() > 0)) continue;
            const int u = static_cast<int>(std::lround(ki.fx() * q.x() / q.z() + ki.cx()));
            const int v = static_cast<int>(std::lround(ki.fy() * q.y() / q.z() + ki.cy()));
            if (u < 0 || v < 0 || u >= width || v >= height) continue;
            float& o = out.at<float>(v, u);
            if (o == 0.0f || q.z() < o) o = static_cast<float>(q.z());
        }
    }
}

void checkIntrinsics(const mrpt::img::TCamera& k, const std::string& where, const std::string& what)
{
    bool ok = k.fx() > 0 && k.fy() > 0 && std::isfinite(k.fx()) && std::isfinite(k.fy()) &&
              std::isfinite(k.cx()) && std::isfinite(k.cy());
    for (const double d : k.dist) ok = ok && std::isfinite(d);
    if (ok) return;
    std::ostringstream m;
    m << what
      << " intrinsics are not valid (fx, fy positive and finite, cx, cy and the "
         "distortion finite): fx = "
      << k.fx() << ", fy = " << k.fy() << ", cx = " << k.cx() << ", cy = " << k.cy();
    throwRawlogError(where, m.str());
}

std::vector<float> bitsToFloats(const uint8_t* bytes, int n_bytes)
{
    std::vector<float> f(static_cast<size_t>(n_bytes) * 8);
    for (int b = 0; b < n_bytes; ++b)
        for (int k = 0; k < 8; ++k)
            f[static_cast<size_t>(b * 8 + k)] = static_cast<float>((bytes[b] >> k) & 1);
    return f;
}

namespace
{
/// Path of an externally stored image: absolute as stored, else relative to `images_dir`.
std::string externalImagePath(const mrpt::img::CImage& img, const std::string& images_dir)
{
    const std::string& f = img.getExternalStorageFile();
    return !f.empty() && f[0] == '/' ? f : images_dir + "/" + f;
}

/// Replaces an externally stored intensity image by its pixels, read from `images_dir` (not
/// from MRPT's process-wide images path, so that several frontends can run at once). Returns
/// an empty string or why it failed.
std::string loadExternalIntensity(CObservation3DRangeScan& scan, const std::string& images_dir)
{
    if (!scan.hasIntensityImage || !scan.intensityImage.isExternallyStored()) return "";
    if (!mrpt::system::directoryExists(images_dir))
        return "stores its images externally, but the folder '" + images_dir + "' does not exist";
    const std::string path = externalImagePath(scan.intensityImage, images_dir);
    mrpt::img::CImage img;
    if (!mrpt::system::fileExists(path) || !img.loadFromFile(path))
        return "cannot read its external intensity image '" + path + "'";
    scan.intensityImage = std::move(img);
    return "";
}

/// Loads the external images of the RGB-D observations in `obj` (errors are left for the main
/// thread, which tries again and reports them with the record).
void preload(const mrpt::serialization::CSerializable::Ptr& obj, const std::string& images_dir)
{
    auto one = [&](const mrpt::obs::CObservation::Ptr& o)
    {
        auto scan = std::dynamic_pointer_cast<CObservation3DRangeScan>(o);
        if (!scan) return;
        try
        {
            if (loadExternalIntensity(*scan, images_dir).empty()) scan->load();
        }
        catch (const std::exception&)
        {
        }
    };
    if (auto sf = std::dynamic_pointer_cast<mrpt::obs::CSensoryFrame>(obj))
        for (const auto& o : *sf) one(o);
    else if (auto o = std::dynamic_pointer_cast<mrpt::obs::CObservation>(obj))
        one(o);
}
}  // namespace

/// Reads the rawlog in a background thread, a few records ahead, in file order.
class RgbdFrontend::Prefetcher
{
   public:
    struct Item
    {
        mrpt::serialization::CSerializable::Ptr obj;  ///< nullptr: end of file (or error)
        std::string where;
        double fraction = 0;
        std::exception_ptr error;
    };

    Prefetcher(std::unique_ptr<RawlogReader> reader, std::string images_dir)
        : reader_(std::move(reader)), images_dir_(std::move(images_dir))
    {
        thread_ = std::thread([this] { run(); });
    }
    ~Prefetcher()
    {
        {
            std::lock_guard<std::mutex> lk(m_);
            stop_ = true;
        }
        cv_.notify_all();
        thread_.join();
    }
    Item pop()
    {
        std::unique_lock<std::mutex> lk(m_);
        cv_.wait(lk, [this] { return !items_.empty(); });
        Item it = std::move(items_.front());
        items_.pop_front();
        cv_.notify_all();
        return it;
    }

   private:
    static constexpr size_t kAhead = 4;  // records (an odometry record is small)
    void run()
    {
        for (;;)
        {
            {
                std::unique_lock<std::mutex> lk(m_);
                cv_.wait(lk, [this] { return stop_ || items_.size() < kAhead; });
                if (stop_) return;
            }
            Item it;
            bool last = false;
            try
            {
                it.obj = reader_->next();
                it.where = reader_->where();
                it.fraction = reader_->fractionRead();
                if (it.obj)
                    preload(it.obj, images_dir_);
                else
                    last = true;
            }
            catch (...)
            {
                it.obj.reset();
                it.error = std::current_exception();
                last = true;
            }
            {
                std::lock_guard<std::mutex> lk(m_);
                items_.push_back(std::move(it));
            }
            cv_.notify_all();
            if (last) return;
        }
    }

    std::unique_ptr<RawlogReader> reader_;
    std::string images_dir_;
    std::mutex m_;
    std::condition_variable cv_;
    std::deque<Item> items_;
    bool stop_ = false;
    std::thread thread_;
};

RgbdFrontend::RgbdFrontend() = default;
RgbdFrontend::~RgbdFrontend() = default;

mrpt::serialization::CSerializable::Ptr RgbdFrontend::readNext(std::string& where)
{
    if (prefetcher_)
    {
        auto it = prefetcher_->pop();
        if (it.error)
        {
            error_ = it.error;  // the reading thread has stopped: keep reporting this
            std::rethrow_exception(it.error);
        }
        where = it.where;
        fraction_read_ = it.fraction;
        if (it.obj)
            ++records_read_;
        else
            fraction_read_ = 1.0;
        return it.obj;
    }
    mrpt::serialization::CSerializable::Ptr obj;
    try
    {
        obj = reader_->next();
    }
    catch (...)
    {
        error_ = std::current_exception();  // a truncated file stays truncated
        throw;
    }
    where = reader_->where();
    fraction_read_ = reader_->fractionRead();
    if (obj) ++records_read_;
    return obj;
}

std::map<std::string, size_t> RgbdFrontend::counters() const
{
    return {{"non_finite_points_dropped", non_finite_dropped_}};
}

std::vector<core::InputDamage> RgbdFrontend::inputDamage() const
{
    return reader_view_ ? reader_view_->damage() : std::vector<core::InputDamage>{};
}

void RgbdFrontend::configure(const core::Config& cfg, const std::string& section)
{
    params_.load(cfg, section);
    depth_ = DepthParams::load(cfg, "depth");
    selection_ = SelectionParams::load(cfg, "selection");
    vo_params_ = VisualOdometryParams::load(cfg, "visual_odometry");
    detector_ = createDetector(params_.detector, cfg);
    const int type = detector_->feature2d()->descriptorType();
    if (type != CV_32F && type != CV_8U)
        cfg.fail(section, "detector",
                 "descriptor type " + std::to_string(type) +
                     " is neither float nor binary (CV_8U); not supported");
}

void RgbdFrontend::open(const std::string& path)
{
    if (!detector_) detector_ = createDetector(params_.detector, core::Config());
    prefetcher_.reset();
    reader_view_ = nullptr;
    reader_ = std::make_unique<RawlogReader>(path, strict_input_);
    reader_view_ = reader_.get();
    path_ = path;
    records_read_ = 0;
    fraction_read_ = 0;
    odo_ = std::make_unique<OdometryTrack>(params_.odometry);
    vo_ = std::make_unique<VisualOdometry>(vo_params_);
    pending_moves_.clear();
    have_last_scan_ = false;
    have_prev_ = false;
    prev_vo_ = VoFrame{};
    chain_ = Eigen::Isometry3d::Identity();
    cal_ = Calibration{};
    queue_.clear();
    labels_seen_.clear();
    steps_ = scans_seen_ = 0;
    non_finite_dropped_ = 0;
    at_end_ = false;
    error_ = nullptr;
    ingest_s_ = features_s_ = depth_s_ = vo_s_ = 0;
    // External images live in <dir>/<stem>_Images (MRPT convention; built here because
    // CRawlog::detectImagesDirectory mangles absolute paths on MRPT 2.5.8).
    std::string dir = mrpt::system::extractFileDirectory(path);
    if (dir.empty()) dir = "./";
    if (dir.back() != '/') dir += '/';
    images_dir_ = dir + mrpt::system::extractFileName(path) + "_Images";
    mrpt::img::CImage::setImagesPathBase(images_dir_);
    // OpenCV's worker count is process-wide; another open frontend (a parallel run of
    // dekf-experiment or a batch) keeps it (OpenCvThreads.h).
    if (!threads_lease_.acquire(params_.threads))
        MRPT_LOG_WARN_STREAM(path << ": frontend.threads = " << params_.threads
                                  << " not applied: OpenCV keeps its " << cv::getNumThreads()
                                  << " worker threads while another run of this process is "
                                     "open (the count is process-wide)");
    if (params_.prefetch)
        prefetcher_ = std::make_unique<Prefetcher>(std::move(reader_), images_dir_);
}

void RgbdFrontend::pushObservation(const mrpt::obs::CObservation::Ptr& obs,
                                   const std::string& where)
{
    if (auto scan = std::dynamic_pointer_cast<CObservation3DRangeScan>(obs))
    {
        labels_seen_.insert(scan->sensorLabel);
        if (!params_.sensor_label.empty() && scan->sensorLabel != params_.sensor_label) return;
        if (scan->timestamp == INVALID_TIMESTAMP)
            throwRawlogError(where,
                             "CObservation3DRangeScan " + labelText(scan->sensorLabel) +
                                 " without a timestamp (needed to align odometry with the images)");
        // Increments of an action/sensory-frame rawlog end at this frame; the ones before the
        // first frame have no frame to start from.
        if (!pending_moves_.empty())
        {
            if (have_last_scan_)
                for (const auto& [mv, w] : pending_moves_)
                    odo_->addMovement(mv, last_scan_stamp_, scan->timestamp, w);
            else
                MRPT_LOG_INFO_STREAM(where << ": " << pending_moves_.size()
                                           << " odometry increment(s) before the first RGB-D "
                                              "frame dropped (the first frame has no motion)");
            pending_moves_.clear();
        }
        have_last_scan_ = true;
        last_scan_stamp_ = scan->timestamp;
        ++scans_seen_;
        Pending p;
        p.obs = scan;
        p.where = where;
        queue_.push_back(std::move(p));
        return;
    }
    if (auto odo = std::dynamic_pointer_cast<mrpt::obs::CObservationOdometry>(obs))
        odo_->addOdometry(*odo, where);
    // Other sensors are not used by this frontend.
}

bool RgbdFrontend::frontFrameReady() const
{
    if (queue_.empty()) return false;
    if (at_end_ || params_.motion == "visual") return true;
    const double t = mrpt::Clock::toDouble(queue_.front().obs->timestamp);
    if (!odo_->empty() && mrpt::Clock::toDouble(odo_->newest()) >= t - 1e-6) return true;
    // Read ahead for the odometry record after this frame, but no further than the gap that
    // would make it useless anyway (and a bounded number of frames, for memory).
    const double newest_frame = mrpt::Clock::toDouble(queue_.back().obs->timestamp);
    return newest_frame - t > params_.odometry.max_gap_s || queue_.size() >= 64;
}

void RgbdFrontend::pushObject(const mrpt::serialization::CSerializable::Ptr& obj,
                              const std::string& where)
{
    using namespace mrpt::obs;
    if (auto acts = std::dynamic_pointer_cast<CActionCollection>(obj))
    {
        const CActionCollection& ac = *acts;
        for (size_t i = 0; i < ac.size(); ++i)
            if (const auto* mv = dynamic_cast<const CActionRobotMovement2D*>(&ac.get(i)))
                pending_moves_.emplace_back(*mv, where);
        return;
    }
    if (auto sf = std::dynamic_pointer_cast<CSensoryFrame>(obj))
    {
        for (const auto& o : *sf) pushObservation(o, where);
        return;
    }
    if (auto o = std::dynamic_pointer_cast<CObservation>(obj))
    {
        pushObservation(o, where);
        return;
    }
    throwRawlogError(where, std::string("unexpected object of class ") +
                                obj->GetRuntimeClass()->className +
                                " (a rawlog holds actions, sensory frames or observations)");
}

bool RgbdFrontend::next(core::Step& step)
{
    if (!reader_ && !prefetcher_) throw std::logic_error("RgbdFrontend::next before open");
    if (error_) std::rethrow_exception(error_);
    while (!frontFrameReady() && !at_end_)
    {
        const auto t0 = Clock::now();
        std::string where;
        auto obj = readNext(where);
        if (obj)
            pushObject(obj, where);
        else
            at_end_ = true;
        ingest_s_ += secondsSince(t0);
    }
    if (queue_.empty())
    {
        if (steps_ == 0)
        {
            std::string seen;
            for (const auto& l : labels_seen_) seen += (seen.empty() ? "" : ", ") + labelText(l);
            throw RawlogError(
                path_ + ": no CObservation3DRangeScan" +
                (params_.sensor_label.empty()
                     ? std::string()
                     : " with sensor label " + labelText(params_.sensor_label) +
                           " ([frontend] sensor_label)") +
                " found in " + std::to_string(records_read_) + " records" +
                (seen.empty() ? std::string() : " (RGB-D labels present: " + seen + ")"));
        }
        return false;
    }
    Pending p = std::move(queue_.front());
    queue_.pop_front();
    makeStep(p, step);
    return true;
}

void RgbdFrontend::makeStep(Pending& p, core::Step& step)
{
    CObservation3DRangeScan& obs = *p.obs;
    const std::string& where = p.where;
    const std::string what = "CObservation3DRangeScan " + labelText(obs.sensorLabel);

    // ---- ingest: images into memory, grey image for detection, colour bytes.
    auto t0 = Clock::now();
    if (const std::string e = loadExternalIntensity(obs, images_dir_); !e.empty())
        throwRawlogError(where, what + " " + e);
    try
    {
        obs.load();
    }
    catch (const std::exception& e)
    {
        throwRawlogError(where, what + ": cannot load its external data from '" + images_dir_ +
                                    "': " + e.what());
    }
    if (!obs.hasRangeImage || obs.rangeImage.rows() == 0 || obs.rangeImage.cols() == 0)
        throwRawlogError(where, what + " has no range image");
    if (!obs.hasIntensityImage)
        throwRawlogError(where, what + " has no intensity image (needed for the features)");
    cv::Mat img;
    try
    {
        img = obs.intensityImage.asCvMatRef();
    }
    catch (const std::exception& e)
    {
        throwRawlogError(where, what + ": cannot read its intensity image (images folder '" +
                                    images_dir_ + "'): " + e.what());
    }
    if (img.empty()) throwRawlogError(where, what + " has an empty intensity image");
    const int w = img.cols, h = img.rows;
    const auto& ki = obs.cameraParamsIntensity;
    checkIntrinsics(ki, where, what + ": intensity camera (cameraParamsIntensity)");
    checkIntrinsics(obs.cameraParams, where, what + ": depth camera (cameraParams)");
    if (!(obs.rangeUnits > 0) || !std::isfinite(obs.rangeUnits))
        throwRawlogError(where, what + ": rangeUnits = " + std::to_string(obs.rangeUnits) +
                                    " m per depth unit is not a positive finite number");
    for (const auto& [name, n] :
         {std::pair<const char*, double>{"intensity", double(w) * h},
          std::pair<const char*, double>{
              "depth", double(obs.rangeImage.cols()) * double(obs.rangeImage.rows())}})
        if (n > params_.max_image_pixels)
            throwRawlogError(where, what + ": " + name + " image of " +
                                        std::to_string(static_cast<long long>(n)) +
                                        " pixels, above [frontend] max_image_pixels = " +
                                        std::to_string(params_.max_image_pixels));
    if (ki.ncols > 0 && ki.nrows > 0 && (int(ki.ncols) != w || int(ki.nrows) != h))
        MRPT_LOG_THROTTLE_WARN_STREAM(10.0, where << ": intensity image is " << w << "x" << h
                                                  << " but cameraParamsIntensity says " << ki.ncols
                                                  << "x" << ki.nrows
                                                  << "; using the intrinsics as given");

    auto frame = std::make_shared<core::RgbdFrame>();
    frame->width = w;
    frame->height = h;
    frame->fx = ki.fx();
    frame->fy = ki.fy();
    frame->cx = ki.cx();
    frame->cy = ki.cy();
    frame->T_robot_camera = obs.sensorPose + obs.relativePoseIntensityWRTDepth;

    cv::Mat img8 = img;
    if (img.depth() == CV_16U)
        img.convertTo(img8, CV_8U, 1.0 / 257.0);
    else if (img.depth() == CV_32F)
        img.convertTo(img8, CV_8U, 255.0);
    else if (img.depth() != CV_8U)
        throwRawlogError(where, what + ": intensity image of unsupported pixel type " +
                                    std::to_string(img.type()));
    cv::Mat grey;
    if (img8.channels() == 1)
        grey = img8;
    else if (img8.channels() == 3)
        cv::cvtColor(img8, grey, cv::COLOR_BGR2GRAY);
    else if (img8.channels() == 4)
        cv::cvtColor(img8, grey, cv::COLOR_BGRA2GRAY);
    else
        throwRawlogError(where, what + ": intensity image with " + std::to_string(img8.channels()) +
                                    " channels");
    if (img8.channels() >= 3)
    {
        frame->bgr.resize(static_cast<size_t>(w) * h * 3);
        cv::Mat dst(h, w, CV_8UC3, frame->bgr.data());
        if (img8.channels() == 3)
            img8.copyTo(dst);
        else
            cv::cvtColor(img8, dst, cv::COLOR_BGRA2BGR);
    }
    ingest_s_ += secondsSince(t0);

    // ---- features: detect and describe on the grey image.
    t0 = Clock::now();
    std::vector<cv::KeyPoint> kps;
    cv::Mat desc;
    detector_->detectAndCompute(grey, kps, desc);
    const int norm = detector_->defaultNorm();
    if (params_.detector == "surf")
    {
        // Our SURF is const and thread-safe after construction: the backend may describe points
        // of this frame (appearance test) while the next frame is detected.
        cv::Ptr<cv::Feature2D> f2d = detector_->feature2d();
        // A grey source image is shared with the observation (unloaded later): copy only then.
        const cv::Mat g = grey.data == img.data ? grey.clone() : grey;
        frame->describe = [f2d, g](const std::vector<core::RgbdFrame::ImagePoint>& pts)
        {
            std::vector<cv::KeyPoint> q;
            q.reserve(pts.size());
            for (const auto& pt : pts)
                q.emplace_back(
                    cv::Point2f(static_cast<float>(pt.u_px), static_cast<float>(pt.v_px)),
                    static_cast<float>(pt.size_px), -1.0f);
            cv::Mat d;
            if (!q.empty()) f2d->compute(g, q, d);
            std::vector<std::vector<float>> out(pts.size());
            if (d.rows == static_cast<int>(pts.size()) && d.type() == CV_32F)
                for (int i = 0; i < d.rows; ++i)
                    out[static_cast<size_t>(i)].assign(d.ptr<float>(i), d.ptr<float>(i) + d.cols);
            return out;
        };
    }
    features_s_ += secondsSince(t0);

    // ---- depth: raw depth for the frame, smoothed and gated copy for the keypoints, robust
    // depth, distinct features, back-projection.
    t0 = Clock::now();
    frame->depth_m.resize(static_cast<size_t>(w) * h);
    cv::Mat raw(h, w, CV_32F, frame->depth_m.data());
    rawDepthInIntensityFrame(obs, w, h, raw);
    const cv::Mat gated = smoothAndGate(raw, depth_);

    CameraModel cam;
    cam.fx = frame->fx;
    cam.fy = frame->fy;
    cam.cx = frame->cx;
    cam.cy = frame->cy;
    cam.width = w;
    cam.height = h;
    cam.T_robot_camera = frame->T_robot_camera;
    // Lens distortion (real Kinect rawlogs): backProject() undistorts the keypoint's ray.
    for (size_t i = 0; i < cam.dist.size(); ++i) cam.dist[i] = ki.dist[i];

    // Keypoints with a robust depth first (cheap), then the within-frame distinctness test
    // among those only (O(n^2) in their number).
    std::vector<int> with_depth;
    std::vector<double> depths;
    for (int i = 0; i < static_cast<int>(kps.size()); ++i)
        if (const auto d = robustDepth(gated, kps[static_cast<size_t>(i)].pt, depth_))
        {
            with_depth.push_back(i);
            depths.push_back(*d);
        }
    // Back-projected once, for the observations and visual odometry. A point or covariance
    // that is not finite (absurd intrinsics or distortion) is dropped and counted, not fatal.
    std::vector<FeaturePoint> points;
    points.reserve(with_depth.size());
    std::vector<int> finite;
    finite.reserve(with_depth.size());
    for (size_t a = 0; a < with_depth.size(); ++a)
    {
        const cv::KeyPoint& k = kps[static_cast<size_t>(with_depth[a])];
        FeaturePoint f = backProject(k.pt, depths[a], cam, depth_, k.size);
        if (!f.p_camera.allFinite() || !f.cov_camera.allFinite())
        {
            ++non_finite_dropped_;
            MRPT_LOG_THROTTLE_WARN_STREAM(
                10.0, where << ": " << what << ": keypoint at pixel ("
                            << kps[static_cast<size_t>(with_depth[a])].pt.x << ", "
                            << kps[static_cast<size_t>(with_depth[a])].pt.y
                            << ") back-projects to a non-finite point; dropped (counted in "
                               "summary.json frontend_counters)");
            continue;
        }
        finite.push_back(static_cast<int>(a));
        points.push_back(std::move(f));
    }
    std::vector<cv::KeyPoint> sub_kps;
    sub_kps.reserve(finite.size());
    cv::Mat sub_desc(static_cast<int>(finite.size()), desc.cols, desc.type());
    std::vector<double> sub_depths;
    sub_depths.reserve(finite.size());
    for (size_t a = 0; a < finite.size(); ++a)
    {
        const int i = with_depth[static_cast<size_t>(finite[a])];
        sub_kps.push_back(kps[static_cast<size_t>(i)]);
        desc.row(i).copyTo(sub_desc.row(static_cast<int>(a)));
        sub_depths.push_back(depths[static_cast<size_t>(finite[a])]);
    }
    depths.swap(sub_depths);
    std::vector<int> kept;
    if (!sub_kps.empty())
        kept = selectDistinct(sub_kps, sub_desc, norm, cv::Mat(), selection_, nullptr);
    // Strongest first (ties by keypoint order), capped.
    std::stable_sort(kept.begin(), kept.end(),
                     [&](int a, int b) {
                         return sub_kps[static_cast<size_t>(a)].response >
                                sub_kps[static_cast<size_t>(b)].response;
                     });

    counts_.detected = kps.size();
    counts_.with_depth = with_depth.size();
    counts_.distinct = kept.size();
    counts_.kept =
        std::min(kept.size(), params_.max_features > 0 ? static_cast<size_t>(params_.max_features)
                                                       : kept.size());
    MRPT_LOG_DEBUG_STREAM(where << ": keypoints " << counts_.detected << ", with depth "
                                << counts_.with_depth << ", distinct " << counts_.distinct
                                << ", kept " << counts_.kept);

    if (steps_ > 0 && obs.timestamp < last_stamp_)
        MRPT_LOG_THROTTLE_WARN_STREAM(
            10.0, where << ": RGB-D frame is older than the previous one (" << std::fixed
                        << mrpt::Clock::toDouble(obs.timestamp) << " < "
                        << mrpt::Clock::toDouble(last_stamp_) << " s); kept in file order");
    last_stamp_ = obs.timestamp;

    step = core::Step{};
    step.index = steps_++;
    step.stamp = obs.timestamp;
    step.source = where;
    step.model = core::ObservationModel::Point3D;
    step.T_robot_sensor = frame->T_robot_camera;
    step.fov.min_range_m = depth_.min_depth_m;
    step.fov.max_range_m = depth_.max_depth_m;
    step.fov.fov_h_rad = std::atan2(cam.cx, cam.fx) + std::atan2(w - cam.cx, cam.fx);
    step.fov.fov_v_rad = std::atan2(cam.cy, cam.fy) + std::atan2(h - cam.cy, cam.fy);
    step.fov_from_source = true;
    step.sensed = true;
    step.observations.reserve(kept.size());
    const bool binary = desc.type() == CV_8U;
    kept.resize(counts_.kept);
    // Visual odometry uses every keypoint with depth (not only the kept observations: more
    // support for the fit), so they are back-projected once for both.
    const bool want_vo = params_.motion != "odometry";
    for (int a : kept)
    {
        const cv::KeyPoint& k = sub_kps[static_cast<size_t>(a)];
        const FeaturePoint& f = points[static_cast<size_t>(a)];
        core::LandmarkObservation lo;
        lo.id = core::kNoId;
        lo.z = f.p_camera;
        lo.R = f.cov_camera;
        if (binary)
            lo.descriptor = bitsToFloats(sub_desc.ptr<uint8_t>(a), sub_desc.cols);
        else
        {
            const float* d = sub_desc.ptr<float>(a);
            lo.descriptor.assign(d, d + sub_desc.cols);
        }
        lo.u_px = k.pt.x;
        lo.v_px = k.pt.y;
        lo.response = k.response;
        lo.size_px = k.size;
        step.observations.push_back(std::move(lo));
    }
    depth_s_ += secondsSince(t0);

    // ---- motion: odometry at this image's time, visual odometry against the previous frame.
    t0 = Clock::now();
    VoFrame vo_frame;
    if (want_vo)
    {
        vo_frame.p.reserve(points.size());
        vo_frame.cov.reserve(points.size());
        for (const FeaturePoint& f : points)
        {
            vo_frame.p.push_back(f.p_camera);
            vo_frame.cov.push_back(f.cov_camera);
        }
        vo_frame.descriptors = sub_desc;
        vo_frame.norm = norm;
    }
    Eigen::Isometry3d T_rc = Eigen::Isometry3d::Identity();
    T_rc.matrix() =
        frame->T_robot_camera.getHomogeneousMatrixVal<mrpt::math::CMatrixDouble44>().asEigen();
    makeMotion(p, vo_frame, T_rc, step);
    prev_vo_ = std::move(vo_frame);
    prev_stamp_ = obs.timestamp;
    have_prev_ = true;
    odo_->dropBefore(obs.timestamp);
    vo_s_ += secondsSince(t0);

    step.rgbd = std::move(frame);
    obs.unload();  // external images: free them now
}

namespace
{
/// Signed planar distance of an increment (dx, dy, dphi): negative when driving backwards.
double signedDistance(const Eigen::Vector3d& d)
{
    return std::copysign(std::hypot(d.x(), d.y()), d.x());
}

/// An odometry motion as a planar pose increment with its covariance (wheel travel by midpoint
/// integration, first-order covariance).
std::pair<Eigen::Vector3d, Eigen::Matrix3d> planarIncrement(const core::Motion& m)
{
    if (m.kind == core::Motion::Kind::PoseIncrement) return {m.delta, m.cov};
    const double b = m.wheel_base_m;
    const double ds = 0.5 * (m.ds_right_m + m.ds_left_m);
    const double dphi = (m.ds_right_m - m.ds_left_m) / b;
    const double h = 0.5 * dphi, c = std::cos(h), sn = std::sin(h);
    Eigen::Matrix<double, 3, 2> J;  // d(x, y, phi) / d(ds_right, ds_left)
    const double dxr = 0.5 * c - ds * sn * 0.5 / b, dxl = 0.5 * c + ds * sn * 0.5 / b;
    const double dyr = 0.5 * sn + ds * c * 0.5 / b, dyl = 0.5 * sn - ds * c * 0.5 / b;
    J << dxr, dxl, dyr, dyl, 1.0 / b, -1.0 / b;
    Eigen::Matrix3d C = J * m.wheel_cov * J.transpose();
    C.diagonal().array() += 1e-12;
    return {Eigen::Vector3d(ds * c, ds * sn, dphi), C};
}
}  // namespace

std::pair<Eigen::Vector3d, Eigen::Matrix3d> RgbdFrontend::Calibration::apply(
    const Eigen::Vector3d& d, const Eigen::Matrix3d& C) const
{
    const Eigen::Vector3d out(scale_xy * d.x(), scale_xy * d.y(),
                              scale_phi * d.z() + phi_per_m * signedDistance(d));
    Eigen::Matrix3d Cs = C;
    Cs.topLeftCorner<2, 2>() *= scale_xy * scale_xy;
    Cs.row(2) *= scale_phi;
    Cs.col(2) *= scale_phi;
    return {out, Cs};
}

void RgbdFrontend::Calibration::add(const Eigen::Vector3d& raw, const Eigen::Vector3d& vis)
{
    const double ds = signedDistance(raw);
    xy_num += vis.head<2>().dot(raw.head<2>());
    xy_den += raw.head<2>().squaredNorm();
    path_m += std::abs(ds);
    const Eigen::Vector2d a(raw.z(), ds);
    phi_A += a * a.transpose();
    phi_b += a * vis.z();
    turn_rad += std::abs(raw.z());
    // Enough travel for the estimate to be well determined (docs/frontend_rgbd.md).
    constexpr double kMinPathM = 1.0, kMinTurnRad = 1.0;
    if (path_m >= kMinPathM && xy_den > 0) scale_xy = xy_num / xy_den;
    if (turn_rad >= kMinTurnRad && path_m >= kMinPathM &&
        std::abs(phi_A.determinant()) > 1e-9 * phi_A.squaredNorm())
    {
        const Eigen::Vector2d x = phi_A.ldlt().solve(phi_b);
        if (x.allFinite())
        {
            scale_phi = x[0];
            phi_per_m = x[1];
        }
    }
}

void RgbdFrontend::makeMotion(const Pending& p, const VoFrame& cur, const Eigen::Isometry3d& T_rc,
                              core::Step& step)
{
    core::MotionReport& rep = step.motion;
    rep = core::MotionReport{};
    rep.reported = true;
    rep.odometry_scale_xy = cal_.scale_xy;
    rep.odometry_scale_phi = cal_.scale_phi;
    rep.odometry_phi_per_m = cal_.phi_per_m;
    if (!have_prev_) return;  // the first frame: nothing to move from

    const std::string& mode = params_.motion;
    const mrpt::Clock::time_point t1 = p.obs->timestamp;

    // Odometry between the two images' timestamps.
    std::optional<core::Motion> odo;
    std::string odo_why;
    if (mode != "visual")
    {
        if (odo_->samplesSeen() == 0)
            odo_why = "the rawlog has no odometry";
        else
            odo = odo_->between(prev_stamp_, t1, &odo_why);
    }
    rep.odometry_ok = odo.has_value();

    // Visual odometry against the previous frame.
    std::optional<PlanarMotion> vis;
    std::string vis_why;
    if (mode != "odometry")
    {
        rep.visual_tried = true;
        const VoEstimate e = vo_->estimate(prev_vo_, cur, step.index);
        rep.visual_matches = e.matches;
        rep.visual_inliers = e.inliers;
        rep.visual_chi2_per_dof = e.chi2_per_dof;
        rep.visual_ok = e.ok;
        if (e.ok)
        {
            vis = planarRobotMotion(T_rc, e.T_prev_cur, e.cov);
            rep.visual_T_prev_cur = e.T_prev_cur.matrix();
        }
        else
            vis_why = "visual odometry failed: " + e.why;
    }

    // The full 6-DoF motion, for a backend that estimates the 6-DoF pose (pose = se3).
    if (vis)
    {
        step.motion6.valid = true;
        step.motion6.delta = vis->delta6;
        step.motion6.cov = vis->cov6;
    }

    // Odometry as a planar pose increment, uncorrected and corrected by the online calibration
    // (for fusion and as the fallback of `fused`).
    std::optional<std::pair<Eigen::Vector3d, Eigen::Matrix3d>> odo_raw, odo_cal;
    if (odo && mode != "odometry")
    {
        odo_raw = planarIncrement(*odo);
        odo_cal = cal_.apply(odo_raw->first, odo_raw->second);
    }
    auto increment = [](const Eigen::Vector3d& d, const Eigen::Matrix3d& C)
    {
        core::Motion m;
        m.kind = core::Motion::Kind::PoseIncrement;
        m.delta = d;
        m.cov = 0.5 * (C + C.transpose());
        m.has_cov = true;
        return m;
    };

    if (mode == "odometry")
    {
        if (odo)
        {
            step.motions.push_back(*odo);
            rep.source = core::MotionSource::Odometry;
        }
        else
            rep.why_none = odo_why;
    }
    else if (mode == "visual")
    {
        if (vis)
        {
            step.motions.push_back(increment(vis->delta, vis->cov));
            rep.source = core::MotionSource::Visual;
        }
        else
            rep.why_none = vis_why;
    }
    else  // fused, auto
    {
        if (vis && odo)
        {
            const auto& [od, oC] = *odo_cal;
            Eigen::Vector3d diff = vis->delta - od;
            diff.z() = mrpt::math::wrapToPi(diff.z());
            const Eigen::Matrix3d S = oC + vis->cov;
            const Eigen::Matrix3d Sinv = S.inverse();
            const double chi2 = diff.dot(Sinv * diff);
            if (chi2 < core::chi2Quantile(params_.fusion_probability, 3))
            {
                // Covariance-weighted fusion, in the form that needs no inverse of either.
                const Eigen::Matrix3d K = oC * Sinv;
                const Eigen::Vector3d x = od + K * diff;
                const Eigen::Matrix3d C = oC - K * oC;
                step.motions.push_back(increment(x, C));
                rep.source = core::MotionSource::Fused;
            }
            else
            {
                step.motions.push_back(increment(vis->delta, vis->cov));
                rep.source = core::MotionSource::Visual;
                rep.disagreed = true;
            }
            // Online calibration from frames where visual odometry is well supported.
            if (params_.odometry_calibration &&
                rep.visual_inliers >= 2 * static_cast<size_t>(vo_params_.min_inliers))
                cal_.add(odo_raw->first, vis->delta);
        }
        else if (vis)
        {
            step.motions.push_back(increment(vis->delta, vis->cov));
            rep.source = core::MotionSource::Visual;
        }
        else if (odo)
        {
            step.motions.push_back(increment(odo_cal->first, odo_cal->second));
            rep.source = core::MotionSource::Odometry;
        }
        else
            rep.why_none = vis_why + (odo_why.empty() ? "" : "; " + odo_why);
    }

    // Planar check: chain the 6-DoF robot motion (visual where available, else the planar
    // increment used) and report roll, pitch and height since the first frame.
    if (rep.visual_tried)
    {
        Eigen::Isometry3d inc = Eigen::Isometry3d::Identity();
        if (vis)
            inc = vis->T_robot;
        else if (!step.motions.empty() &&
                 step.motions.front().kind == core::Motion::Kind::PoseIncrement)
        {
            const auto& d = step.motions.front().delta;
            inc.linear() = Eigen::AngleAxisd(d.z(), Eigen::Vector3d::UnitZ()).toRotationMatrix();
            inc.translation() = Eigen::Vector3d(d.x(), d.y(), 0);
        }
        chain_ = chain_ * inc;
        const Eigen::Matrix3d R = chain_.linear();
        rep.has_chain = true;
        rep.chain_roll_rad = std::atan2(R(2, 1), R(2, 2));
        rep.chain_pitch_rad = std::asin(std::clamp(-R(2, 0), -1.0, 1.0));
        rep.chain_z_m = chain_.translation().z();
    }
    rep.odometry_scale_xy = cal_.scale_xy;
    rep.odometry_scale_phi = cal_.scale_phi;
    rep.odometry_phi_per_m = cal_.phi_per_m;
}

double RgbdFrontend::fractionRead()
{
    return fraction_read_;
}

core::StageSeconds RgbdFrontend::stageSeconds() const
{
    return {{"ingest", ingest_s_},
            {"features", features_s_},
            {"depth", depth_s_},
            {"visual_odometry", vo_s_}};
}

bool rgbdFrontendRegistered()
{
    return core::frontendRegistry().has("rgbd");
}

namespace
{
const core::Registrar<core::Frontend> kRegister(core::frontendRegistry(), "rgbd",
                                                [] { return std::make_unique<RgbdFrontend>(); });
}

}  // namespace dekf::frontend
