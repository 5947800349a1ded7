#!/usr/bin/env bash
# Side-by-side comparison of dekf-slam with MRPT's kf-slam (mrpt-apps) on static 2D
# range-bearing worlds with landmark IDs simulated by MRPT's simul-landmarks.
#
#   bash bench/kfslam/compare.sh [OUTDIR]
#
# Needs: the project built (build/bin/dekf-slam or $DEKF_BUILD_DIR/bin/dekf-slam), the Debian
# packages mrpt-apps (kf-slam, simul-landmarks) and libmrpt-dev (for the small kfslam_dump
# helper compiled here with g++), python3. Deterministic data (fixed random_seed); the timing
# is the minimum of REPEATS runs (default 3, env REPEATS); env SEEDS (default "1 2 3 4 5",
# "" to skip) adds accuracy-only runs of each scenario with other seeds. Env SCENARIOS
# (default "small large") picks bench/kfslam/sim_<name>.ini. Prints a markdown table and
# writes it to OUTDIR/comparison.md (default OUTDIR: <build>/kfslam_compare). ~1.5 min.
# See docs/kfslam_comparison.md for the method.
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
BUILD="${DEKF_BUILD_DIR:-$ROOT/build}"
DEKF="$BUILD/bin/dekf-slam"
DEKF_CONFIG="${DEKF_CONFIG:-$ROOT/config/range_bearing_2d.ini}"
OUT="${1:-$BUILD/kfslam_compare}"
REPEATS="${REPEATS:-3}"
SCENARIOS="${SCENARIOS:-small large}"
# Extra random seeds per scenario, accuracy only (no timing repeats); SEEDS="" to skip.
SEEDS="${SEEDS-1 2 3 4 5}"

die() { echo "compare.sh: $*" >&2; exit 1; }
[ -x "$DEKF" ] || die "dekf-slam not found at $DEKF (build the project or set DEKF_BUILD_DIR)"
for t in kf-slam simul-landmarks g++ python3; do
    command -v "$t" >/dev/null || die "$t not found (apt-get install mrpt-apps libmrpt-dev g++ python3)"
done
mkdir -p "$OUT"
OUT="$(cd "$OUT" && pwd)"

