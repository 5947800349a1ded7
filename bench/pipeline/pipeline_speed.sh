#!/usr/bin/env bash
# Speed and memory of the whole RGB-D pipeline (issues 5, 16), from dekf-slam's own timing
# report (summary.json: fps, stage_times, stage_budgets against [budget], peak_rss_mb).
#   bash bench/pipeline/pipeline_speed.sh [OUT_DIR]            VGA room, 648 frames (rgbd_room.ini)
#   DEKF_LONG_FRAMES=10000 bash bench/pipeline/pipeline_speed.sh  adds a long run for the memory bound
# Every run also samples dekf-slam's VmRSS (/proc/PID/status) every DEKF_RSS_INTERVAL_S seconds
# (default 2) into RUN.rss.csv beside the run folder (t_s,rss_mb) and prints the RSS at 10, 50, 90
# and 100 % of the run's wall time, so a bounded memory shows as a flat curve, not only a peak.
# DEKF_SLAM_SET="--set section.key=value ..." passes overrides to both dekf-slam runs.
# Needs a build (scripts/build.sh). Rawlogs are large (about 1 MB per VGA frame): OUT_DIR needs space.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
bin="${DEKF_BUILD_DIR:-$root/build}/bin"
out="${1:-$root/out/bench_pipeline}"
mkdir -p "$out"

slam() {  # $1 = rawlog, $2 = run folder; dekf-slam with its VmRSS sampled into $2.rss.csv
  local csv="$2.rss.csv" t0 pid rc=0 rss
  echo "t_s,rss_mb" > "$csv"
  t0=$(date +%s.%N)
  "$bin/dekf-slam" --config "$root/config/rgbd.ini" --rawlog "$1" --out "$2" --quiet "${@:3}" &
  pid=$!
  while kill -0 "$pid" 2>/dev/null; do
    rss=$(awk '/^VmRSS:/ {print $2}' "/proc/$pid/status" 2>/dev/null || true)
    [[ -n "$rss" ]] && awk -v t0="$t0" -v t1="$(date +%s.%N)" -v kb="$rss" \
      'BEGIN {printf "%.1f,%.1f\n", t1 - t0, kb / 1024}' >> "$csv"
    sleep "${DEKF_RSS_INTERVAL_S:-2}"
  done
  wait "$pid" || rc=$?
  if (( rc != 0 )); then echo "dekf-slam failed ($rc) on $1" >&2; return "$rc"; fi
}

report() {  # $1 = run folder
  python3 - "$1" <<'PY'
import json, sys
s = json.load(open(sys.argv[1] + "/summary.json"))
st = s.get("stage_times", {})
print(f"{sys.argv[1]}: {s['frames']} frames, {s['fps']:.1f} fps, peak RSS {s.get('peak_rss_mb', float('nan')):.0f} MB")
n = max(s["frames"], 1)
for k in ("ingest_s", "features_s", "visual_odometry_s", "association_s", "filter_s", "mapping_s", "mapping_worker_s", "export_s"):
    if k in st:
        print(f"  {k[:-2]:<12} {st[k]:8.2f} s  {1e3 * st[k] / n:7.2f} ms/frame")
sb = s.get("stage_budgets", {})
if sb:
    print("  against [budget] (ms; per frame, the worker per keyframe):")
    for k, e in sb.items():
        print(f"    {k[:-3] if k.endswith('_ms') else k:<32} {e['measured_ms']:8.2f} / {e['budget_ms']:6.1f}"
              f"  {'within' if e['within'] else 'OVER'}")
mc = s.get("mapping_counters", {})
if "keyframes" in mc:
    print(f"  mapping: {mc['keyframes']} keyframes of {s['frames']} frames; worker sub-stages (wall ms per keyframe): " +
          ", ".join(f"{k[:-2]} {1e3 * v / max(mc['keyframes'], 1):.1f}"
                    for k, v in s.get("mapping_stage_times", {}).items()
                    if k.startswith("map_") and k not in ("map_worker_cpu_s", "map_queue_wait_s")))
lm = {k: s[k] for k in ("landmarks_static", "landmarks_dynamic", "landmarks_created",
                         "landmarks_pruned", "landmarks_evicted", "events") if k in s}
cs = s.get("covariance_sizes", {})
if "static_landmarks" in cs:
    lm["in_main_filter"] = cs["static_landmarks"]
    lm["main_covariance_side"] = cs.get("main_covariance_side")
if lm:
    print("  " + ", ".join(f"{k} {v}" for k, v in lm.items()))
try:
    rows = [tuple(map(float, l.split(","))) for l in open(sys.argv[1] + ".rss.csv").read().split()[1:]]
except OSError:
    rows = []
if rows:
    T = rows[-1][0]
    at = lambda f: next(r for r in rows if r[0] >= f * T - 1e-9)
    print("  RSS over the run (wall time): " + ", ".join(
        f"{int(100 * f)} % ({at(f)[0]:.0f} s) {at(f)[1]:.0f} MB" for f in (0.1, 0.5, 0.9, 1.0)) +
        f"; max sampled {max(r[1] for r in rows):.0f} MB; {len(rows)} samples in {sys.argv[1]}.rss.csv")
PY
}

if [[ ! -f "$out/room/room.rawlog" ]]; then
  "$bin/dekf-simulate" --config "$root/config/sim/rgbd_room.ini" --out "$out/room/room.rawlog" --seed 1 --quiet
fi
slam "$out/room/room.rawlog" "$out/room/dynamic" ${DEKF_SLAM_SET:-}
report "$out/room/dynamic"

if [[ -n "${DEKF_LONG_FRAMES:-}" ]]; then
  # The demo room's path driven for many laps at QVGA (the same code path; smaller files).
  laps=$(( (DEKF_LONG_FRAMES + 103) / 104 ))
  if [[ ! -f "$out/long/room.rawlog" ]]; then
    "$bin/dekf-simulate" --config "$root/config/sim/rgbd_test.ini" --out "$out/long/room.rawlog" \
      --seed 1 --set robot.laps=$laps --set output.write_labels=false --quiet
  fi
  slam "$out/long/room.rawlog" "$out/long/dynamic" ${DEKF_SLAM_SET:-}
  report "$out/long/dynamic"
fi
