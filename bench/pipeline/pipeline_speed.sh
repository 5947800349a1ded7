#!/usr/bin/env bash
# Speed and memory of the whole RGB-D pipeline (issue 5), from dekf-slam's own timing report
# (summary.json: fps, stage_times, peak_rss_mb).
#   bash bench/pipeline/pipeline_speed.sh [OUT_DIR]            VGA room, 648 frames (rgbd_room.ini)
#   DEKF_LONG_FRAMES=10000 bash bench/pipeline/pipeline_speed.sh  adds a long run for the memory bound
# Needs a build (scripts/build.sh). Rawlogs are large (about 1 MB per VGA frame): OUT_DIR needs space.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
bin="${DEKF_BUILD_DIR:-$root/build}/bin"
out="${1:-$root/out/bench_pipeline}"
mkdir -p "$out"

report() {  # $1 = run folder
  python3 - "$1" <<'PY'
import json, sys
s = json.load(open(sys.argv[1] + "/summary.json"))
st = s.get("stage_times", {})
print(f"{sys.argv[1]}: {s['frames']} frames, {s['fps']:.1f} fps, peak RSS {s.get('peak_rss_mb', float('nan')):.0f} MB")
n = max(s["frames"], 1)
for k in ("ingest_s", "features_s", "association_s", "filter_s", "mapping_s", "mapping_worker_s", "export_s"):
    if k in st:
        print(f"  {k[:-2]:<12} {st[k]:8.2f} s  {1e3 * st[k] / n:7.2f} ms/frame")
PY
}

if [[ ! -f "$out/room/room.rawlog" ]]; then
  "$bin/dekf-simulate" --config "$root/config/sim/rgbd_room.ini" --out "$out/room/room.rawlog" --seed 1 --quiet
fi
"$bin/dekf-slam" --config "$root/config/rgbd.ini" --rawlog "$out/room/room.rawlog" \
  --out "$out/room/dynamic" --quiet
report "$out/room/dynamic"

if [[ -n "${DEKF_LONG_FRAMES:-}" ]]; then
  # The demo room's path driven for many laps at QVGA (the same code path; smaller files).
  laps=$(( (DEKF_LONG_FRAMES + 103) / 104 ))
  if [[ ! -f "$out/long/room.rawlog" ]]; then
    "$bin/dekf-simulate" --config "$root/config/sim/rgbd_test.ini" --out "$out/long/room.rawlog" \
      --seed 1 --set robot.laps=$laps --set output.write_labels=false --quiet
  fi
  "$bin/dekf-slam" --config "$root/config/rgbd.ini" --rawlog "$out/long/room.rawlog" \
    --out "$out/long/dynamic" --quiet
  report "$out/long/dynamic"
fi
