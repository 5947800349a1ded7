#include <dekf/core/AllocationLimit.h>

#include <cstdlib>
#include <new>

namespace
{
// initial-exec: dekf_core is loaded with the program (plugins link it, they do not bring it).
__attribute__((tls_model("initial-exec"))) thread_local std::size_t t_limit = 0;
__attribute__((tls_model("initial-exec"))) thread_local std::size_t t_refused = 0;
__attribute__((tls_model("initial-exec"))) thread_local std::size_t t_refusals = 0;
}  // namespace

namespace dekf::core
{
ScopedAllocationLimit::ScopedAllocationLimit(std::size_t bytes) : previous_(t_limit)
{
    t_limit = bytes;
}
ScopedAllocationLimit::~ScopedAllocationLimit()
{
    t_limit = previous_;
}
std::size_t allocationLimit()
{
    return t_limit;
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

// The replaceable global allocation function. The array and nothrow forms of libstdc++ call
// this one; the matching deallocation functions stay the library's (free).
__attribute__((visibility("default"))) void* operator new(std::size_t n)
{
    if (t_limit != 0 && n > t_limit)
    {
        t_refused = n;
        ++t_refusals;
        throw std::bad_alloc();
    }
    for (;;)
    {
        if (void* p = std::malloc(n ? n : 1)) return p;
        std::new_handler h = std::get_new_handler();
        if (!h) throw std::bad_alloc();
        h();
    }
}
