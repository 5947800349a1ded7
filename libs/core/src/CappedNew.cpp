// dekf's operator new (AllocationLimit.h) compiled into an executable, for programs whose
// libraries put libstdc++ before libdekf_core (the libFuzzer targets): an executable's
// definition comes first in the symbol lookup whatever the library order.
#include <dekf/core/AllocationLimit.h>

void* operator new(std::size_t n)
{
    return dekf::core::cappedNew(n);
}
void* operator new(std::size_t n, std::align_val_t al)
{
    return dekf::core::cappedNewAligned(n, al);
}
