#pragma once
/// \file VoxelMap.h
/// The voxel map of the static map: accumulated depth points per voxel (centroid, colour,
/// count, change-detection counters) in a hash map keyed by the packed voxel index, plus the
/// voxels grouped by block of 16^3 (so that the see-through test visits only blocks in the view).
/// Internal to dekf_static_map.

#include <dekf/core/Stages.h>

#include <Eigen/Core>
#include <cmath>
#include <cstdint>
#include <unordered_map>
#include <vector>

namespace dekf::mapping::detail
{
/// Bits per axis of a packed voxel key: indices in [-2^20, 2^20 - 1] (±21 km at 2 cm).
constexpr int kKeyBits = 21;
constexpr int64_t kKeyOffset = int64_t(1) << (kKeyBits - 1);
constexpr int64_t kKeyMask = (int64_t(1) << kKeyBits) - 1;
/// A block is 2^kBlockShift voxels along each axis.
constexpr int kBlockShift = 4;

struct VoxelIndex
{
    int64_t x, y, z;
};

/// The key of a voxel index (x in the high bits, z in the low bits: keys sort by x, y, z).
inline uint64_t packKey(int64_t x, int64_t y, int64_t z)
{
    return (static_cast<uint64_t>((x + kKeyOffset) & kKeyMask) << (2 * kKeyBits)) |
           (static_cast<uint64_t>((y + kKeyOffset) & kKeyMask) << kKeyBits) |
           static_cast<uint64_t>((z + kKeyOffset) & kKeyMask);
}

/// The inverse of packKey.
inline VoxelIndex unpackKey(uint64_t k)
{
    return {static_cast<int64_t>((k >> (2 * kKeyBits)) & kKeyMask) - kKeyOffset,
            static_cast<int64_t>((k >> kKeyBits) & kKeyMask) - kKeyOffset,
            static_cast<int64_t>(k & kKeyMask) - kKeyOffset};
}

/// The key of the block (packKey of the block index) holding the voxel of key `key`.
inline uint64_t blockOf(uint64_t key)
{
    const int64_t x = static_cast<int64_t>((key >> (2 * kKeyBits)) & kKeyMask) - kKeyOffset;
    const int64_t y = static_cast<int64_t>((key >> kKeyBits) & kKeyMask) - kKeyOffset;
    const int64_t z = static_cast<int64_t>(key & kKeyMask) - kKeyOffset;
    return packKey(x >> kBlockShift, y >> kBlockShift, z >> kBlockShift);
}

/// Accumulated depth points of one voxel.
struct Voxel
{
    float sum_x = 0, sum_y = 0, sum_z = 0;
    float sum_b = 0, sum_g = 0, sum_r = 0;
    uint32_t count = 0;
    uint16_t last_evidence_kf = 0;  ///< keyframe stamp (mod 2^16) of the last appeared evidence
    uint8_t evidence_kf = 0;        ///< keyframes with appeared evidence (saturating)
    uint8_t changed = 0;            ///< part of an appeared object: kept, never exported
    uint8_t through_kf = 0;         ///< keyframes that saw through it since its last point
    Eigen::Vector3f centroid() const
    {
        const float k = 1.0f / static_cast<float>(count);
        return {sum_x * k, sum_y * k, sum_z * k};
    }
};

/// The voxels by key and by block. Element addresses are stable until the voxel is erased
/// (the blocks hold pointers to them); insert() and erase() keep both views consistent.
class VoxelMap
{
   public:
    using Voxels = std::unordered_map<uint64_t, Voxel>;
    using Blocks = std::unordered_map<uint64_t, std::vector<Voxel*>>;

    explicit VoxelMap(double voxel_size_m = 0.02) : voxel_size_m_(voxel_size_m) {}

    double voxelSize() const { return voxel_size_m_; }
    /// The index of the voxel holding `q` (floor of q / voxel size).
    VoxelIndex indexOf(const Eigen::Vector3f& q) const
    {
        const double inv = 1.0 / voxel_size_m_;
        return {static_cast<int64_t>(std::floor(q.x() * inv)),
                static_cast<int64_t>(std::floor(q.y() * inv)),
                static_cast<int64_t>(std::floor(q.z() * inv))};
    }
    uint64_t keyOf(const Eigen::Vector3f& q) const
    {
        const auto i = indexOf(q);
        return packKey(i.x, i.y, i.z);
    }

    /// nullptr when there is no voxel of key `key`.
    Voxel* find(uint64_t key)
    {
        const auto it = voxels_.find(key);
        return it == voxels_.end() ? nullptr : &it->second;
    }
    const Voxel* find(uint64_t key) const
    {
        const auto it = voxels_.find(key);
        return it == voxels_.end() ? nullptr : &it->second;
    }
    /// Adds an empty voxel of key `key` (which must not be in the map) and files it in its block.
    Voxel& insert(uint64_t key);
    /// Removes the voxel of key `key` from the map and its block (nothing when absent).
    void erase(uint64_t key);
    /// Empties the map; later keys are of voxels of `voxel_size_m`.
    void reset(double voxel_size_m);

    size_t size() const { return voxels_.size(); }
    const Voxels& voxels() const { return voxels_; }
    /// The voxels by block key; the pointers give write access to the voxels (see-through
    /// counts), the lists themselves change only through insert() and erase().
    const Blocks& blocks() const { return blocks_; }

    /// The voxels with at least `min_points_per_voxel` points and not changed, sorted by key:
    /// centroid and mean colour (rounded, clamped to 0..255).
    core::MapPoints points(int min_points_per_voxel) const;

   private:
    double voxel_size_m_;
    Voxels voxels_;
    Blocks blocks_;
};
}  // namespace dekf::mapping::detail
