// Issue 15: the cap on single allocations while untrusted input is decoded (AllocationLimit.h).
#include <dekf/core/AllocationLimit.h>
#include <gtest/gtest.h>

#include <new>
#include <thread>
#include <vector>

namespace
{
struct alignas(64) Wide
{
    double v[8];
};

/// Allocates `n` elements and reads one through a volatile, so that the allocation cannot be
/// elided by the optimiser.
template <typename T>
void allocate(size_t n)
{
    std::vector<T> v(n);
    volatile const void* p = &v.back();
    (void)p;
}
}  // namespace

TEST(AllocationLimit, RefusesLargerAllocationsInsideTheScopeOnly)
{
#if defined(__SANITIZE_ADDRESS__)
    GTEST_SKIP() << "AddressSanitizer's operator new replaces dekf's: the cap does not hold";
#endif
    ASSERT_TRUE(dekf::core::allocationCapInEffect()) << "dekf's operator new is not this process's";
    const size_t refused0 = dekf::core::allocationsRefused();
    {
        const dekf::core::ScopedAllocationLimit cap(1 << 20);
        EXPECT_EQ(dekf::core::allocationLimit(), size_t{1} << 20);
        EXPECT_NO_THROW(allocate<char>(1 << 19));
        EXPECT_THROW(allocate<char>(2 << 20), std::bad_alloc);
        EXPECT_EQ(dekf::core::lastRefusedAllocation(), size_t{2} << 20);
        // The over-aligned form (MRPT's Eigen members) is capped too.
        EXPECT_THROW(allocate<Wide>(1 << 16), std::bad_alloc);
        EXPECT_THROW(allocate<double>(1 << 20), std::bad_alloc);
        {
            const dekf::core::ScopedAllocationLimit inner(1 << 10);  // nested: innermost holds
            EXPECT_THROW(allocate<char>(4 << 10), std::bad_alloc);
        }
        EXPECT_NO_THROW(allocate<char>(4 << 10));
        // Per thread: another thread is not capped.
        bool other_ok = false;
        std::thread t(
            [&]
            {
                allocate<char>(8 << 20);
                other_ok = true;
            });
        t.join();
        EXPECT_TRUE(other_ok);
    }
    EXPECT_EQ(dekf::core::allocationLimit(), 0u);
    EXPECT_EQ(dekf::core::allocationsRefused(), refused0 + 4);
    EXPECT_NO_THROW(allocate<Wide>(1 << 16));
    EXPECT_NO_THROW(allocate<char>(8 << 20));
}

// The cap on a scope's sum: frees do not give it back, and each allocation counts as at least
// kMinChargeBytes, so small pieces (a deque sized from a corrupt count) are stopped early.
TEST(AllocationLimit, SumCountsEachAllocationAsAtLeastFourKiB)
{
#if defined(__SANITIZE_ADDRESS__)
    GTEST_SKIP() << "AddressSanitizer's operator new replaces dekf's: the cap does not hold";
#endif
    ASSERT_TRUE(dekf::core::allocationCapInEffect());
    const size_t total = size_t{64} << 20;
    size_t small = 0;
    {
        const dekf::core::ScopedAllocationLimit cap(1 << 20, total);
        try
        {
            for (;; ++small) allocate<char>(16);
        }
        catch (const std::bad_alloc&)
        {
        }
    }
    EXPECT_EQ(small, total / dekf::core::kMinChargeBytes);
    size_t large = 0;
    {
        const dekf::core::ScopedAllocationLimit cap(1 << 20, total);
        try
        {
            for (;; ++large) allocate<char>(1 << 20);
        }
        catch (const std::bad_alloc&)
        {
        }
    }
    EXPECT_EQ(large, 64u);
    // Outside the scopes nothing is capped.
    EXPECT_NO_THROW(for (int i = 0; i < 100000; ++i) allocate<char>(16));
}

TEST(AllocationLimit, ChargedBytesCountEveryChargeUnderAnyScopeAndAreNeverReset)
{
#if defined(__SANITIZE_ADDRESS__)
    GTEST_SKIP() << "AddressSanitizer's operator new replaces dekf's: nothing is charged";
#endif
    ASSERT_TRUE(dekf::core::allocationCapInEffect()) << "dekf's operator new is not this process's";
    const size_t c0 = dekf::core::chargedBytes();
    allocate<char>(1 << 20);  // outside any scope: not charged
    EXPECT_EQ(dekf::core::chargedBytes(), c0);
    {
        const dekf::core::ScopedAllocationLimit cap(8 << 20, 64 << 20);
        allocate<char>(1 << 20);
        allocate<char>(16);  // charged as kMinChargeBytes
    }
    const size_t c1 = dekf::core::chargedBytes();
    EXPECT_EQ(c1 - c0, (size_t{1} << 20) + dekf::core::kMinChargeBytes);
    {
        const dekf::core::ScopedAllocationLimit cap(8 << 20);  // a new scope: the sum restarts
        allocate<char>(2 << 20);
    }
    EXPECT_EQ(dekf::core::chargedBytes() - c1, size_t{2} << 20);  // the count goes on
}
