#pragma once
/// Helpers shared by the RGB-D simulator tests (issue 4).

#include <dekf/simulation/rgbd/RgbdSimulator.h>
#include <mrpt/system/filesystem.h>

#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

namespace dekf::sim::test
{
inline std::string configPath(const std::string& name)
{
    return std::string(DEKF_SOURCE_DIR) + "/config/sim/" + name;
}

/// A fresh, empty folder under the system temp dir (unique per process and call).
inline std::string freshDir(const std::string& name)
{
    static int counter = 0;
    const auto d = std::filesystem::temp_directory_path() /
                   ("dekf_rgbd_test_" + name + "_" + std::to_string(::getpid()) + "_" +
                    std::to_string(counter++));
    std::filesystem::remove_all(d);
    std::filesystem::create_directories(d);
    return d.string();
}

inline core::Config testConfig(const std::vector<std::string>& overrides = {})
{
    auto cfg = core::Config::fromFile(configPath("rgbd_test.ini"), overrides);
    cfg.getString("simulation", "mode", "");
    return cfg;
}

/// Runs the simulator like dekf-simulate does and checks that every key was read.
inline void runSim(const core::Config& cfg, const std::string& rawlog, uint64_t seed)
{
    simulateRgbd(cfg, rawlog, seed);
    cfg.checkAllUsed();
}

inline std::string fileBytes(const std::string& path)
{
    std::ifstream f(path, std::ios::binary);
    std::stringstream ss;
    ss << f.rdbuf();
    return ss.str();
}

/// CSV rows (header skipped), split at commas.
inline std::vector<std::vector<std::string>> readCsv(const std::string& path)
{
    std::ifstream f(path);
    std::vector<std::vector<std::string>> rows;
    std::string line;
    std::getline(f, line);
    while (std::getline(f, line))
    {
        std::vector<std::string> r;
        std::stringstream ss(line);
        std::string cell;
        while (std::getline(ss, cell, ',')) r.push_back(cell);
        rows.push_back(r);
    }
    return rows;
}
}  // namespace dekf::sim::test
