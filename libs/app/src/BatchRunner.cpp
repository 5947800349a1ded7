#include <dekf/app/BatchRunner.h>
#include <dekf/core/GroundTruth.h>
#include <dekf/core/Interrupt.h>
#include <dekf/core/Json.h>
#include <dekf/core/Progress.h>
#include <glob.h>
#include <mrpt/system/filesystem.h>
#include "TableText.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <set>
#include <sstream>
#include <stdexcept>
#include <thread>

namespace dekf::app
{
namespace
{
bool isGlob(const std::string& s)
{
    return s.find_first_of("*?[") != std::string::npos;
}

std::vector<std::string> globSorted(const std::string& pattern)
{
    glob_t g{};
    const int rc = ::glob(pattern.c_str(), 0, nullptr, &g);
    std::vector<std::string> out;
    if (rc == 0)
        for (size_t i = 0; i < g.gl_pathc; ++i) out.emplace_back(g.gl_pathv[i]);
    globfree(&g);
    if (rc == GLOB_NOMATCH || (rc == 0 && out.empty()))
        throw std::runtime_error("--rawlog '" + pattern + "': no file matches the pattern");
    if (rc != 0) throw std::runtime_error("--rawlog '" + pattern + "': cannot expand the pattern");
    std::sort(out.begin(), out.end());
    return out;
}

std::string trim(const std::string& s)
{
    const auto a = s.find_first_not_of(" \t\r\n");
    if (a == std::string::npos) return "";
    const auto b = s.find_last_not_of(" \t\r\n");
    return s.substr(a, b - a + 1);
}

std::string fileStem(const std::string& path)
{
    std::string name = mrpt::system::extractFileName(path);  // without extension
    if (name.empty()) name = "run";
    return name;
}

std::string num(double v, int decimals = 4)
{
    return detail::fixedNumber(v, decimals, "");
}

using detail::csvQuote;
using detail::mdCell;
}  // namespace

std::vector<std::string> BatchRunner::expandRawlogs(const std::vector<std::string>& args,
                                                    const std::string& list_file)
{
    std::vector<std::string> out;
    for (const auto& a : args)
    {
        if (isGlob(a))
            for (auto& m : globSorted(a)) out.push_back(std::move(m));
        else
            out.push_back(a);
    }
    if (!list_file.empty())
    {
        std::ifstream f(list_file);
        if (!f) throw std::runtime_error("--rawlog-list: cannot read '" + list_file + "'");
        const std::filesystem::path base = std::filesystem::path(list_file).parent_path();
        std::string line;
        while (std::getline(f, line))
        {
            const std::string p = trim(line);
            if (p.empty() || p[0] == '#') continue;
            out.push_back(p[0] == '/' || base.empty() ? p : (base / p).string());
        }
    }
    return out;
}

std::vector<std::string> BatchRunner::outDirs(const std::vector<std::string>& rawlogs,
                                              const std::string& out_dir)
{
    std::set<std::string> used;
    std::vector<std::string> dirs;
    for (const auto& r : rawlogs)
    {
        const std::string stem = fileStem(r);
        std::string name = stem;
        for (int k = 2; used.count(name); ++k) name = stem + "_" + std::to_string(k);
        used.insert(name);
        dirs.push_back(out_dir + "/" + name);
    }
    return dirs;
}

std::vector<BatchRow> BatchRunner::run(const std::string& config_path,
                                       const std::vector<std::string>& rawlogs,
                                       const std::string& out_dir,
                                       const std::vector<std::string>& overrides, int jobs,
                                       bool quiet, bool strict)
{
    // Problems common to every run fail once, before any run starts.
    SlamApp::checkConfig(config_path, overrides);
    ensureWritableDir(out_dir);

    const auto dirs = outDirs(rawlogs, out_dir);
    const size_t n = rawlogs.size();
    std::vector<BatchRow> rows(n);
    std::vector<std::unique_ptr<RunMonitor>> monitors;
    for (size_t i = 0; i < n; ++i)
    {
        rows[i].rawlog = rawlogs[i];
        rows[i].out_dir = dirs[i];
        monitors.push_back(std::make_unique<RunMonitor>());
    }
    std::vector<std::atomic<int>> state(n);  // 0 waiting, 1 running, 2 done
    for (auto& s : state) s = 0;
    std::atomic<size_t> next{0};
    auto worker = [&]()
    {
        for (size_t i = next++; i < n; i = next++)
        {
            if (core::interruptRequested())
            {
                rows[i].error = std::string("not run: ") + core::interruptSignalName();
                state[i] = 2;
                continue;
            }
            state[i] = 1;
            rows[i].started = true;
            const auto t0 = std::chrono::steady_clock::now();
            try
            {
                rows[i].figures = SlamApp().run(config_path, rawlogs[i], dirs[i], overrides, true,
                                                monitors[i].get(), false, strict);
                rows[i].ok = true;
                rows[i].error = rows[i].figures.input_error;  // partial input: what was lost
            }
            catch (const std::exception& e)
            {
                rows[i].ok = false;
                rows[i].error = errorText(e);
                std::replace(rows[i].error.begin(), rows[i].error.end(), '\n', ' ');
            }
            rows[i].wall_s =
                std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
            state[i] = 2;
        }
    };
    size_t nthreads = std::min(n, static_cast<size_t>(std::max(1, jobs)));
    // MRPT resolves external images through one process-wide folder
    // (CImage::setImagesPathBase): rawlogs with a <stem>_Images folder run one at a time.
    for (const auto& r : rawlogs)
        if (nthreads > 1 && std::filesystem::is_directory(core::stripExtension(r) + "_Images"))
        {
            if (!quiet)
                std::printf("dekf-slam: %s has external images (%s_Images): runs one at a time\n",
                            r.c_str(), core::stripExtension(r).c_str());
            nthreads = 1;
        }
    std::vector<std::thread> threads;
    for (size_t k = 0; k < nthreads; ++k) threads.emplace_back(worker);

    // One progress line over all runs (quiet without a terminal or under CI).
    core::Progress progress("dekf-slam batch (" + std::to_string(n) + " rawlogs)", 0, "frames");
    while (true)
    {
        size_t frames = 0, done = 0;
        double fraction = 0;
        for (size_t i = 0; i < n; ++i)
        {
            frames += monitors[i]->frames;
            if (state[i] == 2)
            {
                ++done;
                fraction += 1.0;
            }
            else if (state[i] == 1)
                fraction += std::clamp(monitors[i]->fraction.load(), 0.0, 1.0);
        }
        if (done == n) break;
        progress.update(frames, fraction / static_cast<double>(n));
        std::this_thread::sleep_for(std::chrono::milliseconds(200));
    }
    for (auto& t : threads) t.join();
    progress.finish();

    writeSummary(rows, out_dir);
    if (!quiet)
    {
        size_t ok = 0, partial = 0;
        for (const auto& r : rows)
        {
            ok += r.ok && r.figures.input_complete ? 1 : 0;
            partial += r.ok && !r.figures.input_complete ? 1 : 0;
        }
        std::printf(
            "dekf-slam: batch of %zu rawlogs (%zu jobs): %zu ok, %zu partial input, %zu failed; "
            "table in %s/batch_summary.csv and .md\n",
            n, nthreads, ok, partial, n - ok - partial, out_dir.c_str());
    }
    return rows;
}

void BatchRunner::writeSummary(const std::vector<BatchRow>& rows, const std::string& out_dir)
{
    std::ostringstream csv, md;
    csv << "rawlog,out_dir,status,frames,fps,policy,ate_rmse_m,landmark_error_mean_m,"
           "map_contamination,ingoing_precision,ingoing_recall,outgoing_precision,"
           "outgoing_recall,wall_s,error\n";
    md << "# dekf-slam batch summary\n\n"
       << "| rawlog | status | frames | fps | policy | ATE RMSE [m] | landmark error [m] | "
          "map contamination | ingoing P / R | outgoing P / R |\n"
       << "|---|---|---:|---:|---|---:|---:|---:|---|---|\n";
    for (const auto& r : rows)
    {
        const auto& f = r.figures;
        const std::string status = !r.started         ? "not_run"
                                   : !r.ok            ? "error"
                                   : f.input_complete ? "ok"
                                                      : "partial";
        csv << csvQuote(r.rawlog) << "," << csvQuote(r.out_dir) << "," << status << ","
            << (r.ok ? std::to_string(f.frames) : "") << "," << (r.ok ? num(f.fps, 2) : "") << ","
            << csvQuote(f.policy) << "," << num(f.ate_rmse_m) << "," << num(f.landmark_error_mean_m)
            << "," << num(f.map_contamination, 5) << "," << num(f.ingoing_precision, 3) << ","
            << num(f.ingoing_recall, 3) << "," << num(f.outgoing_precision, 3) << ","
            << num(f.outgoing_recall, 3) << "," << num(r.wall_s, 2) << "," << csvQuote(r.error)
            << "\n";
        auto dash = [](const std::string& s) { return s.empty() ? std::string("-") : s; };
        md << "| " << mdCell(r.rawlog) << " | "
           << (status == "ok" ? status : status + ": " + mdCell(r.error)) << " | "
           << (r.ok ? std::to_string(f.frames) : "-") << " | " << dash(r.ok ? num(f.fps, 1) : "")
           << " | " << dash(f.policy) << " | " << dash(num(f.ate_rmse_m)) << " | "
           << dash(num(f.landmark_error_mean_m)) << " | " << dash(num(f.map_contamination, 5))
           << " | " << dash(num(f.ingoing_precision, 2)) << " / " << dash(num(f.ingoing_recall, 2))
           << " | " << dash(num(f.outgoing_precision, 2)) << " / "
           << dash(num(f.outgoing_recall, 2)) << " |\n";
    }
    core::writeFileAtomic(out_dir + "/batch_summary.csv", csv.str());
    core::writeFileAtomic(out_dir + "/batch_summary.md", md.str());
}

}  // namespace dekf::app
