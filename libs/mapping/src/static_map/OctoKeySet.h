/// \file OctoKeySet.h
/// A set of OctoMap keys for the ray insertion of one keyframe: open addressing over the keys
/// packed into 48 bits, in insertion order, with its memory kept from one keyframe to the next.
/// It replaces octomap::KeySet (an unordered_set with one allocation per key), whose
/// allocations took about a third of the mapping worker's time on a VGA room.

#pragma once

#include <octomap/OcTreeKey.h>

#include <cstdint>
#include <vector>

namespace dekf::mapping::detail
{
class OctoKeySet
{
   public:
    OctoKeySet() { slots_.assign(kInitialSlots, kEmpty); }

    /// Inserts `k`; false when it was already there.
    bool insert(const octomap::OcTreeKey& k)
    {
        if (2 * (keys_.size() + 1) > slots_.size()) grow();
        const uint64_t packed = pack(k);
        size_t i = slotOf(packed);
        while (slots_[i] != kEmpty)
        {
            if (slots_[i] == packed) return false;
            i = (i + 1) & (slots_.size() - 1);
        }
        slots_[i] = packed;
        keys_.push_back(k);
        return true;
    }

    bool contains(const octomap::OcTreeKey& k) const
    {
        const uint64_t packed = pack(k);
        for (size_t i = slotOf(packed); slots_[i] != kEmpty; i = (i + 1) & (slots_.size() - 1))
            if (slots_[i] == packed) return true;
        return false;
    }

    /// Empties the set; keeps its memory (the slots of the keys inserted are reset, not all).
    void clear()
    {
        for (const auto& k : keys_)
        {
            size_t i = slotOf(pack(k));
            while (slots_[i] != pack(k)) i = (i + 1) & (slots_.size() - 1);
            slots_[i] = kEmpty;
        }
        keys_.clear();
    }

    /// The keys in the order they were first inserted.
    const std::vector<octomap::OcTreeKey>& keys() const { return keys_; }
    size_t size() const { return keys_.size(); }
    size_t capacity() const { return slots_.size(); }

   private:
    // A packed key is at most 2^48 - 1: all ones never is one.
    static constexpr uint64_t kEmpty = ~uint64_t{0};
    static constexpr size_t kInitialSlots = size_t{1} << 12;

    static uint64_t pack(const octomap::OcTreeKey& k)
    {
        return (uint64_t{k.k[0]} << 32) | (uint64_t{k.k[1]} << 16) | uint64_t{k.k[2]};
    }
    /// Fibonacci hashing: the top bits of the product spread neighbouring keys over the table.
    size_t slotOf(uint64_t packed) const
    {
        return static_cast<size_t>((packed * 0x9E3779B97F4A7C15ull) >> shift_);
    }
    void grow()
    {
        std::vector<uint64_t> old;
        old.swap(slots_);
        slots_.assign(2 * old.size(), kEmpty);
        --shift_;
        for (const auto& k : keys_)
        {
            size_t i = slotOf(pack(k));
            while (slots_[i] != kEmpty) i = (i + 1) & (slots_.size() - 1);
            slots_[i] = pack(k);
        }
    }

    std::vector<uint64_t> slots_;
    std::vector<octomap::OcTreeKey> keys_;
    int shift_ = 64 - 12;  ///< 64 - log2(slots_.size())
};
}  // namespace dekf::mapping::detail
