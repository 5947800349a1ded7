#pragma once
/// \file Simd.h
/// One switch for dekf's own run-time dispatched kernels (the SURF kernels of the frontend, the
/// main filter's covariance update of the backend): `DEKF_SIMD=0` in the environment makes them
/// all run their x86-64 baseline form, as on a CPU without AVX2. Libraries that dispatch by
/// themselves (OpenCV: OPENCV_CPU_DISABLE; glibc: GLIBC_TUNABLES) have their own switches.

namespace dekf::core
{
/// False when the environment has DEKF_SIMD=0 (read once, on the first call); true otherwise.
/// A kernel runs its SIMD form only when this is true and the CPU has what it needs.
bool simdAllowed();
}  // namespace dekf::core
