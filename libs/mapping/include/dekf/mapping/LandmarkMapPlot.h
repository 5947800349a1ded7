#pragma once
/// \file LandmarkMapPlot.h
/// Mapping stage "landmark_plot": the landmark map of a range-bearing run as a top-down PNG
/// (gnuplot): estimated trajectory, static landmarks, dynamic landmarks at their current place
/// and, for outgoing ones, their last known place.
///
/// INI section [mapping]: image_width_px, image_height_px, file (PNG name in the out folder).

#include <dekf/core/Stages.h>

#include <Eigen/Core>
#include <vector>

namespace dekf::mapping
{
struct LandmarkMapPlotParams
{
    int image_width_px = 1000;
    int image_height_px = 800;
    std::string file = "map_topdown.png";
    void load(const core::Config& cfg, const std::string& section);
};

class LandmarkMapPlot : public core::Mapping
{
   public:
    void configure(const core::Config& cfg, const std::string& section) override;
    void update(const core::Step& step, const core::Backend& backend) override;
    std::vector<std::string> write(const std::string& out_dir) override;

   private:
    LandmarkMapPlotParams params_;
    std::vector<Eigen::Vector3d> path_;
};

/// Mapping stage "none": no map product (the run's trajectory and landmarks are still written).
class NoMapping : public core::Mapping
{
   public:
    void configure(const core::Config&, const std::string&) override {}
    void update(const core::Step&, const core::Backend&) override {}
    std::vector<std::string> write(const std::string&) override { return {}; }
};

}  // namespace dekf::mapping
