// libFuzzer target: the TUM importer's list parsing (issue 6): the input is read as rgb.txt
// (readTumList), and its first line as a dataset folder name (guessTumCamera, a regex).
#include "FuzzSupport.h"

#include <dekf/app/ImportApp.h>

#include <exception>

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size)
{
    const std::string list = dekf::fuzz::writeInput("rgb.txt", data, size);
    try
    {
        (void)dekf::app::readTumList(list);
    }
    catch (const std::exception&)
    {
    }
    std::string name(reinterpret_cast<const char*>(data), size);
    name = name.substr(0, name.find('\n'));
    try
    {
        (void)dekf::app::guessTumCamera(name);
        (void)dekf::app::tumCamera(name);
    }
    catch (const std::exception&)
    {
    }
    return 0;
}
