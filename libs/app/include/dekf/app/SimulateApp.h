#pragma once
/// \file SimulateApp.h
/// `dekf-simulate --config FILE.ini --out FILE.rawlog [--seed N] [--set section.key=value]...`
///
/// [simulation] mode = landmarks2d (the paper's 2D world, dekf/simulation/LandmarkSimulator.h)
/// or rgbd (synthetic RGB-D rooms, when built). Writes the rawlog and its ground truth beside it.

#include <string>
#include <vector>

namespace dekf::app
{
class SimulateApp
{
   public:
    int main(int argc, const char* const* argv);
    void run(const std::string& config_path, const std::string& out_rawlog, uint64_t seed,
             bool seed_given, const std::vector<std::string>& overrides, bool quiet);
};
}  // namespace dekf::app
