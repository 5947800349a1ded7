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
                                       bool quiet, bool strict, bool resume)
{
    // Problems common to every run fail once, before any run starts.
    const auto keys = keysOf(config_path, rawlogs, overrides, strict);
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
            if (resume && loadDone(dirs[i], keys[i], rows[i], true))
            {
                state[i] = 2;
                continue;
            }
            state[i] = 1;
            runRow(rows[i], config_path, overrides, keys[i], strict, monitors[i].get());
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
        size_t ok = 0, partial = 0, resumed = 0;
        for (const auto& r : rows)
        {
            resumed += r.resumed ? 1 : 0;
            ok += statusOf(r) == "ok" ? 1 : 0;
            partial += statusOf(r) == "partial" ? 1 : 0;
        }
        std::printf(
            "dekf-slam: batch of %zu rawlogs (%zu jobs): %zu ok, %zu partial input, %zu failed "
            "or not run (%zu resumed: done before); table in %s/batch_summary.csv and .md\n",
            n, nthreads, ok, partial, n - ok - partial, resumed, out_dir.c_str());
    }
    return rows;
}

std::vector<std::string> BatchRunner::keysOf(const std::string& config_path,
                                             const std::vector<std::string>& rawlogs,
                                             const std::vector<std::string>& overrides, bool strict)
{
    const std::string effective = SlamApp::effectiveConfig(config_path, overrides);
    std::vector<std::string> keys;
    for (const auto& r : rawlogs) keys.push_back(runKey(effective + (strict ? "strict\n" : ""), r));
    return keys;
}

void BatchRunner::runRow(BatchRow& row, const std::string& config_path,
                         const std::vector<std::string>& overrides, const std::string& key,
                         bool strict, RunMonitor* monitor)
{
    // An old mark would describe outputs this run is about to replace.
    std::error_code ec;
    std::filesystem::remove(row.out_dir + "/" + kRowFile, ec);
    row.started = true;
    const auto t0 = std::chrono::steady_clock::now();
    try
    {
        row.figures = SlamApp().run(config_path, row.rawlog, row.out_dir, overrides, true, monitor,
                                    false, strict);
        row.ok = true;
        row.error = row.figures.input_error;  // partial input or a signal: what was lost
    }
    catch (const std::exception& e)
    {
        row.ok = false;
        row.error = errorText(e);
        std::replace(row.error.begin(), row.error.end(), '\n', ' ');
    }
    row.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    try
    {
        // Every run that returned leaves its row (a merge reads failed runs' errors too);
        // only one that ended by itself with outputs is taken as done by --resume.
        saveDone(row, key);
    }
    catch (const std::exception&)
    {
        // The run's own outputs are valid; it is only redone by a resume.
    }
}

BatchRow BatchRunner::runOne(const std::string& config_path,
                             const std::vector<std::string>& rawlogs, size_t index,
                             const std::string& out_dir, const std::vector<std::string>& overrides,
                             bool quiet, bool strict)
{
    if (index >= rawlogs.size())
        throw std::runtime_error("--batch-task " + std::to_string(index) + ": the batch has only " +
                                 std::to_string(rawlogs.size()) + " rawlogs (tasks 0.." +
                                 std::to_string(rawlogs.size() - 1) + ")");
    const auto keys = keysOf(config_path, rawlogs, overrides, strict);
    ensureWritableDir(out_dir);
    BatchRow row;
    row.rawlog = rawlogs[index];
    row.out_dir = outDirs(rawlogs, out_dir)[index];
    RunMonitor monitor;
    runRow(row, config_path, overrides, keys[index], strict, &monitor);
    if (!quiet)
        std::printf("dekf-slam: batch task %zu of %zu: %s: %s%s%s\n", index, rawlogs.size(),
                    row.rawlog.c_str(), statusOf(row).c_str(), row.error.empty() ? "" : ": ",
                    row.error.c_str());
    return row;
}

std::vector<BatchRow> BatchRunner::merge(const std::string& config_path,
                                         const std::vector<std::string>& rawlogs,
                                         const std::string& out_dir,
                                         const std::vector<std::string>& overrides, bool quiet,
                                         bool strict)
{
    const auto keys = keysOf(config_path, rawlogs, overrides, strict);
    ensureWritableDir(out_dir);
    const auto dirs = outDirs(rawlogs, out_dir);
    std::vector<BatchRow> rows(rawlogs.size());
    size_t missing = 0;
    for (size_t i = 0; i < rows.size(); ++i)
    {
        rows[i].rawlog = rawlogs[i];
        rows[i].out_dir = dirs[i];
        if (loadDone(dirs[i], keys[i], rows[i], false)) continue;
        rows[i].error = "not run: no row of this batch in " + dirs[i] + "/" + kRowFile +
                        " (the task was killed, cancelled, out of time or not started)";
        ++missing;
    }
    writeSummary(rows, out_dir);
    if (!quiet)
        std::printf(
            "dekf-slam: merged %zu runs (%zu without a row); table in "
            "%s/batch_summary.csv and .md\n",
            rows.size(), missing, out_dir.c_str());
    return rows;
}

