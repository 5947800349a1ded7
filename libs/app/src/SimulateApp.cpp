#include <dekf/app/SimulateApp.h>
#include <dekf/app/SlamApp.h>
#include <dekf/core/CommandLine.h>
#include <dekf/core/Config.h>
#include <dekf/simulation/LandmarkSimulator.h>
#include <mrpt/system/filesystem.h>
#ifdef DEKF_HAVE_RGBD_SIM
#include <dekf/simulation/rgbd/RgbdSimulator.h>
#endif

#include <cstdio>
#include <iostream>

namespace dekf::app
{
void SimulateApp::run(const std::string& config_path, const std::string& out_rawlog, uint64_t seed,
                      bool seed_given, const std::vector<std::string>& overrides, bool quiet)
{
    const core::Config cfg = core::Config::fromFile(config_path, overrides);
    const std::string mode =
        cfg.getChoice("simulation", "mode", "landmarks2d", {"landmarks2d", "rgbd"});
    const int64_t cfg_seed = cfg.getInt("simulation", "seed", 1);
    if (!seed_given) seed = static_cast<uint64_t>(cfg_seed);
    const std::string dir = mrpt::system::extractFileDirectory(out_rawlog);
    if (!dir.empty() && dir != "./") ensureWritableDir(dir);

    if (mode == "rgbd")
    {
#ifdef DEKF_HAVE_RGBD_SIM
        sim::simulateRgbd(cfg, out_rawlog, seed,
                          quiet ? mrpt::system::LVL_WARN : mrpt::system::LVL_INFO);
        cfg.checkAllUsed();
        if (!quiet)
            std::printf("dekf-simulate: wrote %s (rgbd, seed %llu)\n", out_rawlog.c_str(),
                        static_cast<unsigned long long>(seed));
        return;
#else
        cfg.fail("simulation", "mode", "rgbd simulation is not part of this build");
#endif
    }
    sim::LandmarkSimParams p;
    p.load(cfg);
    // Sections of dekf-slam and dekf-experiment in a shared study config are theirs to check.
    for (const char* s :
         {"pipeline", "frontend", "backend", "mapping", "evaluation", "experiment", "budget"})
        cfg.markSectionUsed(s);
    cfg.checkAllUsed();
    const auto res = sim::simulateLandmarks(p, seed);
    sim::writeRawlog(res, out_rawlog);
    if (!quiet)
        std::printf(
            "dekf-simulate: wrote %s: %zu steps, %.1f s simulated, %zu landmarks, %zu moved "
            "(seed %llu); ground truth beside it (%s.gt.tum, .gt_landmarks.csv, .gt_moves.csv)\n",
            out_rawlog.c_str(), res.steps, res.duration_s, res.truth.landmarks.size(),
            res.truth.moves.size(), static_cast<unsigned long long>(seed),
            core::stripExtension(out_rawlog).c_str());
}

int SimulateApp::main(int argc, const char* const* argv)
{
    try
    {
        core::CommandLine cl("dekf-simulate",
                             "Writes a synthetic MRPT rawlog and its ground truth.");
        cl.addOption("config", "FILE.ini", "scenario configuration", true);
        cl.addOption("out", "FILE.rawlog", "rawlog to write (ground truth is written beside it)",
                     true);
        cl.addOption("seed", "N", "random seed (default: [simulation] seed, else 1)");
        cl.addOption("set", "section.key=value", "override an INI key", false, true);
        cl.addFlag("quiet", "print nothing but errors");
        if (!cl.parse(argc, argv)) return 0;
        const int64_t seed = cl.getInt("seed", 1);
        if (seed < 0) throw core::CommandLineError("option --seed must be >= 0");
        run(cl.get("config"), cl.get("out"), static_cast<uint64_t>(seed), cl.has("seed"),
            cl.getAll("set"), cl.has("quiet"));
        return 0;
    }
    catch (const std::exception& e)
    {
        std::cerr << "dekf-simulate: error: " << errorText(e) << "\n";
        return 1;
    }
}
}  // namespace dekf::app
