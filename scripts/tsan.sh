#!/usr/bin/env bash
# Runs the mapping worker-thread tests ([mapping] async) under ThreadSanitizer.
#   bash scripts/tsan.sh            build in build-tsan (RelWithDebInfo, -fsanitize=thread), run
# Not part of CI (a TSan build of the mapping library takes several minutes on 2 cores).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${DEKF_TSAN_BUILD_DIR:-$root/build-tsan}"
export TSAN_OPTIONS="suppressions=$root/scripts/tsan.supp ${TSAN_OPTIONS:-}"
flags="-fsanitize=thread"
cmake -S "$root" -B "$build" -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_FLAGS="$flags" \
  -DCMAKE_EXE_LINKER_FLAGS="$flags" -DCMAKE_SHARED_LINKER_FLAGS="$flags" > /dev/null
cmake --build "$build" --target test_static_map -j "${DEKF_JOBS:-2}"
"$build/bin/test_static_map" --gtest_filter='StaticMap.Worker*'
