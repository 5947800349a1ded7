/// \file RankUpdateAvx2.cpp
/// Eigen's self-adjoint rank update compiled for AVX2 and FMA (RankUpdate.h). This translation
/// unit is the whole of libdekf_backend_avx2.so; its Eigen instantiations are hidden, so that
/// they never stand in for the baseline ones of the other libraries.

#include "RankUpdate.h"

namespace dekf::backend::simd
{
__attribute__((visibility("default"))) void lowerRankUpdateAvx2(double* P, Eigen::Index ld,
                                                                Eigen::Index n, const double* Wt,
                                                                Eigen::Index m, double alpha)
{
    Eigen::Map<Eigen::MatrixXd, 0, Eigen::OuterStride<>> Pm(P, n, n, Eigen::OuterStride<>(ld));
    const Eigen::Map<const Eigen::MatrixXd> W(Wt, m, n);
    Pm.selfadjointView<Eigen::Lower>().rankUpdate(W.transpose(), alpha);
}
}  // namespace dekf::backend::simd