std::string BatchRunner::statusOf(const BatchRow& r)
{
    if (!r.resumed_status.empty()) return r.resumed_status;
    if (!r.started) return "not_run";
    if (!r.ok) return "error";
    return r.figures.input_complete ? "ok" : "partial";
}

std::pair<std::string, std::string> BatchRunner::rowLines(const BatchRow& r)
{
    if (!r.resumed_csv.empty()) return {r.resumed_csv, r.resumed_md};
    const auto& f = r.figures;
    const std::string status = statusOf(r);
    std::ostringstream csv, md;
    csv << csvQuote(r.rawlog) << "," << csvQuote(r.out_dir) << "," << status << ","
        << (r.ok ? std::to_string(f.frames) : "") << "," << (r.ok ? num(f.fps, 2) : "") << ","
        << csvQuote(f.policy) << "," << num(f.ate_rmse_m) << "," << num(f.landmark_error_mean_m)
        << "," << num(f.map_contamination, 5) << "," << num(f.ingoing_precision, 3) << ","
        << num(f.ingoing_recall, 3) << "," << num(f.outgoing_precision, 3) << ","
        << num(f.outgoing_recall, 3) << "," << num(r.wall_s, 2) << "," << csvQuote(r.error);
    auto dash = [](const std::string& x) { return x.empty() ? std::string("-") : x; };
    md << "| " << mdCell(r.rawlog) << " | "
       << (status == "ok" ? status : status + ": " + mdCell(r.error)) << " | "
       << (r.ok ? std::to_string(f.frames) : "-") << " | " << dash(r.ok ? num(f.fps, 1) : "")
       << " | " << dash(f.policy) << " | " << dash(num(f.ate_rmse_m)) << " | "
       << dash(num(f.landmark_error_mean_m)) << " | " << dash(num(f.map_contamination, 5)) << " | "
       << dash(num(f.ingoing_precision, 2)) << " / " << dash(num(f.ingoing_recall, 2)) << " | "
       << dash(num(f.outgoing_precision, 2)) << " / " << dash(num(f.outgoing_recall, 2)) << " |";
    return {csv.str(), md.str()};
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
        const auto [c, m] = rowLines(r);
        csv << c << "\n";
        md << m << "\n";
    }
    core::writeFileAtomic(out_dir + "/batch_summary.csv", csv.str());
    core::writeFileAtomic(out_dir + "/batch_summary.md", md.str());
}

std::string BatchRunner::runKey(const std::string& effective_config, const std::string& rawlog)
{
    // FNV-1a 64 over what decides a run's outputs: the parameters in effect and the input
    // file's identity (absolute path, size, modification time).
    std::error_code ec;
    const auto abs = std::filesystem::absolute(rawlog, ec).string();
    const auto size = std::filesystem::file_size(rawlog, ec);
    const auto mtime = std::filesystem::last_write_time(rawlog, ec).time_since_epoch().count();
    const std::string text = effective_config + "\n" + abs + "\n" + std::to_string(size) + "\n" +
                             std::to_string(static_cast<long long>(mtime));
    return core::fnv1aHex(text);
}

bool BatchRunner::loadDone(const std::string& dir, const std::string& key, BatchRow& row,
                           bool finished_only)
{
    // batch_row: "key K", "status S", the CSV line, the Markdown line, "finished yes|no",
    // "error E" (one line); written
    // last, after summary.json, through a temporary and a rename (a killed run has none: the
    // run removes the old one when it starts).
    std::ifstream f(dir + "/" + kRowFile);
    std::string k, st, csv, md, fin;
    if (!std::getline(f, k) || !std::getline(f, st) || !std::getline(f, csv) ||
        !std::getline(f, md))
        return false;
    if (!std::getline(f, fin)) fin = "finished yes";  // rows written before the line existed
    if (k != "key " + key || st.rfind("status ", 0) != 0) return false;
    const std::string status = st.substr(7);
    if (finished_only && fin != "finished yes") return false;
    if (status != "error" && !std::filesystem::exists(dir + "/summary.json")) return false;
    row.started = true;
    row.ok = status != "error";
    row.resumed = true;
    row.resumed_status = status;
    row.resumed_csv = csv;
    row.resumed_md = md;
    row.figures.input_complete = status == "ok";
    std::string err;
    if (std::getline(f, err) && err.rfind("error ", 0) == 0) row.error = err.substr(6);
    return true;
}

void BatchRunner::saveDone(const BatchRow& row, const std::string& key)
{
    const auto [csv, md] = rowLines(row);
    const bool finished = row.ok && !row.figures.interrupted;
    core::writeFileAtomic(row.out_dir + "/" + kRowFile, "key " + key + "\nstatus " + statusOf(row) +
                                                            "\n" + csv + "\n" + md + "\nfinished " +
                                                            (finished ? "yes" : "no") + "\nerror " +
                                                            row.error + "\n");
}

}  // namespace dekf::app
