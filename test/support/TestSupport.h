#pragma once
/// \file TestSupport.h
/// Shell and file helpers of the tests that run the apps (test_apps, test_batch,
/// test_pipeline_rgbd). Header-only; link the INTERFACE target `dekf_test_support`.

#include <sys/wait.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iterator>
#include <map>
#include <sstream>
#include <string>
#include <vector>

namespace dekf::test
{
/// Exit code and output of a shell command.
struct ShResult
{
    int code = -1;    ///< exit status; -1 when the command did not exit normally
    std::string out;  ///< stdout and stderr
};

/// Runs `cmd` in /bin/sh with stderr merged into stdout and no standard input.
inline ShResult sh(const std::string& cmd)
{
    ShResult r;
    FILE* p = popen((cmd + " 2>&1 < /dev/null").c_str(), "r");
    if (!p) return r;
    char buf[4096];
    size_t n;
    while ((n = fread(buf, 1, sizeof(buf), p)) > 0) r.out.append(buf, n);
    const int st = pclose(p);
    r.code = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
    return r;
}

/// The whole file, bytes as they are; empty when it cannot be read.
inline std::string readFile(const std::string& path)
{
    std::ifstream f(path, std::ios::binary);
    return std::string((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
}

/// The number after `"key": ` in summary.json text; NaN when the key is absent or its value is
/// not a number.
inline double summaryNumber(const std::string& json, const std::string& key)
{
    const auto p = json.find("\"" + key + "\": ");
    if (p == std::string::npos) return std::nan("");
    const char* s = json.c_str() + p + key.size() + 4;
    char* end = nullptr;
    const double v = std::strtod(s, &end);
    return end == s ? std::nan("") : v;
}

/// One CSV line split at commas (a trailing comma ends with an empty cell).
inline std::vector<std::string> csvCells(const std::string& line)
{
    std::vector<std::string> v;
    std::string cell;
    std::istringstream in(line);
    while (std::getline(in, cell, ',')) v.push_back(cell);
    if (!line.empty() && line.back() == ',') v.emplace_back();
    return v;
}

/// A CSV file with a header line (results.csv) as rows of named cells.
inline std::vector<std::map<std::string, std::string>> csvTable(const std::string& path)
{
    std::istringstream in(readFile(path));
    std::string line;
    std::getline(in, line);
    const auto head = csvCells(line);
    std::vector<std::map<std::string, std::string>> rows;
    while (std::getline(in, line))
    {
        const auto cells = csvCells(line);
        std::map<std::string, std::string> r;
        for (size_t i = 0; i < head.size() && i < cells.size(); ++i) r[head[i]] = cells[i];
        rows.push_back(r);
    }
    return rows;
}

}  // namespace dekf::test
