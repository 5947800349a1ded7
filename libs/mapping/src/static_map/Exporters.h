#pragma once
/// \file Exporters.h
/// The files of the static map: map_static.{pcd,ply} (PclExport.h) and map_static.{bt,ot}
/// (OctoMapLayer), each written atomically. Internal to dekf_static_map.

#include <dekf/core/Stages.h>

#include <functional>
#include <string>

namespace dekf::mapping::detail
{
struct OctoMapLayer;

/// Writes through `writer(final_path + ".tmp")`, then renames to `final_path`. When the writer
/// throws or the rename fails, the temporary file is removed (an existing `final_path` is left
/// as it was) and the error is thrown (std::runtime_error naming both paths for the rename).
void atomicWrite(const std::string& final_path,
                 const std::function<void(const std::string&)>& writer);

/// Throws std::runtime_error "static_map: ..." when `out_dir` is no folder or a file cannot be
/// created in it (a clear message before any PCL/OctoMap call).
void checkOutputFolder(const std::string& out_dir);

/// Writes `base`.pcd and `base`.ply (`points`), then prunes the tree of `layer` and writes
/// `base`.bt and `base`.ot, in this order, each atomically.
void writeMapFiles(const std::string& base, const core::MapPoints& points, OctoMapLayer& layer);
}  // namespace dekf::mapping::detail
