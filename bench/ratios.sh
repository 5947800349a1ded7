#!/usr/bin/env bash
# Speed ratios measured side by side in one run (issue 16), from Google Benchmark's JSON:
#   our SURF against ORB and SIFT (detect + describe, 640x480, about 800 keypoints, 1 thread);
#   the `dynamic` policy against `gated` (the fair baseline) and `naive` at 50 to 2000 landmarks
#   (the same 60 steps each).
#   bash bench/ratios.sh [OUT_DIR]      needs a build (scripts/build.sh); about 3 minutes
# Each benchmark is repeated (3 or 5 times, medians); ratios use CPU time of the calling thread,
# which a loaded machine inflates less than wall-clock time. The load average is printed with them.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin="${DEKF_BUILD_DIR:-$root/build}/bin"
out="${1:-$root/out/bench_ratios}"
mkdir -p "$out"
for b in bench_frontend_features bench_ekf; do
  [ -x "$bin/$b" ] || { echo "ratios.sh: $bin/$b is missing (bash scripts/build.sh)" >&2; exit 2; }
done
load0=$(cut -d' ' -f1 /proc/loadavg)
"$bin/bench_frontend_features" --benchmark_filter='^(surf|surf_upright|orb|sift)/detect_describe/threads:1' \
  --benchmark_repetitions=5 --benchmark_report_aggregates_only=true \
  --benchmark_out="$out/features.json" --benchmark_out_format=json > /dev/null
"$bin/bench_ekf" --benchmark_filter='BM_StepMainFilter' --benchmark_report_aggregates_only=true \
  --benchmark_out="$out/ekf.json" --benchmark_out_format=json > /dev/null
load1=$(cut -d' ' -f1 /proc/loadavg)
python3 - "$out" "$load0" "$load1" <<'PY'
import json, re, sys
out, load0, load1 = sys.argv[1:4]
def medians(path):
    r = {}
    for b in json.load(open(path))["benchmarks"]:
        if b.get("aggregate_name") == "median":
            r[b["run_name"]] = (b["real_time"], b["cpu_time"], b.get("used_per_step", float("nan")))
    return r
f = medians(out + "/features.json")
def pick(name):
    for k, v in f.items():
        if k.startswith(name + "/detect_describe/"): return v
    raise SystemExit("ratios.sh: no result for " + name)
print(f"load average {load0} before, {load1} after (2 cores)\n")
print("| detector | detect + describe, wall ms | CPU ms | CPU / ORB |\n|---|---:|---:|---:|")
orb = pick("orb")[1]
for name in ("surf", "surf_upright", "orb", "sift"):
    wall, cpu = pick(name)[:2]
    print(f"| {name} | {wall:.2f} | {cpu:.2f} | {cpu / orb:.2f} |")
e = medians(out + "/ekf.json")
print("\n| landmarks | dynamic CPU ms/step | gated CPU ms/step | naive CPU ms/step | dynamic / gated | dynamic / naive | observations used per step (dynamic, gated, naive) |\n|---:|---:|---:|---:|---:|---:|---|")
sizes = sorted({int(m.group(1)) for k in e for m in [re.match(r"BM_StepMainFilter/\w+/(\d+)", k)] if m})
for n in sizes:
    d = next(v for k, v in e.items() if k.startswith(f"BM_StepMainFilter/dynamic/{n}/"))
    g = next(v for k, v in e.items() if k.startswith(f"BM_StepMainFilter/gated/{n}/"))
    v = next(v for k, v in e.items() if k.startswith(f"BM_StepMainFilter/naive/{n}/"))
    # A policy that used no observation did no filter work: its time is no baseline.
    dg = f"{d[1] / g[1]:.2f}" if g[2] > 0 else "n/a (gated used none)"
    print(f"| {n} | {d[1]:.3f} | {g[1]:.3f} | {v[1]:.3f} | {dg} | {d[1] / v[1]:.2f} | "
          f"{d[2]:.1f}, {g[2]:.1f}, {v[2]:.1f} |")
PY
