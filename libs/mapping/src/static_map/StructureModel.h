#pragma once
/// \file StructureModel.h
/// The room structure of the static map: the floor (height band under the backend's up and
/// floor offset) and the dominant planes (walls, ceiling; RANSAC per keyframe, merged into a
/// persistent list). Structure points join a segment but never grow it (Segmentation.h).
/// Internal to dekf_static_map.

#include <dekf/mapping/StaticMap.h>

#include <Eigen/Core>
#include <vector>

namespace dekf::mapping::detail
{
/// A dominant plane of the room (wall, ceiling): n.p + d = 0, applied inside its box.
struct StructurePlane
{
    Eigen::Vector3d n = Eigen::Vector3d::UnitZ();
    double d = 0;
    Eigen::Vector3d lo, hi;  ///< box of its inliers (grown when applied)
    size_t support = 0;
};

/// Keys used: floor_band_m, plane_band_m, plane_max_tilt_deg, plane_max_depth_m,
/// plane_min_extent_m, plane_min_share, plane_ransac_dist_m, plane_ransac_iterations,
/// max_planes_per_keyframe.
class StructureModel
{
   public:
    explicit StructureModel(const StaticMapParams& p = {}) : p_(p) {}

    /// Up and the floor of the keyframe being processed: height = up . q + floor_offset.
    void setFloor(const Eigen::Vector3f& up, float floor_offset, bool has_floor)
    {
        up_ = up;
        floor_offset_ = floor_offset;
        has_floor_ = has_floor;
    }
    float height(const Eigen::Vector3f& q) const { return up_.dot(q) + floor_offset_; }

    /// Floor band (when there is a floor), or within plane_band_m of a plane inside its box
    /// grown by 0.2 m.
    bool isStructure(const Eigen::Vector3f& q) const;

    /// RANSAC for level planes (vertical or horizontal against up) among the points with
    /// 0 < depth <= plane_max_depth_m above the floor band; the accepted ones (share, extent)
    /// are merged. `p_world` and `depth` are per grid cell (depth 0 = no point); `frame_index`
    /// seeds the RANSAC (deterministic).
    void detectPlanes(const std::vector<Eigen::Vector3f>& p_world, const std::vector<float>& depth,
                      size_t frame_index);
    /// The same plane (normals within 5 deg, offsets within 5 cm) as a known one: keeps the
    /// better supported equation and widens the box; else a new plane (at most 64).
    void mergePlane(const StructurePlane& pl);

    const std::vector<StructurePlane>& planes() const { return planes_; }
    void clear() { planes_.clear(); }

   private:
    StaticMapParams p_;
    Eigen::Vector3f up_ = Eigen::Vector3f::UnitZ();
    float floor_offset_ = 0;
    bool has_floor_ = true;
    std::vector<StructurePlane> planes_;
};
}  // namespace dekf::mapping::detail
