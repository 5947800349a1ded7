/// Test-only command line for the RGB-D simulator (the project's CLI is dekf-simulate):
///   rgbd_sim_tool --config FILE --out DIR/x.rawlog [--seed N] [--set s.k=v]... [--visibility]
///                 [--validate]
/// --visibility prints, per object, the time intervals in which the camera sees it (to choose
/// event times) instead of writing a rawlog.
#include <dekf/core/CommandLine.h>
#include <dekf/simulation/rgbd/RgbdSimulator.h>

#include <cstdio>
#include <exception>

int main(int argc, char** argv)
{
    try
    {
        dekf::core::CommandLine cl("rgbd_sim_tool", "Synthetic RGB-D rawlogs (test tool)");
        cl.addOption("config", "FILE", "scenario INI", true);
        cl.addOption("out", "PATH", "output rawlog");
        cl.addOption("seed", "N", "noise seed");
        cl.addOption("set", "S.K=V", "override", false, true);
        cl.addFlag("visibility", "print object visibility intervals and exit");
        cl.addFlag("validate", "only load and validate the scenario");
        if (!cl.parse(argc, argv)) return 0;
        auto cfg = dekf::core::Config::fromFile(cl.get("config"), cl.getAll("set"));
        cfg.getString("simulation", "mode", "rgbd");
        const auto seed = static_cast<uint64_t>(cl.getInt("seed", 1));
        if (cl.has("validate"))
        {
            dekf::sim::RgbdSimulator sim(dekf::sim::RgbdScenario::load(cfg), seed);
            sim.validate(cfg);
            cfg.checkAllUsed();
            std::printf("ok\n");
            return 0;
        }
        if (cl.has("visibility"))
        {
            dekf::sim::RgbdSimulator sim(dekf::sim::RgbdScenario::load(cfg), seed);
            const auto& path = sim.path();
            const double fp = static_cast<double>(path.frame_period_ns) * 1e-9;
            std::printf("frames %zu, duration %.2f s; laps end at:", path.frames.size(),
                        static_cast<double>(path.frames.back().t_ns) * 1e-9);
            for (double t : path.lap_end_s) std::printf(" %.2f", t);
            std::printf("\n");
            const size_t n_obj = sim.scene().numObjects();
            std::vector<std::vector<bool>> seen(n_obj, std::vector<bool>(path.frames.size()));
            dekf::sim::RenderBuffers buf;
            for (size_t k = 0; k < path.frames.size(); ++k)
            {
                sim.setSceneAtFrame(k);
                sim.renderFrame(k, buf, true);
                for (auto l : buf.labels)
                    if (l >= dekf::sim::label::kFirstObject)
                        seen[l - dekf::sim::label::kFirstObject][k] = true;
            }
            for (size_t i = 0; i < n_obj; ++i)
            {
                std::printf("%-12s unseen:", sim.scene().objectName(i).c_str());
                size_t k = 0;
                while (k < seen[i].size())
                {
                    if (seen[i][k])
                    {
                        ++k;
                        continue;
                    }
                    const size_t a = k;
                    while (k < seen[i].size() && !seen[i][k]) ++k;
                    if (static_cast<double>(k - a) * fp >= 1.0)
                        std::printf(" [%.1f,%.1f]", static_cast<double>(a) * fp,
                                    static_cast<double>(k - 1) * fp);
                }
                std::printf("\n");
            }
            return 0;
        }
        dekf::sim::simulateRgbd(cfg, cl.get("out"), seed);
        cfg.checkAllUsed();
        return 0;
    }
    catch (const std::exception& e)
    {
        std::fprintf(stderr, "rgbd_sim_tool: %s\n", e.what());
        return 1;
    }
}
