#pragma once
/// \file AllocationLimit.h
/// A cap on single allocations while untrusted input is decoded. MRPT's deserialisers size a
/// string or vector from the stream before reading it, so one corrupt length field asks for up
/// to 4 GiB (measured: a 4-byte flip in a gz rawlog made the reader touch 20 GiB in 250 s).
/// Within a ScopedAllocationLimit, an operator new above the limit on the same thread throws
/// std::bad_alloc, which the reader reports as a corrupt record. dekf_core replaces the global
/// operator new(size_t) for this (the default's behaviour otherwise: malloc, or bad_alloc).

#include <cstddef>
#include <new>

namespace dekf::core
{
/// Against the sum of a ScopedAllocationLimit, each allocation counts as at least this much: a
/// container that grows by small pieces is stopped after total / 4 KiB of them. Found by
/// scripts/fuzz.sh: a deque sized from a corrupt count made 2 M allocations of 512 bytes before
/// a 1 GiB sum stopped it, 3 s per attempt.
constexpr std::size_t kMinChargeBytes = 4096;

class ScopedAllocationLimit
{
   public:
    /// Caps single allocations on this thread at `bytes` and their sum (frees not counted; each
    /// at least kMinChargeBytes) at `total_bytes` (0: no cap on the sum) until destruction (nested:
    /// the innermost holds). The sum catches containers that grow by small pieces (a std::deque
    /// sized from a corrupt count allocates 512-byte chunks: measured 7 GiB on a 20 kB fuzz input).
    explicit ScopedAllocationLimit(std::size_t bytes, std::size_t total_bytes = 0);
    ~ScopedAllocationLimit();
    ScopedAllocationLimit(const ScopedAllocationLimit&) = delete;
    ScopedAllocationLimit& operator=(const ScopedAllocationLimit&) = delete;

   private:
    std::size_t previous_, previous_total_, previous_used_;
};

/// This thread's caps and sum, to be put back by hand where a ScopedAllocationLimit's destructor
/// cannot run (RawlogReader's recovery from a fault inside MRPT, by siglongjmp).
struct AllocationLimitState
{
    std::size_t limit = 0, total = 0, used = 0;
};
AllocationLimitState allocationLimitState();
void restoreAllocationLimitState(const AllocationLimitState& s);

/// The cap in force on this thread (0: none).
std::size_t allocationLimit();
/// operator new under the cap (what dekf's replacement operator new calls).
void* cappedNew(std::size_t n);
void* cappedNewAligned(std::size_t n, std::align_val_t al);

/// Whether the process's operator new is dekf's, so that the cap holds. It is not in a build
/// with AddressSanitizer, whose allocator replaces it (scripts/sanitize.sh): the tests of the
/// cap skip themselves then.
bool allocationCapInEffect();

/// All that was charged on this thread under any ScopedAllocationLimit so far (each allocation
/// as against the sum: at least kMinChargeBytes; never reset). 0 where the cap is not in
/// effect (allocationCapInEffect).
std::size_t chargedBytes();
/// Allocations refused on this thread so far, and the size of the last one.
std::size_t allocationsRefused();
std::size_t lastRefusedAllocation();

}  // namespace dekf::core
