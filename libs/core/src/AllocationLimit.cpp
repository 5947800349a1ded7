#include <dekf/core/AllocationLimit.h>

#include <cstdlib>
#include <new>

namespace
{
// initial-exec: dekf_core is loaded with the program (plugins link it, they do not bring it).
__attribute__((tls_model("initial-exec"))) thread_local std::size_t t_limit = 0;
__attribute__((tls_model("initial-exec"))) thread_local std::size_t t_total = 0;    // cap on sum
__attribute__((tls_model("initial-exec"))) thread_local std::size_t t_used = 0;     // sum so far
__attribute__((tls_model("initial-exec"))) thread_local std::size_t t_charged = 0;  // never reset
__attribute__((tls_model("initial-exec"))) thread_local std::size_t t_refused = 0;
__attribute__((tls_model("initial-exec"))) thread_local std::size_t t_refusals = 0;
}  // namespace

namespace dekf::core
{
ScopedAllocationLimit::ScopedAllocationLimit(std::size_t bytes, std::size_t total_bytes)
    : previous_(t_limit), previous_total_(t_total), previous_used_(t_used)
{
    t_limit = bytes;
    t_total = total_bytes;
    t_used = 0;
}
ScopedAllocationLimit::~ScopedAllocationLimit()
{
    t_limit = previous_;
    t_total = previous_total_;
    t_used = previous_used_;
}
AllocationLimitState allocationLimitState()
{
    return {t_limit, t_total, t_used};
}
void restoreAllocationLimitState(const AllocationLimitState& s)
{
    t_limit = s.limit;
    t_total = s.total;
    t_used = s.used;
}
std::size_t allocationLimit()
{
    return t_limit;
}
bool allocationCapInEffect()
{
    static const bool in_effect = []
    {
        const ScopedAllocationLimit cap(16);
        try
        {
            // Through a volatile pointer: the call may not be elided.
            void* (*volatile allocate)(std::size_t) = &::operator new;
            void* p = allocate(4096);
            ::operator delete(p);
            return false;
        }
        catch (const std::bad_alloc&)
        {
            return true;
        }
    }();
    return in_effect;
}

std::size_t chargedBytes()
{
    return t_charged;
}
std::size_t allocationsRefused()
{
    return t_refusals;
}
std::size_t lastRefusedAllocation()
{
    return t_refused;
}
}  // namespace dekf::core

namespace
{
/// Counts `n` against this thread's caps, or refuses it (std::bad_alloc).
void charge(std::size_t n)
{
    if (t_limit == 0) return;
    const std::size_t cost = n < dekf::core::kMinChargeBytes ? dekf::core::kMinChargeBytes : n;
    if (n > t_limit || (t_total != 0 && t_used + cost > t_total))
    {
        t_refused = n;
        ++t_refusals;
        throw std::bad_alloc();
    }
    t_used += cost;
    t_charged += cost;
}
}  // namespace

namespace dekf::core
{
void* cappedNew(std::size_t n)
{
    charge(n);
    for (;;)
    {
        if (void* p = std::malloc(n ? n : 1)) return p;
        std::new_handler h = std::get_new_handler();
        if (!h) throw std::bad_alloc();
        h();
    }
}

void* cappedNewAligned(std::size_t n, std::align_val_t al)
{
    charge(n);
    const auto a = static_cast<std::size_t>(al);
    const std::size_t size = ((n ? n : 1) + a - 1) / a * a;  // aligned_alloc: a multiple of a
    for (;;)
    {
        if (void* p = std::aligned_alloc(a, size)) return p;
        std::new_handler h = std::get_new_handler();
        if (!h) throw std::bad_alloc();
        h();
    }
}
}  // namespace dekf::core

// The replaceable global allocation functions, in the library: they are the process's when
// libdekf_core comes before libstdc++ in the program's libraries (dekf's apps and tests; an
// executable that links libstdc++ first, as clang's libFuzzer runtime makes it, compiles
// CappedNew.cpp in instead). The array and nothrow forms of libstdc++ call these; the
// deallocation functions stay the library's (free; aligned_alloc's memory is freed with free).
__attribute__((visibility("default"))) void* operator new(std::size_t n)
{
    return dekf::core::cappedNew(n);
}
// Over-aligned types (Eigen's fixed-size members, e.g. MRPT's bearing-range measurements).
__attribute__((visibility("default"))) void* operator new(std::size_t n, std::align_val_t al)
{
    return dekf::core::cappedNewAligned(n, al);
}
