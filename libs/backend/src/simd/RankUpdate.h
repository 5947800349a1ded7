#pragma once
/// \file RankUpdate.h
/// The main filter's covariance update P -= W W^T (lower triangle), the largest cost of a
/// filter step with hundreds of landmarks (issue 16: 8.6 ms for n = 1200, m = 108 with x86-64's
/// baseline SSE2, 3.5 ms with AVX2 and FMA). The AVX2 build of Eigen's kernel lives in its own
/// library, libdekf_backend_avx2.so, compiled with -mavx2 -mfma and hidden symbols, and is
/// called only on CPUs that have both, chosen once at run time. The two paths sum in different
/// orders, so their results differ in the last bits: the same input gives the same output on
/// one machine, and DEKF_SIMD=0 in the environment forces the baseline path everywhere.

#include <Eigen/Core>

namespace dekf::backend::simd
{
/// P(lower) += alpha * Wt^T Wt (Wt: m x n), with the AVX2 path when rankUpdateSimd().
void lowerRankUpdate(Eigen::Block<Eigen::MatrixXd> P, const Eigen::MatrixXd& Wt, double alpha);

/// The same for P n x n column-major with leading dimension ld, only for CPUs with AVX2 and FMA
/// (in libdekf_backend_avx2.so; lowerRankUpdate checks).
void lowerRankUpdateAvx2(double* P, Eigen::Index ld, Eigen::Index n, const double* Wt,
                         Eigen::Index m, double alpha);

/// True when the AVX2 path is in use: the CPU has AVX2 and FMA, DEKF_SIMD is not 0, and
/// setRankUpdateSimd did not turn it off.
bool rankUpdateSimd();
/// Turns the AVX2 path on (when the CPU has it) or off, for tests and benchmarks; returns
/// whether it was on.
bool setRankUpdateSimd(bool enabled);
}  // namespace dekf::backend::simd