# --- helper: reads kf-slam's final 3D scene (landmark means) and the rawlog's landmark IDs ---
DUMP="$OUT/kfslam_dump"
if [ ! -x "$DUMP" ] || [ "$HERE/kfslam_dump.cpp" -nt "$DUMP" ]; then
    INC=()
    for d in /usr/include/mrpt/*/include; do INC+=("-I$d"); done
    g++ -std=c++17 -O1 "${INC[@]}" -I/usr/include/eigen3 "$HERE/kfslam_dump.cpp" -o "$DUMP" \
        -lmrpt-opengl -lmrpt-obs -lmrpt-serialization -lmrpt-io -lmrpt-poses -lmrpt-math \
        -lmrpt-system -lmrpt-core -lmrpt-rtti -lmrpt-containers -lmrpt-img \
        || die "could not compile kfslam_dump.cpp (is libmrpt-dev installed?)"
fi

now_ns() { date +%s%N; }

# run_timed LOGFILE TIMEFILE cmd... : append the wall time (ns) of one run to TIMEFILE.
run_timed() {
    local log="$1" tf="$2"; shift 2
    local t0 t1
    t0=$(now_ns)
    "$@" < /dev/null > "$log" 2>&1 || { tail -20 "$log" >&2; die "failed: $*"; }
    t1=$(now_ns)
    echo $((t1 - t0)) >> "$tf"
}

# kf-slam INI for one rawlog: fill the placeholders of kfslam.ini.
kf_ini() {  # DIR NAME NSTEPS OUTDIR
    local dir="$1" name="$2" n="$3" kout="$4"
    local freq=$((n - 2)); [ "$freq" -ge 1 ] || freq=1
    sed -e "s#@OUT_DIR@#$kout#" \
        -e "s#@GT_LANDMARKS@#$dir/$name.rawlog_ground_truth.txt#" \
        -e "s#@GT_PATH@#$dir/$name.rawlog_ground_truth_robot_path.txt#" \
        -e "s#@LOG_FREQ@#$freq#" "$HERE/kfslam.ini" > "$dir/kfslam_$(basename "$kout").ini"
    echo "$dir/kfslam_$(basename "$kout").ini"
}

# run_scenario SIM_INI DIR SEED REPEATS: simulate, run both tools REPEATS times (timed), dump.
# SEED "" keeps the INI's random_seed. REPEATS 0 = one untimed run (accuracy only).
run_scenario() {
    local SIM="$1" D="$2" SEED="$3" REP="$4"
    rm -rf "$D"; mkdir -p "$D"
    if [ -n "$SEED" ]; then
        sed -e "s/^random_seed *=.*/random_seed = $SEED/" "$SIM" > "$D/sim.ini"
    else
        cp "$SIM" "$D/sim.ini"
    fi
    local N NAME
    N=$(sed -n 's/^nSteps *= *\([0-9]*\).*/\1/p' "$D/sim.ini")
    NAME=$(sed -n 's/^outFile *= *\([^ ;]*\)\.rawlog.*/\1/p' "$D/sim.ini")
    echo "$NAME" > "$D/name.txt"
    (cd "$D" && simul-landmarks sim.ini < /dev/null > sim.log 2>&1) || die "simul-landmarks failed ($D/sim.log)"
    local KINI KINI0
    KINI=$(kf_ini "$D" "$NAME" "$N" "$D/kfslam")
    if [ "$REP" -gt 0 ]; then
        # A 2-step rawlog of the same world, to measure start-up/shut-down cost.
        mkdir -p "$D/startup"
        sed -e 's/^nSteps *=.*/nSteps = 2/' "$D/sim.ini" > "$D/startup/sim.ini"
        (cd "$D/startup" && simul-landmarks sim.ini < /dev/null > sim.log 2>&1) || die "simul-landmarks failed"
        KINI0=$(kf_ini "$D/startup" "$NAME" 2 "$D/startup/kfslam")
    fi
    local r
    for r in $(seq "$(( REP > 0 ? REP : 1 ))"); do
        run_timed "$D/kfslam.log" "$D/kfslam_wall_ns.txt" kf-slam "$KINI" "$D/$NAME.rawlog"
        rm -rf "$D/dekf"
        run_timed "$D/dekf.log" "$D/dekf_wall_ns.txt" \
            "$DEKF" --config "$DEKF_CONFIG" --rawlog "$D/$NAME.rawlog" --out "$D/dekf" --quiet
        [ "$REP" -gt 0 ] || continue
        run_timed "$D/startup/kfslam.log" "$D/kfslam_startup_wall_ns.txt" \
            kf-slam "$KINI0" "$D/startup/$NAME.rawlog"
        rm -rf "$D/startup/dekf"
        run_timed "$D/startup/dekf.log" "$D/dekf_startup_wall_ns.txt" \
            "$DEKF" --config "$DEKF_CONFIG" --rawlog "$D/startup/$NAME.rawlog" --out "$D/startup/dekf" --quiet
    done
    [ "$REP" -gt 0 ] || rm -f "$D"/*_wall_ns.txt
    # kf-slam's estimates: landmark means from its last 3D scene, IDs from the rawlog.
    "$DUMP" scene "$(ls "$D/kfslam"/kf_state_*.3Dscene | sort | tail -1)" > "$D/kfslam_landmarks.txt"
    "$DUMP" ids "$D/$NAME.rawlog" > "$D/rawlog_ids.txt"
}

SEED_DIRS=()
for S in $SCENARIOS; do
    SIM="$HERE/sim_$S.ini"
    [ -f "$SIM" ] || die "no scenario file $SIM"
    echo "[$S] simulate, kf-slam x$REPEATS, dekf-slam x$REPEATS (+ start-up runs) ..." >&2
    run_scenario "$SIM" "$OUT/$S" "" "$REPEATS"
    for seed in $SEEDS; do
        echo "[$S] accuracy only, random_seed = $seed ..." >&2
        run_scenario "$SIM" "$OUT/seeds/$S-$seed" "$seed" 0
        SEED_DIRS+=("seeds/$S-$seed")
    done
done

python3 "$HERE/evaluate.py" "$OUT" $SCENARIOS ${SEED_DIRS[@]+--seeds "${SEED_DIRS[@]}"} | tee "$OUT/comparison.md"
