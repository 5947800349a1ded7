#!/usr/bin/env bash
# The test command: installs what is missing, builds, and runs every ctest.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${DEKF_BUILD_DIR:-$root/build}"
DEKF_CMAKE_ARGS="${DEKF_CMAKE_ARGS:-} -DDEKF_WERROR=ON" bash "$root/scripts/build.sh"
cd "$build"
ctest --output-on-failure -j "${DEKF_JOBS:-2}" "$@"
