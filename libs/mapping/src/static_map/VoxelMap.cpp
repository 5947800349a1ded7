#include "VoxelMap.h"

#include <algorithm>

namespace dekf::mapping::detail
{
Voxel& VoxelMap::insert(uint64_t key)
{
    const auto it = voxels_.emplace(key, Voxel{}).first;
    blocks_[blockOf(key)].push_back(&it->second);
    return it->second;
}

void VoxelMap::erase(uint64_t key)
{
    const auto it = voxels_.find(key);
    if (it == voxels_.end()) return;
    auto& b = blocks_[blockOf(key)];
    const auto bi = std::find(b.begin(), b.end(), &it->second);
    if (bi != b.end())
    {
        *bi = b.back();
        b.pop_back();
    }
    voxels_.erase(it);
}

void VoxelMap::reset(double voxel_size_m)
{
    voxel_size_m_ = voxel_size_m;
    voxels_.clear();
    blocks_.clear();
}

core::MapPoints VoxelMap::points(int min_points_per_voxel) const
{
    std::vector<std::pair<uint64_t, const Voxel*>> sorted;
    sorted.reserve(voxels_.size());
    for (const auto& kv : voxels_)
        if (kv.second.count >= static_cast<uint32_t>(min_points_per_voxel) && !kv.second.changed)
            sorted.emplace_back(kv.first, &kv.second);
    std::sort(sorted.begin(), sorted.end(),
              [](const auto& a, const auto& b) { return a.first < b.first; });
    core::MapPoints m;
    m.xyz.reserve(sorted.size());
    m.bgr.reserve(sorted.size());
    for (const auto& kv : sorted)
    {
        const Voxel& v = *kv.second;
        m.xyz.push_back(v.centroid());
        const float k = 1.0f / static_cast<float>(v.count);
        auto u8 = [&](float x)
        { return static_cast<uint8_t>(std::clamp(std::lround(x * k), 0L, 255L)); };
        m.bgr.push_back({u8(v.sum_b), u8(v.sum_g), u8(v.sum_r)});
    }
    return m;
}
}  // namespace dekf::mapping::detail
