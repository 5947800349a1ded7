#!/usr/bin/env bash
# The main job on a built-in default: installs what is missing, builds, simulates the paper's
# 2D world (config/paper.ini: 35 landmarks, two loops, 4 landmarks moved between the loops),
# runs dekf-slam with the proposed method and with plain EKF SLAM, and prints where the outputs are.
# Usage: bash scripts/demo.sh [OUT_DIR]   (default: out/demo)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${DEKF_BUILD_DIR:-$root/build}"
out="${1:-$root/out/demo}"
bash "$root/scripts/build.sh"
bin="$build/bin"
mkdir -p "$out"
"$bin/dekf-simulate" --config "$root/config/paper.ini" --out "$out/paper.rawlog" --seed 1
for policy in dynamic naive; do
  "$bin/dekf-slam" --config "$root/config/paper.ini" --rawlog "$out/paper.rawlog" \
    --out "$out/$policy" --set backend.policy=$policy --quiet
done
python3 - "$out" <<'PY' 2>/dev/null || true
import json, sys
out = sys.argv[1]
print("\n| policy | robot error [m] | ATE [m] | landmark error [m] | ingoing P/R | outgoing P/R |")
print("|---|---|---|---|---|---|")
for p in ("dynamic", "naive"):
    s = json.load(open(f"{out}/{p}/summary.json"))
    f = lambda k: "n/a" if s.get(k) is None else f"{s[k]:.2f}"
    print(f"| {p} | {f('robot_error_mean_m')} | {f('ate_rmse_m')} | {f('landmark_error_mean_m')} | "
          f"{f('ingoing_precision')}/{f('ingoing_recall')} | {f('outgoing_precision')}/{f('outgoing_recall')} |")
PY
echo
echo "Outputs in $out:"
echo "  paper.rawlog (+ paper.gt.tum, paper.gt_landmarks.csv, paper.gt_moves.csv)"
echo "  dynamic/ and naive/: trajectory.tum, landmarks.csv, events.csv, summary.json, map_topdown.png"
echo "The full Monte Carlo study: $bin/dekf-experiment --config config/paper.ini --out out/study"
