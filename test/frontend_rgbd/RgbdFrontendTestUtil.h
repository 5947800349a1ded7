#pragma once
/// Helpers of the "rgbd" frontend tests (issue 5).

#include <dekf/core/Config.h>
#include <dekf/frontend/rgbd/RgbdFrontend.h>
#include <dekf/simulation/rgbd/RgbdSimulator.h>

#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <string>
#include <vector>

namespace dekf::frontend::test
{
inline std::string sourcePath(const std::string& rel)
{
    return std::string(DEKF_SOURCE_DIR) + "/" + rel;
}

/// Folders removed when the test process exits.
struct TempDirs
{
    std::vector<std::filesystem::path> dirs;
    ~TempDirs()
    {
        std::error_code ec;
        for (const auto& d : dirs) std::filesystem::remove_all(d, ec);
    }
};

/// A fresh, empty folder under the system temp dir (unique per process and call), removed at
/// exit.
inline std::string freshDir(const std::string& name)
{
    static TempDirs cleanup;
    static int counter = 0;
    const auto d = std::filesystem::temp_directory_path() /
                   ("dekf_frontend_rgbd_" + name + "_" + std::to_string(::getpid()) + "_" +
                    std::to_string(counter++));
    std::filesystem::remove_all(d);
    std::filesystem::create_directories(d);
    cleanup.dirs.push_back(d);
    return d.string();
}

/// The test scene, shortened: one lap (about 100 frames at 5 Hz), no events, no label images.
inline std::vector<std::string> shortSceneOverrides()
{
    return {"robot.laps=1", "events.names=", "output.write_labels=false"};
}

inline core::Config simConfig(std::vector<std::string> extra = {})
{
    auto o = shortSceneOverrides();
    o.insert(o.end(), extra.begin(), extra.end());
    auto cfg = core::Config::fromFile(sourcePath("config/sim/rgbd_test.ini"), o);
    for (const auto& sec : cfg.sections())  // the events are switched off
        if (sec.rfind("event_", 0) == 0) cfg.markSectionUsed(sec);
    return cfg;
}

/// Simulates the short test scene into `dir`/room.rawlog; returns the rawlog path.
inline std::string simulate(const std::string& dir, std::vector<std::string> extra = {},
                            uint64_t seed = 7)
{
    const std::string rawlog = dir + "/room.rawlog";
    sim::simulateRgbd(simConfig(std::move(extra)), rawlog, seed);
    return rawlog;
}

/// Frontend config: the shipped config/rgbd.ini, with overrides. The other stages' sections are
/// marked used, so checkAllUsed() checks the frontend's ([frontend], [surf], [depth],
/// [selection], [visual_odometry]).
inline core::Config frontendConfig(const std::vector<std::string>& overrides = {})
{
    auto cfg = core::Config::fromFile(sourcePath("config/rgbd.ini"), overrides);
    for (const auto& s : cfg.sections())
        if (s != "frontend" && s != "surf" && s != "depth" && s != "selection" &&
            s != "visual_odometry")
            cfg.markSectionUsed(s);
    return cfg;
}

inline std::unique_ptr<RgbdFrontend> makeFrontend(const core::Config& cfg)
{
    auto f = std::make_unique<RgbdFrontend>();
    f->configure(cfg, "frontend");
    return f;
}

/// All steps of a rawlog.
inline std::vector<core::Step> runAll(const std::string& rawlog,
                                      const std::vector<std::string>& overrides = {})
{
    auto f = makeFrontend(frontendConfig(overrides));
    f->open(rawlog);
    std::vector<core::Step> steps;
    core::Step s;
    while (f->next(s)) steps.push_back(s);
    return steps;
}

inline void expectSameObservations(const core::Step& a, const core::Step& b)
{
    ASSERT_EQ(a.observations.size(), b.observations.size()) << a.source;
    for (size_t i = 0; i < a.observations.size(); ++i)
    {
        const auto& x = a.observations[i];
        const auto& y = b.observations[i];
        ASSERT_EQ(x.z, y.z) << a.source << " obs " << i;
        ASSERT_EQ(x.R, y.R) << a.source << " obs " << i;
        ASSERT_EQ(x.descriptor, y.descriptor) << a.source << " obs " << i;
        ASSERT_EQ(x.u_px, y.u_px);
        ASSERT_EQ(x.v_px, y.v_px);
    }
    ASSERT_EQ(a.stamp, b.stamp);
    ASSERT_TRUE(a.rgbd && b.rgbd);
    ASSERT_EQ(a.rgbd->depth_m, b.rgbd->depth_m);
    ASSERT_EQ(a.rgbd->bgr, b.rgbd->bgr);
}

}  // namespace dekf::frontend::test
