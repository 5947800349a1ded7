#include "Exporters.h"

#include <filesystem>
#include <fstream>
#include <stdexcept>
#include <system_error>

#include "OctoMapLayer.h"
#include "PclExport.h"

namespace dekf::mapping::detail
{
void atomicWrite(const std::string& final_path,
                 const std::function<void(const std::string&)>& writer)
{
    const std::string tmp = final_path + ".tmp";
    try
    {
        writer(tmp);
    }
    catch (...)
    {
        std::error_code ec;
        std::filesystem::remove(tmp, ec);
        throw;
    }
    std::error_code ec;
    std::filesystem::rename(tmp, final_path, ec);
    if (ec)
    {
        std::filesystem::remove(tmp, ec);
        throw std::runtime_error("cannot rename '" + tmp + "' to '" + final_path + "'");
    }
}

void checkOutputFolder(const std::string& out_dir)
{
    std::error_code ec;
    if (!std::filesystem::is_directory(out_dir, ec))
        throw std::runtime_error("static_map: output folder '" + out_dir +
                                 "' does not exist or is not a folder");
    // Probe: a clear message for an unwritable folder before any PCL/OctoMap call.
    const std::string probe = out_dir + "/.map_static.probe";
    std::ofstream f(probe);
    if (!f) throw std::runtime_error("static_map: cannot write in output folder '" + out_dir + "'");
    f.close();
    std::filesystem::remove(probe, ec);
}

void writeMapFiles(const std::string& base, const core::MapPoints& points, OctoMapLayer& layer)
{
    atomicWrite(base + ".pcd", [&](const std::string& t) { writePcdBinary(t, points); });
    atomicWrite(base + ".ply", [&](const std::string& t) { writePlyBinary(t, points); });
    layer.prune();
    atomicWrite(base + ".bt", [&](const std::string& t) { layer.writeBt(t); });
    atomicWrite(base + ".ot", [&](const std::string& t) { layer.writeOt(t, points); });
}
}  // namespace dekf::mapping::detail
