#!/usr/bin/env bash
# Runs dekf's multi-threaded tests under ThreadSanitizer (issue 15, item 3):
#  - the static map's worker thread ([mapping] async): StaticMap.Worker*;
#  - the RGB-D frontend's read-ahead thread, and `describe` called from another thread while it
#    reads on (the backend's appearance test): RgbdFrontendSim.*.
#   bash scripts/tsan.sh            build in build-tsan (RelWithDebInfo, -fsanitize=thread), run
# A report fails the run (halt_on_error). MRPT, OpenCV and PCL are not instrumented: races
# inside them are not seen, and scripts/tsan.supp lists the reports that are theirs. Not part
# of CI (a TSan build of these tests takes about 10 minutes on 2 cores).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${DEKF_TSAN_BUILD_DIR:-$root/build-tsan}"
# OpenCV's parallel_for_ runs on Debian's TBB, which is not instrumented: TSan cannot see its
# synchronisation and reports the loop body's std::function as a race. One OpenCV thread here
# (the tests under TSan set frontend.threads = 1 or leave it at 0); dekf's own threads (the
# read-ahead, the describe caller, the map worker) are what is checked.
export OPENCV_FOR_THREADS_NUM=1
export TSAN_OPTIONS="suppressions=$root/scripts/tsan.supp halt_on_error=1 second_deadlock_stack=1 ${TSAN_OPTIONS:-}"
flags="-fsanitize=thread"
cmake -S "$root" -B "$build" -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_FLAGS="$flags" \
  -DCMAKE_EXE_LINKER_FLAGS="$flags" -DCMAKE_SHARED_LINKER_FLAGS="$flags" \
  -DCMAKE_MODULE_LINKER_FLAGS="$flags" -DDEKF_BUILD_BENCH=OFF > /dev/null
cmake --build "$build" --target test_static_map test_frontend_rgbd -j "${DEKF_JOBS:-2}"
"$build/bin/test_static_map" --gtest_filter='StaticMap.Worker*'
# DeterministicAndRegistered compares against frontend.threads = 2, which sets OpenCV's threads.
"$build/bin/test_frontend_rgbd" --gtest_filter='RgbdFrontendSim.*:-RgbdFrontendSim.DeterministicAndRegistered'
echo "tsan: no report"
