#!/usr/bin/env bash
# Fuzzes dekf's input readers with libFuzzer (issue 15, item 2).
#   bash scripts/fuzz.sh [MINUTES] [TARGET...]   default 6 minutes of CPU shared by the targets
#                                               (default all: fuzz_rawlog fuzz_config
#                                               fuzz_ground_truth fuzz_tum_lists)
# Builds test/fuzz with clang-14 and sanitizers in build-fuzz/{ub,asan} (or $DEKF_FUZZ_BUILD_DIR), makes
# seed corpora from the synthetic rawlogs, configs and ground truth (the main build's
# dekf-simulate; scripts/build.sh first when it is missing), runs each target for its share and
# prints a table (executions, corpus, crashes). Findings (crash-*, timeout-*, oom-*) are kept in
# build-fuzz/fuzz/artifacts/; exit status 1 when there is one. Not part of CI.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
minutes="${1:-6}"
shift || true
build="${DEKF_FUZZ_BUILD_DIR:-$root/build-fuzz}"
main_build="${DEKF_BUILD_DIR:-$root/build}"
bash "$root/scripts/install-deps.sh" clang-14 libclang-rt-14-dev

targets=(fuzz_rawlog fuzz_config fuzz_ground_truth fuzz_tum_lists)
if [ $# -gt 0 ]; then
  for t in "$@"; do
    case " ${targets[*]} " in *" $t "*) ;; *) echo "fuzz.sh: unknown target '$t' (${targets[*]})" >&2; exit 2 ;; esac
  done
  targets=("$@")
fi
# fuzz_rawlog runs with UBSan only: under ASan its operator new replaces dekf's, whose cap on one
# allocation while a record is decoded (core/AllocationLimit.h) is part of what is fuzzed
# (MRPT's deserialisers size vectors from the stream; ASan reports any huge request as fatal).
# The text readers run with ASan and UBSan.
declare -A variant=([fuzz_rawlog]=ub [fuzz_config]=asan [fuzz_ground_truth]=asan [fuzz_tum_lists]=asan)
declare -A sanitizers=([ub]="undefined" [asan]="address,undefined")
mkdir -p "$build"
for v in ub asan; do
  dir="$build/$v"
  need=0
  for t in "${targets[@]}"; do [ "${variant[$t]}" = "$v" ] && need=1; done
  [ "$need" -eq 1 ] || continue
  flags="-fsanitize=${sanitizers[$v]} -fno-sanitize-recover=undefined -fsanitize=fuzzer-no-link -g -O1"
  cmake -S "$root" -B "$dir" -DCMAKE_BUILD_TYPE=RelWithDebInfo \
    -DCMAKE_C_COMPILER=clang-14 -DCMAKE_CXX_COMPILER=clang++-14 \
    -DDEKF_FUZZ=ON -DDEKF_BUILD_TESTS=OFF -DDEKF_BUILD_BENCH=OFF \
    -DCMAKE_C_FLAGS="$flags" -DCMAKE_CXX_FLAGS="$flags" \
    -DCMAKE_SHARED_LINKER_FLAGS="-fsanitize=${sanitizers[$v]}" > "$dir.cmake.log" 2>&1 ||
    { cat "$dir.cmake.log"; exit 1; }
  these=()
  for t in "${targets[@]}"; do [ "${variant[$t]}" = "$v" ] && these+=("$t"); done
  cmake --build "$dir" --target "${these[@]}" -j "${DEKF_JOBS:-2}" > "$dir.build.log" 2>&1 ||
    { tail -50 "$dir.build.log"; exit 1; }
done

if [ ! -x "$main_build/bin/dekf-simulate" ]; then bash "$root/scripts/build.sh"; fi
work="$build/fuzz"
mkdir -p "$work/artifacts"
seeds="$work/seeds"
rm -rf "$seeds"
mkdir -p "$seeds"/{fuzz_rawlog,fuzz_config,fuzz_ground_truth,fuzz_tum_lists}
"$main_build/bin/dekf-simulate" --config "$root/config/paper.ini" --out "$seeds/small.rawlog" \
  --set vehicle.loops=2 --set moves.moved_count=2 --quiet
gzip -dc < "$seeds/small.rawlog" > "$seeds/plain.rawlog"
# Rawlogs: the plain stream's first records, a gz one, a record cut in two.
for n in 600 4096 30000; do head -c "$n" "$seeds/plain.rawlog" > "$seeds/fuzz_rawlog/plain_$n"; done
head -c 20000 "$seeds/small.rawlog" > "$seeds/fuzz_rawlog/gz_20000"
# Configs: every shipped INI, then a NUL and two overrides.
for f in "$root"/config/*.ini; do
  { cat "$f"; printf '\0backend.policy=gated\nfrontend.max_range_m=5\n'; } > "$seeds/fuzz_config/$(basename "$f")"
done
# Ground truth: the simulator's three files, then a simul-landmarks pair (NUL separated).
{
  head -c 4000 "$seeds/small.gt.tum"; printf '\0'
  cat "$seeds/small.gt_landmarks.csv"; printf '\0'
  cat "$seeds/small.gt_moves.csv"; printf '\0'
  printf '0 0 0 0 0 0\n0.1 0 0 0.01 0 0\n'; printf '\0'
  printf '1 2 0 0 1 5\n3 4 0 0 1 6\n'
} > "$seeds/fuzz_ground_truth/sim"

# TUM lists: the benchmark's header, lines with CR, a comment, and a folder name first.
printf 'rgbd_dataset_freiburg1_desk\n# color images\n# timestamp filename\n1305031452.791720 rgb/1305031452.791720.png\n1305031452.823674 rgb/1305031452.823674.png\r\n' \
  > "$seeds/fuzz_tum_lists/rgb"
printf '# depth maps\n1305031452.791720 depth/1305031452.791720.png\n  \t\n1e308 d.png\n' > "$seeds/fuzz_tum_lists/depth"
export ASAN_OPTIONS="allocator_may_return_null=1:max_allocation_size_mb=512:detect_leaks=0:${ASAN_OPTIONS:-}"
export UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1:${UBSAN_OPTIONS:-}"
share=$(( minutes * 60 / ${#targets[@]} ))
printf '| target | seconds | executions | corpus | findings |\n|---|---:|---:|---:|---:|\n' > "$work/report.md"
status=0
stamp="$work/run.stamp"  # findings of this run: artifacts newer than it
touch "$stamp"
for t in "${targets[@]}"; do
  corpus="$work/corpus/$t"
  mkdir -p "$corpus"
  log="$work/$t.log"
  "$build/${variant[$t]}/bin/$t" "$corpus" "$seeds/$t" -max_total_time="$share" -timeout=30 -rss_limit_mb=4096 \
    -max_len=65536 -print_final_stats=1 -artifact_prefix="$work/artifacts/$t-" > "$log" 2>&1 || true
  execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo 0)
  size=$(find "$corpus" -type f | wc -l)
  found=$(find "$work/artifacts" -name "$t-*" -type f -newer "$stamp" | wc -l)
  [ "$found" -eq 0 ] || status=1
  printf '| %s | %s | %s | %s | %s |\n' "$t" "$share" "${execs:-0}" "$size" "$found" >> "$work/report.md"
done
cat "$work/report.md"
[ "$status" -eq 0 ] || echo "fuzz.sh: findings (newer than $stamp) in $work/artifacts (reproduce: $build/<ub|asan>/bin/<target> FILE)"
exit "$status"
