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
#include <string>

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

}  // namespace dekf::test
