/// Issue 11: the visual odometry candidates measured on the same frames.
///   vo_candidates RAWLOG [--frames N] [--ours-only 1] [--config FILE.ini] [--set
///   section.key=value]...
/// RAWLOG is an RGB-D rawlog with `<stem>.gt_camera.tum` beside it (dekf-simulate's, or
/// dekf-import tum's). The RGB-D frontend reads it with config/rgbd.ini and `motion = visual`
/// (our SURF matches with depth, RANSAC and refinement); the same frames' grey and depth images
/// go to OpenCV contrib's rgbd odometry (RgbdOdometry, ICPOdometry, RgbdICPOdometry,
/// FastICPOdometry) with their defaults and the frontend's depth limits. Per candidate: frames
/// estimated, frame-to-frame translation and rotation error against the ground truth (RMSE),
/// drift of the chained estimate (final position error per metre of ground-truth path), and
/// time per frame. Prints a Markdown table (docs/frontend_rgbd.md "Motion").
#include <dekf/core/Config.h>
#include <dekf/core/Trajectory.h>
#include <dekf/frontend/rgbd/RgbdFrontend.h>

#include <opencv2/imgproc.hpp>
#include <opencv2/rgbd.hpp>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <memory>
#include <string>
#include <vector>

using namespace dekf;
using Clock = std::chrono::steady_clock;

namespace
{

struct Tally
{
    std::string name;
    size_t frames = 0, ok = 0;
    double sq_t = 0, sq_r = 0, seconds = 0;
    Eigen::Isometry3d chain = Eigen::Isometry3d::Identity();

    void add(bool good, const Eigen::Isometry3d& est, const Eigen::Isometry3d& gt, double s)
    {
        ++frames;
        seconds += s;
        // A failed frame contributes no motion to the chain (what a filter without another
        // source would do), and is not counted in the error.
        chain = chain * (good ? est : Eigen::Isometry3d::Identity());
        if (!good) return;
        ++ok;
        const Eigen::Isometry3d E = gt.inverse() * est;
        sq_t += E.translation().squaredNorm();
        const double a = Eigen::AngleAxisd(E.linear()).angle();
        sq_r += a * a;
    }
};
}  // namespace

