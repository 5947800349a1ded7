#include <dekf/core/Gnuplot.h>
#include <dekf/core/Json.h>
#include <dekf/mapping/LandmarkMapPlot.h>

#include <fstream>
#include <sstream>
#include <stdexcept>

namespace dekf::mapping
{
void LandmarkMapPlotParams::load(const core::Config& cfg, const std::string& s)
{
    DEKF_LOAD(cfg, s, *this, image_width_px);
    DEKF_LOAD(cfg, s, *this, image_height_px);
    DEKF_LOAD(cfg, s, *this, file);
    core::checkRange(cfg, s, "image_width_px", image_width_px, 64, 8192);
    core::checkRange(cfg, s, "image_height_px", image_height_px, 64, 8192);
    if (file.empty() || file.find('/') != std::string::npos)
        cfg.fail(s, "file", "must be a plain file name (written in the out folder)");
}

void LandmarkMapPlot::configure(const core::Config& cfg, const std::string& section)
{
    params_.load(cfg, section);
}

void LandmarkMapPlot::update(const core::Step&, const core::Backend& backend)
{
    path_.push_back(backend.robot().x);
}

std::vector<std::string> LandmarkMapPlot::write(const std::string& out_dir)
{
    if (!core::gnuplotAvailable())
    {
        MRPT_LOG_WARN("gnuplot not found: landmark map plot not written");
        return {};
    }
    if (path_.empty())
    {
        // An interrupt before the first frame: nothing to draw (gnuplot fails on empty data).
        MRPT_LOG_WARN("no frame was processed: landmark map plot not written");
        return {};
    }
    // landmarks.csv is written by the application before the mapping products.
    const std::string data = out_dir + "/map_topdown.dat";
    {
        std::ostringstream f;
        f << "x,y\n";
        for (const auto& p : path_) f << p.x() << "," << p.y() << "\n";
        core::writeFileAtomic(data, f.str());
    }
    const std::string script =
        "set terminal pngcairo noenhanced size " + std::to_string(params_.image_width_px) + "," +
        std::to_string(params_.image_height_px) + "\nset output '" + out_dir + "/" + params_.file +
        "'\nset size ratio -1\nset grid\nset key outside\n"
        "set xlabel 'x [m]'\nset ylabel 'y [m]'\n"
        "set title 'landmark map (estimate)'\n"
        "plot '" +
        data +
        "' using 1:2 every ::1 with lines lw 1.5 lc rgb '#1f77b4' title 'robot path', \\\n"
        "  '" +
        out_dir +
        "/landmarks.csv' using (strcol(5) eq 'static' ? $2 : 1/0):3 every ::1 with points pt 7 ps "
        "1 lc rgb '#2ca02c' title 'static', \\\n"
        "  '' using (strcol(5) eq 'dynamic' && strcol(6) eq 'ingoing' ? $2 : 1/0):3 every ::1 with "
        "points pt 9 ps 1.6 lc rgb '#d62728' title 'dynamic (new place)', \\\n"
        "  '' using (strcol(5) eq 'dynamic' && strcol(6) eq 'outgoing' ? $2 : 1/0):3 every ::1 "
        "with points pt 8 ps 1.6 lc rgb '#ff7f0e' title 'dynamic (left, last place)'\n";
    core::runGnuplot("set datafile separator ','\n" + script, out_dir + "/map_topdown.gp",
                     out_dir + "/" + params_.file);
    return {params_.file};
}

namespace
{
const core::Registrar<core::Mapping> kPlot(core::mappingRegistry(), "landmark_plot",
                                           [] { return std::make_unique<LandmarkMapPlot>(); });
const core::Registrar<core::Mapping> kNone(core::mappingRegistry(), "none",
                                           [] { return std::make_unique<NoMapping>(); });
}  // namespace

}  // namespace dekf::mapping
