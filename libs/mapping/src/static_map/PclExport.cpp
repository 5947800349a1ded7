#include "PclExport.h"

#include <pcl/io/pcd_io.h>
#include <pcl/io/ply_io.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>

#include <stdexcept>

namespace dekf::mapping::detail
{
namespace
{
pcl::PointCloud<pcl::PointXYZRGB> toPcl(const core::MapPoints& m)
{
    pcl::PointCloud<pcl::PointXYZRGB> c;
    c.resize(m.xyz.size());
    c.width = static_cast<uint32_t>(m.xyz.size());
    c.height = 1;
    c.is_dense = true;
    for (size_t i = 0; i < m.xyz.size(); ++i)
    {
        auto& p = c[i];
        p.x = m.xyz[i].x();
        p.y = m.xyz[i].y();
        p.z = m.xyz[i].z();
        if (i < m.bgr.size())
        {
            p.b = m.bgr[i][0];
            p.g = m.bgr[i][1];
            p.r = m.bgr[i][2];
        }
        else
            p.r = p.g = p.b = 160;
        p.a = 255;
    }
    return c;
}
}  // namespace

void writePcdBinary(const std::string& path, const core::MapPoints& points)
{
    const auto c = toPcl(points);
    if (c.empty())
    {
        // PCL refuses to write an empty cloud in binary; an empty map is still a valid file.
        if (pcl::io::savePCDFileASCII(path, c) != 0)
            throw std::runtime_error("cannot write '" + path + "' (PCL)");
        return;
    }
    if (pcl::io::savePCDFileBinary(path, c) != 0)
        throw std::runtime_error("cannot write '" + path + "' (PCL)");
}

void writePlyBinary(const std::string& path, const core::MapPoints& points)
{
    const auto c = toPcl(points);
    if (pcl::io::savePLYFileBinary(path, c) != 0)
        throw std::runtime_error("cannot write '" + path + "' (PCL)");
}
}  // namespace dekf::mapping::detail
