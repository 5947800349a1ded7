// libFuzzer target: the rawlog reader (strict and resynchronising) and the range-bearing
// frontend's decoding of what it reads. Any exception is a clean rejection; a crash, a hang
// or a sanitizer report is a finding.
#include "FuzzSupport.h"

#include <dekf/core/Config.h>
#include <dekf/frontend/RangeBearingFrontend.h>
#include <dekf/frontend/RawlogReader.h>

#include <exception>

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size)
{
    const std::string path = dekf::fuzz::writeInput("in.rawlog", data, size);
    for (const bool strict : {true, false})
    {
        try
        {
            dekf::frontend::RawlogReader r(path, strict);
            for (int k = 0; k < 10000 && r.next(); ++k)
            {
            }
            (void)r.damage();
        }
        catch (const std::exception&)
        {
        }
    }
    try
    {
        static const auto cfg = dekf::core::Config::fromText("[frontend]\n", "fuzz");
        dekf::frontend::RangeBearingFrontend fe;
        fe.configure(cfg, "frontend");
        fe.open(path);
        dekf::core::Step s;
        for (int k = 0; k < 10000 && fe.next(s); ++k)
        {
        }
    }
    catch (const std::exception&)
    {
    }
    return 0;
}
