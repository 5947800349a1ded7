#include <dekf/core/Simd.h>

#include <cstdlib>
#include <cstring>

namespace dekf::core
{
bool simdAllowed()
{
    static const bool allowed = []
    {
        const char* env = std::getenv("DEKF_SIMD");
        return !(env != nullptr && std::strcmp(env, "0") == 0);
    }();
    return allowed;
}
}  // namespace dekf::core
