#pragma once
/// \file VoxelMap.h
/// The voxel map of the static map: accumulated depth points per voxel (centroid, colour,
/// count, change-detection counters), filed by block of 16^3 voxels (a hash map of blocks, each
/// with its voxel list and, when not sparse, a dense index), so that a lookup touches one small
/// hash map and one block, and the see-through test visits only the blocks in view.
/// Internal to dekf_static_map.

#include <dekf/core/Stages.h>

#include <Eigen/Core>
#include <cmath>
#include <cstdint>
#include <deque>
#include <memory>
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

/// Voxels along each axis of a block, and in a block.
constexpr int kBlockSide = 1 << kBlockShift;
constexpr int kBlockVoxels = kBlockSide * kBlockSide * kBlockSide;

/// The position of the voxel of key `key` inside its block (x in the high bits, as packKey):
/// 0 .. kBlockVoxels - 1. The key offset is a multiple of the block side, so the low bits of the
/// offset indices are those of the indices.
inline uint16_t localOf(uint64_t key)
{
    constexpr uint64_t m = kBlockSide - 1;
    return static_cast<uint16_t>((((key >> (2 * kKeyBits)) & m) << (2 * kBlockShift)) |
                                 (((key >> kKeyBits) & m) << kBlockShift) | (key & m));
}

/// The key of the voxel at position `local` (localOf) of the block of key `block` (blockOf).
inline uint64_t voxelKey(uint64_t block, uint16_t local)
{
    const VoxelIndex b = unpackKey(block);
    constexpr int m = kBlockSide - 1;
    return packKey(b.x * kBlockSide + ((local >> (2 * kBlockShift)) & m),
                   b.y * kBlockSide + ((local >> kBlockShift) & m), b.z * kBlockSide + (local & m));
}

/// The voxels of one block: a list (what the see-through test walks) and, once the block holds
/// kDenseFrom voxels, a dense index of the list by position in the block. A sparse block is
/// searched along its positions, a short contiguous array.
struct VoxelBlock
{
    /// Blocks with fewer voxels have no dense index: a plane through a block fills about
    /// kBlockSide^2 voxels, stray points a few. Bounds the index to 8 KiB per 64 voxels.
    static constexpr size_t kDenseFrom = 64;

    std::vector<Voxel*> voxels;        ///< the block's voxels, in no particular order
    std::vector<uint16_t> local;       ///< localOf of voxels[i]
    std::unique_ptr<uint16_t[]> slot;  ///< by local position: index in voxels + 1, 0 when none

    size_t size() const { return voxels.size(); }
    /// The index in `voxels` of the voxel at position `l`, or -1.
    int indexOf(uint16_t l) const
    {
        if (slot) return static_cast<int>(slot[l]) - 1;
        for (size_t i = 0; i < local.size(); ++i)
            if (local[i] == l) return static_cast<int>(i);
        return -1;
    }
};

/// The voxels by block. Voxel addresses are stable until the voxel is erased (the blocks and
/// callers hold pointers to them); insert() and erase() keep the block lists and indices
/// consistent. A lookup is the block's (a small hash map that stays in cache) and then its index,
/// instead of a hash map node per voxel.
class VoxelMap
{
   public:
    using Blocks = std::unordered_map<uint64_t, VoxelBlock>;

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

    /// nullptr when there is no voxel of key `key`. The non-const lookup remembers the last block
    /// (consecutive lookups of a keyframe's points mostly stay in one block).
    Voxel* find(uint64_t key)
    {
        const uint64_t bk = blockOf(key);
        if (bk != last_block_key_)
        {
            const auto it = blocks_.find(bk);
            if (it == blocks_.end()) return nullptr;
            last_block_key_ = bk;
            last_block_ = &it->second;
        }
        const int i = last_block_->indexOf(localOf(key));
        return i < 0 ? nullptr : last_block_->voxels[static_cast<size_t>(i)];
    }
    const Voxel* find(uint64_t key) const
    {
        const auto it = blocks_.find(blockOf(key));
        if (it == blocks_.end()) return nullptr;
        const int i = it->second.indexOf(localOf(key));
        return i < 0 ? nullptr : it->second.voxels[static_cast<size_t>(i)];
    }
    /// Adds an empty voxel of key `key` (which must not be in the map) and files it in its block.
    Voxel& insert(uint64_t key);
    /// Removes the voxel of key `key` from the map and its block (nothing when absent).
    void erase(uint64_t key);
    /// Empties the map; later keys are of voxels of `voxel_size_m`.
    void reset(double voxel_size_m);

    size_t size() const { return size_; }
    /// Calls f(key, voxel) for every voxel, block by block (no particular order).
    template <class F>
    void forEach(F&& f) const
    {
        for (const auto& [bk, b] : blocks_)
            for (size_t i = 0; i < b.size(); ++i)
                f(voxelKey(bk, b.local[i]), static_cast<const Voxel&>(*b.voxels[i]));
    }
    /// The blocks by block key; their pointers give write access to the voxels (see-through
    /// counts), the lists themselves change only through insert() and erase(). A block stays
    /// (empty) when its last voxel is erased.
    const Blocks& blocks() const { return blocks_; }

    /// The voxels with at least `min_points_per_voxel` points and not changed, sorted by key:
    /// centroid and mean colour (rounded, clamped to 0..255).
    core::MapPoints points(int min_points_per_voxel) const;

   private:
    double voxel_size_m_;
    Blocks blocks_;
    std::deque<Voxel> pool_;    ///< the voxels; a deque keeps addresses on growth
    std::vector<Voxel*> free_;  ///< erased voxels of pool_, reused first
    size_t size_ = 0;
    uint64_t last_block_key_ = ~uint64_t(0);  ///< packKey never sets bit 63
    VoxelBlock* last_block_ = nullptr;
};
}  // namespace dekf::mapping::detail
