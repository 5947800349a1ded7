#!/usr/bin/env bash
# Issue 15, item 5: dekf's Slurm submission on a real single-node Slurm (Debian's slurm-wlm and
# munge, started on this machine by scripts/slurm/local-cluster.sh; nothing is mocked).
#   bash scripts/slurm/test.sh
# Installs slurm-wlm and munge when missing, builds dekf when build/ has no apps, then checks:
#  1. dekf-slam --batch-slurm over 3 rawlogs, one cut short (partial) and one not a rawlog
#     (error): the merged batch_summary.csv and .md equal those of a local --jobs 2 batch (but
#     the out_dir, fps and wall_s columns), every run's outputs are byte-identical, and the
#     exit status is the same;
#  2. a task cancelled before it ran gives a "not_run" row and merge exit status 1;
#  3. dekf-experiment --slurm in seed blocks: results.csv equals the local study's (but
#     runtime_s) and report.md too (but its timing sentence).
# Needs root (Slurm's daemons). Exit status 0 when every check passes. Run by .ci/run.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
build="${DEKF_BUILD_DIR:-$root/build}"
if [ "$(id -u)" -ne 0 ]; then
  echo "slurm test: skipped: needs root to start Slurm's daemons (see scripts/slurm/local-cluster.sh)"
  exit 0
fi
t_start=$(date +%s)
bash "$root/scripts/install-deps.sh" slurm-wlm munge
[ -x "$build/bin/dekf-slam" ] && [ -x "$build/bin/dekf-experiment" ] || bash "$root/scripts/build.sh"
bin="$build/bin"

work="$(mktemp -d /tmp/dekf-slurm-test.XXXXXX)"
cluster="$work/cluster"
keep=1  # the work folder stays for a look when a check fails
cleanup() {
  bash "$root/scripts/slurm/local-cluster.sh" stop "$cluster" || true
  cd /
  [ "$keep" -eq 1 ] || rm -rf "$work"
}
trap cleanup EXIT
bash "$root/scripts/slurm/local-cluster.sh" start "$cluster"
export SLURM_CONF="$cluster/slurm.conf"

failures=0
check() {  # check NAME COMMAND...: runs the command, says PASS or FAIL
  local name="$1"; shift
  if "$@"; then echo "slurm test: PASS: $name"; else echo "slurm test: FAIL: $name"; failures=$((failures + 1)); fi
}

cd "$work"
mkdir -p in
cfg="$root/config/paper.ini"
for s in 1 2; do
  "$bin/dekf-simulate" --config "$cfg" --out "in/run$s.rawlog" --set simulation.seed=$s \
    --set vehicle.loops=2 --set moves.moved_count=2 --quiet
done
# A recording cut at 60 % (partial input) and a file that is no rawlog (error).
size=$(stat -c %s in/run2.rawlog)
head -c $((size * 6 / 10)) in/run2.rawlog > in/run3_cut.rawlog
echo "not a rawlog" > in/run4_bad.rawlog
printf 'in/run1.rawlog\nin/run2.rawlog\nin/run3_cut.rawlog\nin/run4_bad.rawlog\n' > batch.list

# 1. The batch, locally and on Slurm.
set +e
"$bin/dekf-slam" --config "$cfg" --rawlog-list batch.list --out local --jobs 2 --quiet 2> local.err
local_rc=$?
"$bin/dekf-slam" --config "$cfg" --rawlog-list batch.list --out slurm --batch-slurm \
  --slurm-cpus 1 --slurm-mem 2G --slurm-time 10:00 --slurm-max-parallel 2 --slurm-wait --quiet \
  > slurm.out 2> slurm.err
slurm_rc=$?
set -e
cat slurm.out
table() {  # the CSV without out_dir, fps and wall_s; the Markdown without fps
  cut -d, -f1,3,4,6-13,15- "$1/batch_summary.csv"
  awk -F'|' 'BEGIN { OFS = "|" } /^\|/ { $5 = ""; print }' "$1/batch_summary.md"
}
check "batch exit status equal (local $local_rc, Slurm $slurm_rc)" test "$local_rc" -eq "$slurm_rc"
check "batch exit status 1 (a run failed)" test "$slurm_rc" -eq 1
check "merged table equals the local one" diff <(table local) <(table slurm)
check "statuses ok, ok, partial, error" \
  test "$(cut -d, -f3 slurm/batch_summary.csv | tail -n +2 | tr '\n' ' ')" = "ok ok partial error "
same_outputs() {
  local f
  for f in local/run*/*; do
    case "$(basename "$f")" in
      summary.json|config_effective.ini|batch_row|*.png|*.gp) continue ;;  # paths, timings
    esac
    cmp -s "$f" "slurm/${f#local/}" || { echo "differs: $f"; return 1; }
  done
}
check "every run's outputs byte-identical" same_outputs
check "one log per task and one merge log" test "$(ls slurm/slurm/task_*.log | wc -l)" -eq 4 -a \
  "$(ls slurm/slurm/merge_*.log | wc -l)" -eq 1

# 2. A task cancelled before it runs: its row is not_run and the merge exits with 1.
"$bin/dekf-slam" --config "$cfg" --rawlog in/run1.rawlog --rawlog in/run2.rawlog --out held \
  --batch-slurm --slurm-arg=--hold > held.out
array=$(sed -n 's/.*job array \([0-9]*\).*/\1/p' held.out)
merge=$(sed -n 's/.*merge job \([0-9]*\).*/\1/p' held.out)
scancel "${array}_1"
scontrol release "$array"
scontrol release "$merge"
for _ in $(seq 600); do
  [ -z "$(squeue -h -j "$merge" 2>/dev/null)" ] && break
  sleep 0.2
done
check "cancelled task: row not_run" \
  test "$(cut -d, -f3 held/batch_summary.csv | tail -n +2 | tr '\n' ' ')" = "ok not_run "
check "cancelled task: the merge says so" grep -q "1 without a row" held/slurm/merge_"$merge".log

# 3. The 2-D study in seed blocks.
study=(--config "$cfg" --set experiment.seeds=5 --set experiment.moved_counts=0,4 \
  --set vehicle.loops=2 --quiet)
"$bin/dekf-experiment" "${study[@]}" --out study_local
set +e
"$bin/dekf-experiment" "${study[@]}" --out study_slurm --slurm --block-seeds 2 --slurm-wait > study.out
study_rc=$?
set -e
check "study merge exit status 0" test "$study_rc" -eq 0
check "study: results.csv equal (but runtime_s)" \
  diff <(cut -d, -f1-4,6- study_local/results.csv) <(cut -d, -f1-4,6- study_slurm/results.csv)
check "study: report.md equal (but its timing sentence)" \
  diff <(grep -v ' runs in ' study_local/report.md) <(grep -v ' runs in ' study_slurm/report.md)
check "study: 3 seed blocks" test "$(ls study_slurm/blocks/ | wc -l)" -eq 3

echo "slurm test: $failures failures, $(( $(date +%s) - t_start )) s (work folder $work)"
[ "$failures" -eq 0 ] || exit 1
keep=0
