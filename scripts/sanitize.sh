#!/usr/bin/env bash
# Builds dekf with AddressSanitizer and UndefinedBehaviorSanitizer and runs ctest (issue 15, item 3).
#   bash scripts/sanitize.sh                 every test
#   bash scripts/sanitize.sh -L unit         ctest arguments are passed on (here: the unit label)
# Build folder: build-asan (or $DEKF_ASAN_BUILD_DIR); GCC, RelWithDebInfo. Any sanitizer report
# fails the test it occurs in: UBSan does not recover, ASan halts, LeakSanitizer is on with the
# suppressions in scripts/lsan.supp (leaks inside the uninstrumented system libraries only).
# dekf's own operator new (the allocation cap of core/AllocationLimit.h) gives way to ASan's; the
# tests of the cap skip themselves then and say so.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${DEKF_ASAN_BUILD_DIR:-$root/build-asan}"
bash "$root/scripts/install-deps.sh"
# Without -Werror: GCC 12 warns wrongly (maybe-uninitialized) in libstdc++ with the sanitizers;
# the warning policy is the normal build's.
# EIGEN_MALLOC_ALREADY_ALIGNED=1: Eigen turns it off under ASan (__SANITIZE_ADDRESS__), which
# makes dekf's Eigen allocation functions differ from those of the uninstrumented MRPT libraries
# (an exported inline aligned_malloc from libmrpt-vision, freed by the "handmade" aligned_free:
# measured as heap-buffer-overflow in VisualOdometry::estimate). Kept as the system libraries
# were built.
flags="-fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer -DEIGEN_MALLOC_ALREADY_ALIGNED=1"
cmake -S "$root" -B "$build" -DCMAKE_BUILD_TYPE=RelWithDebInfo -DDEKF_WERROR=OFF -DDEKF_BUILD_BENCH=OFF \
  -DCMAKE_C_FLAGS="$flags" -DCMAKE_CXX_FLAGS="$flags" -DCMAKE_EXE_LINKER_FLAGS="$flags" \
  -DCMAKE_SHARED_LINKER_FLAGS="$flags" -DCMAKE_MODULE_LINKER_FLAGS="$flags" > /dev/null
cmake --build "$build" -j "${DEKF_JOBS:-2}"
export ASAN_OPTIONS="halt_on_error=1:detect_leaks=1:strict_string_checks=1:detect_stack_use_after_return=0:${ASAN_OPTIONS:-}"
export LSAN_OPTIONS="suppressions=$root/scripts/lsan.supp:print_suppressions=0:${LSAN_OPTIONS:-}"
export UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1:${UBSAN_OPTIONS:-}"
cd "$build"
ctest --output-on-failure -j "${DEKF_JOBS:-2}" "$@"
