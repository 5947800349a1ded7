#!/usr/bin/env bash
# Installs what is missing, then configures and builds dekf into build/ (or $DEKF_BUILD_DIR).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${DEKF_BUILD_DIR:-$root/build}"
bash "$root/scripts/install-deps.sh"
cmake -S "$root" -B "$build" -DCMAKE_BUILD_TYPE=Release ${DEKF_CMAKE_ARGS:-}
# Two parallel jobs: PCL-heavy translation units take about 1 GB each.
cmake --build "$build" -j "${DEKF_JOBS:-2}"
