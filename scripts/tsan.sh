#!/usr/bin/env bash
# Runs dekf's multi-threaded tests under ThreadSanitizer (issue 15, item 3):
#  - the static map's worker thread ([mapping] async): StaticMap.Worker*;
#  - the RGB-D frontend's read-ahead thread, and `describe` called from another thread while it
#    reads on (the backend's appearance test): RgbdFrontendSim.CutRawlog* and .Describe*.
#   bash scripts/tsan.sh            build in build-tsan (RelWithDebInfo, -fsanitize=thread), run
# A report fails the run (halt_on_error). MRPT, OpenCV, TBB and PCL are not instrumented: races
# inside them are not seen, and scripts/tsan.supp lists the reports that are theirs (OpenNI2's
# static initialisation; OpenCV's parallel_for_ body handed to TBB). Not part
# of CI (a TSan build of these tests takes about 10 minutes on 2 cores).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${DEKF_TSAN_BUILD_DIR:-$root/build-tsan}"
export TSAN_OPTIONS="suppressions=$root/scripts/tsan.supp halt_on_error=1 second_deadlock_stack=1 ${TSAN_OPTIONS:-}"
flags="-fsanitize=thread"
cmake -S "$root" -B "$build" -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_FLAGS="$flags" \
  -DCMAKE_EXE_LINKER_FLAGS="$flags" -DCMAKE_SHARED_LINKER_FLAGS="$flags" \
  -DCMAKE_MODULE_LINKER_FLAGS="$flags" -DDEKF_BUILD_BENCH=OFF > /dev/null
cmake --build "$build" --target test_static_map test_frontend_rgbd -j "${DEKF_JOBS:-2}"
"$build/bin/test_static_map" --gtest_filter='StaticMap.Worker*'
# The read-ahead thread (on and off) and describe from another thread meanwhile.
"$build/bin/test_frontend_rgbd" \
  --gtest_filter='RgbdFrontendSim.CutRawlogGivesTheFramesBeforeTheCut:RgbdFrontendSim.DescribeOnAnotherThreadWhileTheNextFramesAreRead'
echo "tsan: no report"
