#include <dekf/app/ImportApp.h>
#include <dekf/app/SlamApp.h>
#include <dekf/core/CommandLine.h>
#include <dekf/core/GroundTruth.h>
#include <dekf/core/Json.h>
#include <dekf/core/Trajectory.h>
#include <mrpt/core/format.h>
#include <mrpt/img/CImage.h>
#include <mrpt/io/CFileGZOutputStream.h>
#include <mrpt/obs/CObservation3DRangeScan.h>
#include <mrpt/serialization/CArchive.h>
#include <mrpt/system/filesystem.h>

#include <opencv2/imgcodecs.hpp>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <sstream>
#include <stdexcept>

namespace fs = std::filesystem;

namespace dekf::app
{
namespace
{
std::string where(const std::string& list, const TumListEntry& e)
{
    return list + ":" + std::to_string(e.line);
}

TumCamera resolveCamera(const TumImportOptions& o)
{
    if (!o.camera.empty() && !o.intrinsics.empty())
        throw core::CommandLineError("give either --camera or --intrinsics, not both");
    if (!o.intrinsics.empty())
    {
        if (o.intrinsics.size() != 4 && o.intrinsics.size() != 9)
            throw core::CommandLineError(
                "option --intrinsics needs 4 values fx,fy,cx,cy or 9 "
                "fx,fy,cx,cy,k1,k2,p1,p2,k3; got " +
                std::to_string(o.intrinsics.size()));
        TumCamera c;
        c.name = "intrinsics";
        c.fx = o.intrinsics[0];
        c.fy = o.intrinsics[1];
        c.cx = o.intrinsics[2];
        c.cy = o.intrinsics[3];
        for (size_t i = 4; i < o.intrinsics.size(); ++i) c.dist[i - 4] = o.intrinsics[i];
        if (!(c.fx > 0) || !(c.fy > 0))
            throw core::CommandLineError("option --intrinsics: fx and fy must be > 0");
        for (double v : o.intrinsics)
            if (!std::isfinite(v))
                throw core::CommandLineError("option --intrinsics: values must be finite");
        return c;
    }
    std::string name = o.camera;
    if (name.empty())
    {
        const auto g = guessTumCamera(fs::absolute(o.dir).string());
        if (!g)
            throw core::CommandLineError(
                "cannot tell the camera from the folder name '" + o.dir +
                "' (no freiburg1/2/3 or fr1/2/3 in it): give --camera fr1|fr2|fr3 or --intrinsics "
                "fx,fy,cx,cy[,k1,k2,p1,p2,k3]");
        name = *g;
    }
    const auto c = tumCamera(name);
    if (!c)
        throw core::CommandLineError("option --camera = '" + name +
                                     "' is not one of fr1, fr2, fr3");
    return *c;
}

/// Colour (8-bit, 3 channels) and depth (16-bit, 1 channel) of one frame, checked.
cv::Mat readColour(const std::string& dir, const std::string& list, const TumListEntry& e)
{
    const std::string path = dir + "/" + e.file;
    cv::Mat img = cv::imread(path, cv::IMREAD_UNCHANGED);
    if (img.empty())
        throw std::runtime_error(where(list, e) + ": cannot read colour image '" + path + "'");
    if (img.depth() != CV_8U || (img.channels() != 3 && img.channels() != 1 && img.channels() != 4))
        throw std::runtime_error(where(list, e) + ": colour image '" + path +
                                 "' is not an 8-bit grey, colour or colour+alpha image");
    return img;
}

cv::Mat readDepth(const std::string& dir, const std::string& list, const TumListEntry& e)
{
    const std::string path = dir + "/" + e.file;
    cv::Mat img = cv::imread(path, cv::IMREAD_UNCHANGED);
    if (img.empty())
        throw std::runtime_error(where(list, e) + ": cannot read depth image '" + path + "'");
    if (img.depth() != CV_16U || img.channels() != 1)
        throw std::runtime_error(
            where(list, e) + ": depth image '" + path + "' is " +
            (img.depth() == CV_8U ? std::string("8-bit")
                                  : "of OpenCV depth " + std::to_string(img.depth())) +
            " with " + std::to_string(img.channels()) +
            " channel(s); expected a 16-bit single-channel PNG (TUM: 5000 units per metre)");
    return img;
}

/// The observation of one frame: the 16-bit depth as the range image, the colour as an
/// external image `image_name`, camera `K` for both (registered depth).
mrpt::obs::CObservation3DRangeScan::Ptr makeScan(double t, const cv::Mat& d16, double depth_scale,
                                                 const std::string& image_name,
                                                 const mrpt::img::TCamera& K)
{
    auto obs = mrpt::obs::CObservation3DRangeScan::Create();
    obs->sensorLabel = "KINECT";
    obs->timestamp = mrpt::Clock::fromDouble(t);
    obs->hasPoints3D = false;
    obs->hasConfidenceImage = false;
    obs->hasRangeImage = true;
    obs->range_is_depth = true;
    obs->rangeUnits = static_cast<float>(1.0 / depth_scale);
    obs->rangeImage_setSize(d16.rows, d16.cols);
    for (int v = 0; v < d16.rows; ++v)
    {
        const uint16_t* row = d16.ptr<uint16_t>(v);
        for (int u = 0; u < d16.cols; ++u) obs->rangeImage(v, u) = row[u];
    }
    obs->hasIntensityImage = true;
    obs->intensityImageChannel = mrpt::obs::CObservation3DRangeScan::CH_VISIBLE;
    obs->intensityImage.setExternalStorage(image_name);
    obs->cameraParams = K;
    obs->cameraParamsIntensity = K;
    // Registered depth: the colour camera's optical frame (x right, y down, z forward) at the
    // depth frame's origin (MRPT: x forward, y left, z up).
    obs->relativePoseIntensityWRTDepth = mrpt::poses::CPose3D(0, 0, 0, -M_PI / 2, 0, -M_PI / 2);
    obs->sensorPose = mrpt::poses::CPose3D();
    obs->maxRange = static_cast<float>(65535.0 / depth_scale);
    return obs;
}

/// Removes `p` (file or folder) if present; throws naming it on failure.
void removeAll(const fs::path& p)
{
    std::error_code ec;
    fs::remove_all(p, ec);
    if (ec) throw std::runtime_error("cannot remove '" + p.string() + "': " + ec.message());
}
}  // namespace

TumImportResult importTum(const TumImportOptions& o)
{
    TumImportResult r;
    if (!fs::is_directory(o.dir))
        throw std::runtime_error(o.dir + ": not a folder (expected a TUM RGB-D dataset folder)");
    if (o.out_rawlog.empty()) throw core::CommandLineError("missing required option --out");
    if (!(o.depth_scale > 0) || !std::isfinite(o.depth_scale))
        throw core::CommandLineError("option --depth-scale must be > 0");
    if (!(o.max_dt_s >= 0) || !std::isfinite(o.max_dt_s))
        throw core::CommandLineError("option --max-dt must be >= 0");
    r.camera = resolveCamera(o);

    const std::string rgb_list = o.dir + "/rgb.txt";
    const std::string depth_list = o.dir + "/depth.txt";
    const auto rgb = readTumList(rgb_list);
    const auto depth = readTumList(depth_list);
    if (rgb.empty()) throw std::runtime_error(rgb_list + ": lists no image");
    if (depth.empty()) throw std::runtime_error(depth_list + ": lists no image");

    // Ground truth first: a malformed file fails before any image is written.
    const std::string gt_path = o.dir + "/groundtruth.txt";
    core::Trajectory gt;
    r.ground_truth = fs::exists(gt_path);
    if (r.ground_truth)
    {
        gt = core::readTum(gt_path);
        for (size_t i = 1; i < gt.size(); ++i)
            if (!(gt[i].t > gt[i - 1].t))
                throw std::runtime_error(gt_path + ": timestamps not increasing at pose " +
                                         std::to_string(i + 1) +
                                         " (t = " + mrpt::format("%.6f", gt[i].t) + ")");
    }

    // Association (associate.py: one-to-one, closest pairs first).
    std::vector<double> tr, td;
    for (const auto& e : rgb) tr.push_back(e.t);
    for (const auto& e : depth) td.push_back(e.t);
    auto pairs = core::associateOneToOne(tr, td, o.max_dt_s);
    std::vector<char> rgb_paired(rgb.size(), 0), depth_paired(depth.size(), 0);
    for (const auto& [i, j] : pairs) rgb_paired[i] = depth_paired[j] = 1;
    const std::string how = mrpt::format("within --max-dt %g s", o.max_dt_s);
    for (size_t i = 0; i < rgb.size(); ++i)
        if (!rgb_paired[i])
        {
            if (!o.skip_unpaired)
                throw std::runtime_error(where(rgb_list, rgb[i]) + ": colour frame t = " +
                                         mrpt::format("%.6f", rgb[i].t) + " has no depth frame " +
                                         how + " in depth.txt (--skip-unpaired skips such frames)");
            ++r.unpaired_rgb;
        }
    for (size_t j = 0; j < depth.size(); ++j)
        if (!depth_paired[j])
        {
            if (!o.skip_unpaired)
                throw std::runtime_error(where(depth_list, depth[j]) +
                                         ": depth frame t = " + mrpt::format("%.6f", depth[j].t) +
                                         " has no colour frame " + how +
                                         " in rgb.txt (--skip-unpaired skips such frames)");
            ++r.unpaired_depth;
        }
    std::stable_sort(pairs.begin(), pairs.end(),
                     [&](const auto& a, const auto& b) { return rgb[a.first].t < rgb[b.first].t; });

    // Outputs: images into <stem>_Images.tmp, rawlog into FILE.rawlog.tmp, then renames.
    const std::string stem = core::stripExtension(o.out_rawlog);
    const std::string out_dir = mrpt::system::extractFileDirectory(o.out_rawlog);
    if (!out_dir.empty() && out_dir != "./") ensureWritableDir(out_dir);
    r.images_dir = stem + "_Images";
    const std::string images_tmp = r.images_dir + ".tmp";
    const std::string rawlog_tmp = o.out_rawlog + ".tmp";
    removeAll(images_tmp);
    std::error_code ec;
    fs::create_directories(images_tmp, ec);
    if (!fs::is_directory(images_tmp))
        throw std::runtime_error("cannot create images folder '" + images_tmp + "'");

    mrpt::img::TCamera K;
    K.setIntrinsicParamsFromValues(r.camera.fx, r.camera.fy, r.camera.cx, r.camera.cy);
    for (size_t i = 0; i < 5; ++i) K.dist[i] = r.camera.dist[i];

    std::ostringstream tum;
    tum << "# timestamp tx ty tz qx qy qz qw\n"
        << "# colour camera optical frame (x right, y down, z forward) in the motion-capture "
           "frame, "
           "interpolated from groundtruth.txt at each frame of the rawlog\n";
    try
    {
        mrpt::io::CFileGZOutputStream gz;
        if (!gz.open(rawlog_tmp, 1))
            throw std::runtime_error("cannot write rawlog '" + rawlog_tmp + "'");
        auto arch = mrpt::serialization::archiveFrom(gz);
        int width = -1, height = -1;
        for (size_t k = 0; k < pairs.size(); ++k)
        {
            const TumListEntry& ce = rgb[pairs[k].first];
            const TumListEntry& de = depth[pairs[k].second];
            const cv::Mat colour = readColour(o.dir, rgb_list, ce);
            const cv::Mat d16 = readDepth(o.dir, depth_list, de);
            if (colour.size() != d16.size())
                throw std::runtime_error(
                    where(depth_list, de) + ": depth image is " + std::to_string(d16.cols) + "x" +
                    std::to_string(d16.rows) + " but its colour image (" + where(rgb_list, ce) +
                    ") is " + std::to_string(colour.cols) + "x" + std::to_string(colour.rows) +
                    " (a registered depth image has the colour image's size)");
            if (width < 0)
            {
                width = colour.cols;
                height = colour.rows;
            }
            else if (colour.cols != width || colour.rows != height)
                throw std::runtime_error(
                    where(rgb_list, ce) + ": image size " + std::to_string(colour.cols) + "x" +
                    std::to_string(colour.rows) + " differs from the first frame's " +
                    std::to_string(width) + "x" + std::to_string(height));

            // The colour PNG is copied as it is (lossless, no re-encoding).
            const std::string name =
                mrpt::format("%06zu_", k) + fs::path(ce.file).filename().string();
            fs::copy_file(o.dir + "/" + ce.file, images_tmp + "/" + name,
                          fs::copy_options::overwrite_existing, ec);
            if (ec)
                throw std::runtime_error(where(rgb_list, ce) + ": cannot copy '" + o.dir + "/" +
                                         ce.file + "' to '" + images_tmp + "': " + ec.message());

            K.ncols = static_cast<uint32_t>(colour.cols);
            K.nrows = static_cast<uint32_t>(colour.rows);
            const auto obs = makeScan(ce.t, d16, o.depth_scale, name, K);
            arch << *obs;

            if (r.ground_truth)
            {
                const double t = mrpt::Clock::toDouble(obs->timestamp);
                if (const auto p = core::interpolatePose(gt, t))
                {
                    tum << core::formatTumLine(*p) << "\n";
                    ++r.gt_poses;
                }
                else
                    ++r.gt_outside;
            }
            ++r.frames;
        }
        gz.close();
    }
    catch (...)
    {
        fs::remove(rawlog_tmp, ec);
        fs::remove_all(images_tmp, ec);
        throw;
    }
    if (r.frames == 0)
    {
        fs::remove(rawlog_tmp, ec);
        fs::remove_all(images_tmp, ec);
        throw std::runtime_error(o.dir + ": no colour frame has a depth frame " + how);
    }
    removeAll(r.images_dir);
    fs::rename(images_tmp, r.images_dir, ec);
    if (ec)
        throw std::runtime_error("cannot rename '" + images_tmp + "' to '" + r.images_dir +
                                 "': " + ec.message());
    fs::rename(rawlog_tmp, o.out_rawlog, ec);
    if (ec)
        throw std::runtime_error("cannot rename '" + rawlog_tmp + "' to '" + o.out_rawlog +
                                 "': " + ec.message());
    if (r.ground_truth)
    {
        r.gt_camera_tum = stem + ".gt_camera.tum";
        core::writeFileAtomic(r.gt_camera_tum, tum.str());
    }
    return r;
}

namespace
{
std::vector<double> parseNumbers(const std::string& option, const std::string& text)
{
    std::vector<double> out;
    std::stringstream ss(text);
    std::string item;
    while (std::getline(ss, item, ','))
    {
        char* end = nullptr;
        const double v = std::strtod(item.c_str(), &end);
        if (item.empty() || *end != '\0')
            throw core::CommandLineError("option --" + option + " = '" + text + "': '" + item +
                                         "' is not a number");
        out.push_back(v);
    }
    return out;
}

double parseNumber(const core::CommandLine& cl, const std::string& option, double def)
{
    if (!cl.has(option)) return def;
    const auto v = parseNumbers(option, cl.get(option));
    if (v.size() != 1)
        throw core::CommandLineError("option --" + option + " = '" + cl.get(option) +
                                     "' is not one number");
    return v[0];
}
}  // namespace

int ImportApp::main(int argc, const char* const* argv)
{
    try
    {
        core::CommandLine cl(
            "dekf-import tum DIR",
            "Converts a TUM RGB-D benchmark folder (rgb.txt, depth.txt, groundtruth.txt) into an "
            "MRPT rawlog of CObservation3DRangeScan, colour in <stem>_Images/, and the camera's "
            "ground truth <stem>.gt_camera.tum.");
        cl.addOption("out", "FILE.rawlog",
                     "rawlog to write (images and ground truth beside it; required)");
        cl.addOption("camera", "fr1|fr2|fr3",
                     "published intrinsics and distortion (default: from the folder name)");
        cl.addOption("intrinsics", "fx,fy,cx,cy[,k1,k2,p1,p2,k3]",
                     "intrinsics instead of --camera");
        cl.addOption("depth-scale", "UNITS", "depth PNG units per metre (default 5000)");
        cl.addOption("max-dt", "S", "colour/depth association tolerance in seconds (default 0.02)");
        cl.addFlag("skip-unpaired", "skip frames without a partner within --max-dt (counted)");
        cl.addFlag("quiet", "print nothing but errors");

        // `dekf-import tum DIR [options]`: the format and the folder come first.
        std::vector<const char*> rest{argv[0]};
        std::string format, dir;
        int i = 1;
        for (; i < argc && i <= 2 && std::string(argv[i]).rfind("--", 0) != 0; ++i)
            (format.empty() ? format : dir) = argv[i];
        for (; i < argc; ++i) rest.push_back(argv[i]);
        if (!cl.parse(static_cast<int>(rest.size()), rest.data())) return 0;
        if (format.empty())
            throw core::CommandLineError(
                "missing the format: dekf-import tum DIR --out FILE.rawlog\n" + cl.usage());
        if (format != "tum")
            throw core::CommandLineError("unknown format '" + format + "' (known: tum)");
        if (dir.empty())
            throw core::CommandLineError(
                "missing the dataset folder: dekf-import tum DIR --out "
                "FILE.rawlog\n" +
                cl.usage());
        if (!cl.has("out"))
            throw core::CommandLineError("missing required option --out\n" + cl.usage());
        TumImportOptions o;
        o.dir = dir;
        o.out_rawlog = cl.get("out");
        o.camera = cl.get("camera");
        if (cl.has("intrinsics")) o.intrinsics = parseNumbers("intrinsics", cl.get("intrinsics"));
        o.depth_scale = parseNumber(cl, "depth-scale", o.depth_scale);
        o.max_dt_s = parseNumber(cl, "max-dt", o.max_dt_s);
        o.skip_unpaired = cl.has("skip-unpaired");
        const TumImportResult r = importTum(o);
        if (!cl.has("quiet"))
        {
            std::printf(
                "dekf-import: wrote %s: %zu frames, camera %s (fx %.1f fy %.1f cx %.1f cy "
                "%.1f, distortion %g %g %g %g %g), colour in %s\n",
                o.out_rawlog.c_str(), r.frames, r.camera.name.c_str(), r.camera.fx, r.camera.fy,
                r.camera.cx, r.camera.cy, r.camera.dist[0], r.camera.dist[1], r.camera.dist[2],
                r.camera.dist[3], r.camera.dist[4], r.images_dir.c_str());
            if (o.skip_unpaired)
                std::printf(
                    "  skipped without a partner within %g s: %zu colour, %zu depth frames\n",
                    o.max_dt_s, r.unpaired_rgb, r.unpaired_depth);
            if (r.ground_truth)
                std::printf(
                    "  ground truth: %s, %zu poses; %zu frames outside groundtruth.txt's "
                    "time range left out\n",
                    r.gt_camera_tum.c_str(), r.gt_poses, r.gt_outside);
            else
                std::printf("  no groundtruth.txt: no %s.gt_camera.tum written\n",
                            core::stripExtension(o.out_rawlog).c_str());
        }
        return 0;
    }
    catch (const std::exception& e)
    {
        std::cerr << "dekf-import: error: " << errorText(e) << "\n";
        return 1;
    }
}
}  // namespace dekf::app
