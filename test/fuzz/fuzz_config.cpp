// libFuzzer target: INI text with `--set` overrides (the input: INI, a NUL byte, then one
// override per line), read by the stages that take their keys from it (the range-bearing
// frontend, the EKF backend).
#include "FuzzSupport.h"

#include <dekf/core/Config.h>
#include <dekf/core/Stages.h>
#include <dekf/frontend/RangeBearingFrontend.h>

#include <exception>
#include <sstream>
#include <vector>

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size)
{
    const auto parts = dekf::fuzz::split<2>(data, size, '\0');
    std::vector<std::string> overrides;
    std::istringstream in(parts[1]);
    for (std::string line; std::getline(in, line);)
        if (!line.empty()) overrides.push_back(line);
    try
    {
        const auto cfg = dekf::core::Config::fromText(parts[0], "fuzz.ini", overrides);
        (void)cfg.effective();
        dekf::frontend::RangeBearingFrontend fe;
        fe.configure(cfg, "frontend");
        if (dekf::core::backendRegistry().has("ekf"))
            dekf::core::backendRegistry().create("ekf", "fuzz")->configure(cfg, "backend");
        cfg.checkAllUsed();
    }
    catch (const std::exception&)
    {
    }
    return 0;
}
