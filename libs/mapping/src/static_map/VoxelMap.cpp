#include "VoxelMap.h"

#include <algorithm>

namespace dekf::mapping::detail
{
Voxel& VoxelMap::insert(uint64_t key)
{
    Voxel* v;
    if (free_.empty())
        v = &pool_.emplace_back();
    else
    {
        v = free_.back();
        free_.pop_back();
        *v = Voxel{};
    }
    const uint64_t bk = blockOf(key);
    VoxelBlock& b = bk == last_block_key_ ? *last_block_ : blocks_[bk];
    const uint16_t l = localOf(key);
    b.voxels.push_back(v);
    b.local.push_back(l);
    if (b.slot)
        b.slot[l] = static_cast<uint16_t>(b.size());
    else if (b.size() == VoxelBlock::kDenseFrom)
    {
        b.slot = std::make_unique<uint16_t[]>(kBlockVoxels);  // zero: none
        for (size_t i = 0; i < b.size(); ++i) b.slot[b.local[i]] = static_cast<uint16_t>(i + 1);
    }
    ++size_;
    return *v;
}

void VoxelMap::erase(uint64_t key)
{
    const auto it = blocks_.find(blockOf(key));
    if (it == blocks_.end()) return;
    VoxelBlock& b = it->second;
    const uint16_t l = localOf(key);
    const int found = b.indexOf(l);
    if (found < 0) return;
    const auto i = static_cast<size_t>(found);
    free_.push_back(b.voxels[i]);
    // The last voxel takes the erased one's place in the list.
    b.voxels[i] = b.voxels.back();
    b.local[i] = b.local.back();
    b.voxels.pop_back();
    b.local.pop_back();
    if (b.slot)
    {
        b.slot[l] = 0;
        if (i < b.size()) b.slot[b.local[i]] = static_cast<uint16_t>(i + 1);
    }
    --size_;
}

void VoxelMap::reset(double voxel_size_m)
{
    voxel_size_m_ = voxel_size_m;
    blocks_.clear();
    pool_.clear();
    free_.clear();
    size_ = 0;
    last_block_key_ = ~uint64_t(0);
    last_block_ = nullptr;
}

core::MapPoints VoxelMap::points(int min_points_per_voxel) const
{
    std::vector<std::pair<uint64_t, const Voxel*>> sorted;
    sorted.reserve(size_);
    forEach(
        [&](uint64_t key, const Voxel& v)
        {
            if (v.count >= static_cast<uint32_t>(min_points_per_voxel) && !v.changed)
                sorted.emplace_back(key, &v);
        });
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
