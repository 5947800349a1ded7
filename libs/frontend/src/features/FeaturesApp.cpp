/// \file FeaturesApp.cpp
/// dekf-features: detector evaluation on Oxford-layout homography sequences.

#include "dekf/frontend/features/FeaturesApp.h"

#include "dekf/frontend/features/Depth.h"
#include "dekf/frontend/features/Detectors.h"

#include <dekf/core/CommandLine.h>
#include <dekf/core/Config.h>
#include <dekf/core/Json.h>
#include <dekf/core/Progress.h>

#include <opencv2/imgcodecs.hpp>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <iomanip>
#include <map>
#include <ostream>
#include <sstream>
#include <stdexcept>

namespace fs = std::filesystem;

namespace dekf::frontend
{
namespace
{
/// Reference of issue 3: OpenCV contrib SURF 4.6, mean over img2..img6 (percent).
struct Reference
{
    const char* sequence;
    double repeatability, matching_score;
};
constexpr Reference kSurfReference[] = {
    {"graf", 30, 12}, {"boat", 64, 35}, {"bikes", 86, 66}, {"leuven", 69, 41}};

/// `dir/imgN.<ext>` for the first image extension found, or "".
std::string findImage(const fs::path& dir, int n)
{
    for (const char* ext : {".png", ".ppm", ".pgm", ".jpg", ".jpeg", ".bmp", ".tif"})
    {
        const fs::path p = dir / ("img" + std::to_string(n) + ext);
        if (fs::is_regular_file(p)) return p.string();
    }
    return "";
}

bool isSequence(const fs::path& dir)
{
    return !findImage(dir, 1).empty() && fs::is_regular_file(dir / "H1to2p");
}

HomographySequence loadSequence(const fs::path& dir)
{
    HomographySequence s;
    s.folder = dir.string();
    s.name = dir.filename().string();
    if (s.name.empty()) s.name = dir.parent_path().filename().string();
    s.images.push_back(findImage(dir, 1));
    for (int n = 2;; ++n)
    {
        const std::string img = findImage(dir, n);
        const fs::path h = dir / ("H1to" + std::to_string(n) + "p");
        if (img.empty() && !fs::exists(h)) break;
        if (img.empty())
            throw std::runtime_error(h.string() + " exists but img" + std::to_string(n) +
                                     ".* is missing in " + s.folder);
        if (!fs::exists(h)) throw std::runtime_error(img + " has no homography " + h.string());
        s.images.push_back(img);
        s.H.push_back(readHomography(h.string()));
    }
    return s;
}

cv::Mat loadImage(const std::string& path)
{
    cv::Mat img = cv::imread(path, cv::IMREAD_GRAYSCALE);
    if (img.empty()) throw std::runtime_error(path + ": cannot read the image");
    return img;
}

std::vector<std::string> splitList(const std::string& s)
{
    std::vector<std::string> out;
    std::string cur;
    for (char c : s + ",")
    {
        if (c == ',' || c == ' ')
        {
            if (!cur.empty()) out.push_back(cur);
            cur.clear();
        }
        else
            cur += c;
    }
    return out;
}

std::string pct(double f)
{
    std::ostringstream o;
    o << std::fixed << std::setprecision(1) << 100.0 * f;
    return o.str();
}
}  // namespace

std::vector<HomographySequence> findSequences(const std::string& dir)
{
    const fs::path root(dir);
    if (!fs::is_directory(root)) throw std::runtime_error("--dataset " + dir + ": not a folder");
    std::vector<HomographySequence> seqs;
    if (isSequence(root))
    {
        seqs.push_back(loadSequence(root));
        return seqs;
    }
    std::vector<fs::path> subs;
    for (const auto& e : fs::directory_iterator(root))
        if (e.is_directory() && isSequence(e.path())) subs.push_back(e.path());
    std::sort(subs.begin(), subs.end());
    for (const auto& p : subs) seqs.push_back(loadSequence(p));
    if (seqs.empty())
        throw std::runtime_error("--dataset " + dir +
                                 ": no sequence (a folder with img1.* and H1to2p) in it");
    return seqs;
}

bool FeaturesApp::parse(int argc, const char* const* argv, std::ostream& out)
{
    core::CommandLine cl(
        "dekf-features",
        "Evaluates feature detectors on homography sequences (Oxford layout: imgN.*, H1toNp):\n"
        "repeatability, matching score, precision, keypoints and time per image.");
    cl.addOption("dataset", "DIR", "one sequence folder, or a folder of sequence folders", true);
    cl.addOption("detectors", "LIST",
                 "comma-separated detector names (default surf,sift,akaze,orb)");
    cl.addOption("out", "DIR", "write DIR/features.csv and DIR/features.md");
    cl.addOption("config", "FILE", "INI file with the detector sections and [evaluation]");
    cl.addOption("set", "SECTION.KEY=VALUE", "override one configuration value", false, true);
    if (!cl.parse(argc, argv))
    {
        out << cl.usage();
        return false;
    }
    dataset_ = cl.get("dataset");
    detectors_ = splitList(cl.get("detectors", "surf,sift,akaze,orb"));
    if (detectors_.empty()) throw core::CommandLineError("--detectors: empty list");
    out_dir_ = cl.get("out");
    config_path_ = cl.get("config");
    overrides_ = cl.getAll("set");
    return true;
}

void FeaturesApp::run(std::ostream& out)
{
    rows_.clear();
    const core::Config cfg = config_path_.empty()
                                 ? core::Config::fromText("", "<defaults>", overrides_)
                                 : core::Config::fromFile(config_path_, overrides_);
    HomographyEvalParams ep;
    DEKF_LOAD(cfg, "evaluation", ep, max_overlap_error);
    DEKF_LOAD(cfg, "evaluation", ep, normalised_radius_px);
    core::checkRange(cfg, "evaluation", "max_overlap_error", ep.max_overlap_error, 0.01, 0.99);
    core::checkPositive(cfg, "evaluation", "normalised_radius_px", ep.normalised_radius_px);

    std::vector<std::unique_ptr<FeatureDetector>> dets;
    for (const auto& name : detectors_) dets.push_back(createDetector(name, cfg));
    validateDetectorSections(cfg);
    // Sections of the frontend INI that this tool does not use are still checked.
    if (cfg.hasSection("features")) (void)createDetectorFromConfig(cfg, "features");
    if (cfg.hasSection("depth")) (void)DepthParams::load(cfg, "depth");
    if (cfg.hasSection("selection")) (void)SelectionParams::load(cfg, "selection");
    cfg.checkAllUsed();
    effective_config_ = cfg.effective();

    const auto seqs = findSequences(dataset_);
    if (!out_dir_.empty())
    {
        std::error_code ec;
        fs::create_directories(out_dir_, ec);
        if (ec || !fs::is_directory(out_dir_))
            throw std::runtime_error("--out " + out_dir_ + ": cannot create the folder");
    }
    out << "# dekf-features on " << dataset_ << " (" << seqs.size() << " sequences)\n"
        << "# configuration in effect:\n"
        << effective_config_;

    size_t total = 0, done = 0;
    for (const auto& s : seqs) total += dets.size() * s.images.size();
    core::Progress progress("dekf-features", total, "images");
    out << std::left << std::setw(8) << "detector" << std::setw(10) << "sequence" << std::right
        << std::setw(6) << "image" << std::setw(10) << "repeat%" << std::setw(10) << "match%"
        << std::setw(10) << "prec%" << std::setw(8) << "kp" << std::setw(9) << "ms"
        << "\n";
    for (const auto& seq : seqs)
    {
        std::vector<cv::Mat> images;
        for (const auto& p : seq.images) images.push_back(loadImage(p));
        for (const auto& det : dets)
        {
            std::vector<cv::KeyPoint> kp1;
            cv::Mat d1;
            det->detectAndCompute(images[0], kp1, d1);
            progress.update(++done);
            for (size_t k = 1; k < images.size(); ++k)
            {
                std::vector<cv::KeyPoint> kp;
                cv::Mat d;
                const auto t0 = std::chrono::steady_clock::now();
                det->detectAndCompute(images[k], kp, d);
                const auto t1 = std::chrono::steady_clock::now();
                FeaturesRow row;
                row.detector = det->name();
                row.sequence = seq.name;
                row.image = static_cast<int>(k) + 1;
                row.keypoints = static_cast<int>(kp.size());
                row.ms = std::chrono::duration<double, std::milli>(t1 - t0).count();
                row.scores = evaluateHomography(kp1, d1, images[0].size(), kp, d, images[k].size(),
                                                seq.H[k - 1], det->defaultNorm(), ep);
                rows_.push_back(row);
                out << std::left << std::setw(8) << row.detector << std::setw(10) << row.sequence
                    << std::right << std::setw(6) << row.image << std::setw(10)
                    << pct(row.scores.repeatability) << std::setw(10)
                    << pct(row.scores.matching_score) << std::setw(10) << pct(row.scores.precision)
                    << std::setw(8) << row.keypoints << std::setw(9) << std::fixed
                    << std::setprecision(1) << row.ms << "\n";
                progress.update(++done);
            }
        }
        // Files are rewritten after every sequence, so what was written stays valid.
        if (!out_dir_.empty())
        {
            core::writeFileAtomic((fs::path(out_dir_) / "features.csv").string(), csv());
            core::writeFileAtomic((fs::path(out_dir_) / "features.md").string(), markdown());
        }
    }
    progress.finish();
    out << "\n" << markdown();
}

std::string FeaturesApp::csv() const
{
    std::ostringstream o;
    o << "detector,sequence,image,repeatability,matching_score,precision,keypoints,ms\n";
    o << std::setprecision(6);
    for (const auto& r : rows_)
        o << r.detector << "," << r.sequence << "," << r.image << "," << r.scores.repeatability
          << "," << r.scores.matching_score << "," << r.scores.precision << "," << r.keypoints
          << "," << r.ms << "\n";
    return o.str();
}

std::string FeaturesApp::markdown() const
{
    // Means over the images of each (sequence, detector), in first-seen order.
    struct Acc
    {
        double rep = 0, ms_ = 0, prec = 0, kp = 0, ms = 0;
        int n = 0;
    };
    std::vector<std::string> seq_order, det_order;
    std::map<std::pair<std::string, std::string>, Acc> acc;
    for (const auto& r : rows_)
    {
        if (std::find(seq_order.begin(), seq_order.end(), r.sequence) == seq_order.end())
            seq_order.push_back(r.sequence);
        if (std::find(det_order.begin(), det_order.end(), r.detector) == det_order.end())
            det_order.push_back(r.detector);
        Acc& a = acc[{r.sequence, r.detector}];
        a.rep += r.scores.repeatability;
        a.ms_ += r.scores.matching_score;
        a.prec += r.scores.precision;
        a.kp += r.keypoints;
        a.ms += r.ms;
        ++a.n;
    }
    std::ostringstream o;
    o << "# dekf-features results\n\n"
      << "Mean over img2..imgN against img1. Repeatability: one-to-one region correspondences "
         "with overlap error < 40 % (regions normalised to 30 px radius) / min keypoints in the "
         "common region. Matching score: correct one-to-one nearest-neighbour descriptor matches "
         "/ the same minimum. Precision: correct / all mutual nearest-neighbour matches.\n\n"
      << "| sequence | detector | repeatability % | matching score % | precision % | keypoints "
         "| ms/image | reference rep. % | reference m.s. % |\n"
      << "|---|---|---|---|---|---|---|---|---|\n";
    for (const auto& s : seq_order)
        for (const auto& d : det_order)
        {
            const auto it = acc.find({s, d});
            if (it == acc.end() || it->second.n == 0) continue;
            const Acc& a = it->second;
            const double n = a.n;
            std::string ref_rep = "", ref_ms = "";
            if (d == "surf")
                for (const auto& ref : kSurfReference)
                    if (s == ref.sequence)
                    {
                        ref_rep = std::to_string(static_cast<int>(ref.repeatability));
                        ref_ms = std::to_string(static_cast<int>(ref.matching_score));
                    }
            std::ostringstream kp, ms;
            kp << std::fixed << std::setprecision(0) << a.kp / n;
            ms << std::fixed << std::setprecision(1) << a.ms / n;
            o << "| " << s << " | " << d << " | " << pct(a.rep / n) << " | " << pct(a.ms_ / n)
              << " | " << pct(a.prec / n) << " | " << kp.str() << " | " << ms.str() << " | "
              << ref_rep << " | " << ref_ms << " |\n";
        }
    o << "\nReference columns: OpenCV contrib SURF 4.6 as given in issue 3 (not re-measured here: "
         "contrib is not available on this machine). ms/image is wall-clock time of detect + "
         "describe on the machine as loaded.\n";
    return o.str();
}

}  // namespace dekf::frontend
