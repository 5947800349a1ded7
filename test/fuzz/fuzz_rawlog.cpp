// libFuzzer target: the rawlog reader (strict and resynchronising) and the range-bearing
// frontend's decoding of what it reads. Any exception is a clean rejection; a crash, a hang
// or a sanitizer report is a finding.
#include "FuzzSupport.h"

#include <dekf/core/Config.h>
#include <dekf/frontend/RangeBearingFrontend.h>
#include <dekf/frontend/RawlogReader.h>

#include <exception>

namespace
{
/// Reads the whole input with the rawlog reader alone (strict: up to the first bad record;
/// otherwise resynchronising).
void readAll(const std::string& path, bool strict)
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
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size)
{
    const std::string path = dekf::fuzz::writeInput("in.rawlog", data, size);
    readAll(path, true);
    // The frontend reads through the resynchronising reader and decodes what it gets. Only when
    // it stops on an error does the reader alone go through the rest: each resynchronising
    // pass forks a copy per candidate record (RawlogReader::tryInChildProcess), so a second
    // pass over the same input would halve the executions for no new path.
    bool frontend_ended = false;
    try
    {
        static const auto cfg = dekf::core::Config::fromText("[frontend]\n", "fuzz");
        dekf::frontend::RangeBearingFrontend fe;
        fe.configure(cfg, "frontend");
        fe.open(path);
        dekf::core::Step s;
        int k = 0;
        while (k < 10000 && fe.next(s)) ++k;
        (void)fe.inputDamage();
        frontend_ended = k < 10000;
    }
    catch (const std::exception&)
    {
    }
    if (!frontend_ended) readAll(path, false);
    return 0;
}
