#!/usr/bin/env bash
# The main job on a built-in default: installs what is missing, builds, simulates the default
# RGB-D demo scene (config/sim/rgbd_demo.ini: a 5 m x 4 m textured room seen at VGA over two
# laps; a table and a crate are moved and a wall panel is removed while the camera looks
# elsewhere), runs the RGB-D pipeline (config/rgbd.ini) with the proposed method and with the
# baselines (gated: EKF SLAM with the same association and chi-square gate, no state analysis;
# as_new and ignore: the paper's other policies), and prints a comparison and where the outputs
# are. The paper's 2-D world compares against its "traditional EKF SLAM" (naive).
# Usage: bash scripts/demo.sh [OUT_DIR]   (default: out/demo; about 220 MB)
#        DEKF_DEMO=paper bash scripts/demo.sh   the paper's 2-D landmark world instead
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${DEKF_BUILD_DIR:-$root/build}"
out="${1:-$root/out/demo}"
bash "$root/scripts/build.sh"
bin="$build/bin"
mkdir -p "$out"
if [[ "${DEKF_DEMO:-rgbd}" == paper ]]; then
  cfg_sim="$root/config/paper.ini"; cfg="$root/config/paper.ini"; rawlog="$out/paper.rawlog"
  policies="dynamic naive"
else
  cfg_sim="$root/config/sim/rgbd_demo.ini"; cfg="$root/config/rgbd.ini"; rawlog="$out/room.rawlog"
  policies="dynamic gated as_new ignore"
fi
"$bin/dekf-simulate" --config "$cfg_sim" --out "$rawlog" --seed 1 --quiet
for policy in $policies; do
  "$bin/dekf-slam" --config "$cfg" --rawlog "$rawlog" --out "$out/$policy" \
    --set backend.policy=$policy --quiet
done
python3 - "$out" $policies <<'PY' 2>/dev/null || true
import json, sys
out = sys.argv[1]
print("\n| policy | ATE [m] | landmark error [m] | map contamination | ingoing P/R | outgoing P/R | fps |")
print("|---|---|---|---|---|---|---|")
for p in sys.argv[2:]:
    s = json.load(open(f"{out}/{p}/summary.json"))
    f = lambda k, d=3: "n/a" if s.get(k) is None else f"{s[k]:.{d}f}"
    print(f"| {p} | {f('ate_rmse_m')} | {f('landmark_error_mean_m')} | {f('map_contamination', 4)} | "
          f"{f('ingoing_precision', 2)}/{f('ingoing_recall', 2)} | {f('outgoing_precision', 2)}/{f('outgoing_recall', 2)} | {f('fps', 1)} |")
PY
echo
echo "Outputs in $out:"
echo "  $(basename "$rawlog") and its ground truth beside it"
echo "  $(echo $policies | sed 's| |/, |g')/: trajectory.tum, landmarks.csv, events.csv, steps.csv, summary.json,"
echo "  map_static.{pcd,ply,bt,ot}, render_topdown.png, render_3d.png, plot_error.png, plot_states.png"
