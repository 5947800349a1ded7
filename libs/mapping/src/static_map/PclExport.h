#pragma once
/// \file PclExport.h
/// The only door to PCL (PclExport.cpp): writes a map's points as PCD (binary) and PLY
/// (binary), pcl::PointXYZRGB. Internal to dekf_static_map.

#include <dekf/core/Stages.h>

#include <string>

namespace dekf::mapping::detail
{
/// Throws std::runtime_error naming `path` when PCL fails to write it.
void writePcdBinary(const std::string& path, const core::MapPoints& points);
void writePlyBinary(const std::string& path, const core::MapPoints& points);
}  // namespace dekf::mapping::detail
