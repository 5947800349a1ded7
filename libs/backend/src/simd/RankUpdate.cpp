#include "RankUpdate.h"

#include <dekf/core/Simd.h>

#include <atomic>

namespace dekf::backend::simd
{
namespace
{
bool cpuHasAvx2Fma()
{
#if defined(DEKF_HAVE_AVX2_RANK_UPDATE) && defined(__GNUC__)
    return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
#else
    return false;
#endif
}

/// Starts as what the CPU has, unless DEKF_SIMD=0 (core::simdAllowed).
std::atomic<bool>& choice()
{
    static std::atomic<bool> on{cpuHasAvx2Fma() && core::simdAllowed()};
    return on;
}
}  // namespace

bool rankUpdateSimd()
{
    return choice().load(std::memory_order_relaxed);
}

bool setRankUpdateSimd(bool enabled)
{
    return choice().exchange(enabled && cpuHasAvx2Fma());
}

void lowerRankUpdate(Eigen::Block<Eigen::MatrixXd> P, const Eigen::MatrixXd& Wt, double alpha)
{
#ifdef DEKF_HAVE_AVX2_RANK_UPDATE
    if (rankUpdateSimd())
    {
        lowerRankUpdateAvx2(P.data(), P.outerStride(), P.rows(), Wt.data(), Wt.rows(), alpha);
        return;
    }
#endif
    P.selfadjointView<Eigen::Lower>().rankUpdate(Wt.transpose(), alpha);
}
}  // namespace dekf::backend::simd