int main(int argc, char** argv)
{
    if (argc < 2)
    {
        std::fprintf(stderr,
                     "usage: vo_candidates RAWLOG [--frames N] [--ours-only 1] [--config FILE.ini] "
                     "[--set section.key=value]...\n");
        return 2;
    }
    const std::string rawlog = argv[1];
    std::string config = std::string(DEKF_SOURCE_DIR) + "/config/rgbd.ini";
    size_t max_frames = 0;
    bool ours_only = false;
    std::vector<std::string> sets = {"frontend.motion=visual"};
    for (int i = 2; i + 1 < argc; i += 2)
    {
        const std::string a = argv[i];
        if (a == "--frames")
            max_frames = std::stoul(argv[i + 1]);
        else if (a == "--ours-only")
            ours_only = std::string(argv[i + 1]) != "0";
        else if (a == "--config")
            config = argv[i + 1];
        else if (a == "--set")
            sets.push_back(argv[i + 1]);
        else
        {
            std::fprintf(stderr, "vo_candidates: unknown option '%s'\n", a.c_str());
            return 2;
        }
    }
    try
    {
        const std::string stem = rawlog.substr(0, rawlog.rfind('.'));
        const core::Trajectory gt = core::readTum(stem + ".gt_camera.tum");
        const auto cfg = core::Config::fromFile(config, sets);
        frontend::RgbdFrontend fe;
        fe.configure(cfg, "frontend");
        const double min_d = cfg.getDouble("depth", "min_depth_m", 0.5);
        const double max_d = cfg.getDouble("depth", "max_depth_m", 3.5);
        fe.open(rawlog);

        std::vector<Tally> t(ours_only ? 1 : 5);
        t[0].name = "SURF matches + RANSAC + refinement (ours)";
        if (!ours_only)
        {
            t[1].name = "cv::rgbd::RgbdOdometry";
            t[2].name = "cv::rgbd::ICPOdometry";
            t[3].name = "cv::rgbd::RgbdICPOdometry";
            t[4].name = "cv::rgbd::FastICPOdometry";
        }
        std::vector<cv::Ptr<cv::rgbd::Odometry>> cvo(t.size());
        cv::Mat prev_grey, prev_depth;
        Eigen::Isometry3d prev_gt = Eigen::Isometry3d::Identity();
        double path_m = 0;
        double vo_s_prev = 0;
        core::Step s;
        size_t k = 0;
        size_t gt_i = 0;
        while (fe.next(s))
        {
            if (max_frames && k >= max_frames) break;
            // Ground truth at this frame's time (exact stamps for the simulator and the importer).
            const double ts = core::toSeconds(s.stamp);
            while (gt_i + 1 < gt.size() && gt[gt_i].t < ts - 1e-4) ++gt_i;
            if (std::abs(gt[gt_i].t - ts) > 1e-3)
                throw std::runtime_error("no ground truth at frame time " + std::to_string(ts));
            const Eigen::Isometry3d cur_gt = core::isometryOf(gt[gt_i]);
            const auto& f = *s.rgbd;
            cv::Mat bgr(f.height, f.width, CV_8UC3, const_cast<uint8_t*>(f.bgr.data()));
            cv::Mat grey;
            cv::cvtColor(bgr, grey, cv::COLOR_BGR2GRAY);
            cv::Mat depth(f.height, f.width, CV_32F, const_cast<float*>(f.depth_m.data()));
            depth = depth.clone();
            const double vo_s = fe.stageSeconds().at("visual_odometry");
            if (k == 0)
            {
                if (!ours_only)
                {
                    cv::Mat K = (cv::Mat_<double>(3, 3) << f.fx, 0, f.cx, 0, f.fy, f.cy, 0, 0, 1);
                    cvo[1] = cv::rgbd::RgbdOdometry::create(K, float(min_d), float(max_d));
                    cvo[2] = cv::rgbd::ICPOdometry::create(K, float(min_d), float(max_d));
                    cvo[3] = cv::rgbd::RgbdICPOdometry::create(K, float(min_d), float(max_d));
                    cvo[4] = cv::rgbd::FastICPOdometry::create(K);
                }
            }
            else
            {
                const Eigen::Isometry3d rel_gt = prev_gt.inverse() * cur_gt;
                path_m += rel_gt.translation().norm();
                Eigen::Isometry3d ours = Eigen::Isometry3d::Identity();
                ours.matrix() = s.motion.visual_T_prev_cur;
                t[0].add(s.motion.visual_ok, ours, rel_gt, vo_s - vo_s_prev);
                for (size_t c = 1; c < cvo.size(); ++c)
                {
                    cv::Mat Rt;
                    const auto a = Clock::now();
                    bool good = false;
                    try
                    {
                        good = cvo[c]->compute(prev_grey, prev_depth, cv::Mat(), grey, depth,
                                               cv::Mat(), Rt);
                    }
                    catch (const cv::Exception&)
                    {
                        good = false;
                    }
                    const double sec = std::chrono::duration<double>(Clock::now() - a).count();
                    Eigen::Isometry3d est = Eigen::Isometry3d::Identity();
                    if (good)
                    {
                        Eigen::Matrix4d M;
                        for (int r = 0; r < 4; ++r)
                            for (int q = 0; q < 4; ++q) M(r, q) = Rt.at<double>(r, q);
                        // Rt maps points of the source (previous) frame into the destination
                        // (current) one: it is T_cur_prev.
                        est.matrix() = M;
                        est = est.inverse();
                        good = est.matrix().allFinite();
                    }
                    t[c].add(good, est, rel_gt, sec);
                }
            }
            vo_s_prev = vo_s;
            prev_grey = grey;
            prev_depth = depth;
            prev_gt = cur_gt;
            ++k;
        }
        const Eigen::Isometry3d first_gt = core::isometryOf(gt.front());
        const Eigen::Isometry3d total_gt = first_gt.inverse() * prev_gt;
        std::printf("%s: %zu frames, %.2f m of camera path\n\n", rawlog.c_str(), k, path_m);
        std::printf(
            "| candidate | frames estimated | translation error RMSE [mm/frame] | rotation error "
            "RMSE [deg/frame] | drift [%% of path] | time [ms/frame] "
            "|\n|---|---|---|---|---|---|\n");
        for (const auto& c : t)
        {
            const double drift =
                100.0 * (c.chain.translation() - total_gt.translation()).norm() / path_m;
            std::printf("| %s | %zu of %zu | %.2f | %.3f | %.2f | %.1f |\n", c.name.c_str(), c.ok,
                        c.frames, c.ok ? 1e3 * std::sqrt(c.sq_t / c.ok) : NAN,
                        c.ok ? std::sqrt(c.sq_r / c.ok) * 180 / M_PI : NAN, drift,
                        c.frames ? 1e3 * c.seconds / c.frames : 0.0);
        }
        std::printf(
            "\n(ours: time of the visual odometry step only; its SURF features are the "
            "pipeline's own)\n");
    }
    catch (const std::exception& e)
    {
        std::fprintf(stderr, "vo_candidates: error: %s\n", e.what());
        return 1;
    }
    return 0;
}
