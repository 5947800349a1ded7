#!/usr/bin/env bash
# A private single-node Slurm cluster on this machine, for scripts/slurm/test.sh and for trying
# dekf's Slurm submission (issue 15, item 5) without a real cluster.
#   bash scripts/slurm/local-cluster.sh start DIR    munged, slurmctld and slurmd with DIR/slurm.conf
#   bash scripts/slurm/local-cluster.sh stop DIR
# Then: export SLURM_CONF=DIR/slurm.conf (sbatch, squeue, sinfo use it).
# Needs root (the daemons run as root, in DIR only: /etc/slurm and /etc/munge are not touched),
# Debian's slurm-wlm and munge (scripts/install-deps.sh slurm-wlm munge), and free TCP ports
# (the first free pair from DEKF_SLURM_PORT on, default 16817).
set -euo pipefail
cmd="${1:-}"
dir="${2:-}"
[ -n "$cmd" ] && [ -n "$dir" ] || { echo "usage: $0 start|stop DIR" >&2; exit 2; }

stop() {
  for pidfile in "$dir/slurmd.pid" "$dir/slurmctld.pid" "$dir/munge/munged.pid"; do
    if [ -s "$pidfile" ]; then
      pid=$(cat "$pidfile")
      kill "$pid" 2>/dev/null || true
      for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
      kill -9 "$pid" 2>/dev/null || true
      rm -f "$pidfile"
    fi
  done
}

case "$cmd" in
  stop) stop; exit 0 ;;
  start) ;;
  *) echo "local-cluster: unknown command '$cmd' (start or stop)" >&2; exit 2 ;;
esac

[ "$(id -u)" -eq 0 ] || { echo "local-cluster: needs root (Slurm's daemons)" >&2; exit 1; }
for b in munged slurmctld slurmd sbatch; do
  command -v "$b" > /dev/null || { echo "local-cluster: $b not found (install slurm-wlm and munge)" >&2; exit 1; }
done
mkdir -p "$dir"/{munge,state,spool,log}
dir="$(cd "$dir" && pwd)"
chmod 755 "$dir"
chmod 711 "$dir/munge"
# A key of this cluster's own.
[ -s "$dir/munge/munge.key" ] || { head -c 1024 /dev/urandom > "$dir/munge/munge.key"; chmod 600 "$dir/munge/munge.key"; }
munged --force --socket="$dir/munge/socket" --key-file="$dir/munge/munge.key" \
  --pid-file="$dir/munge/munged.pid" --log-file="$dir/munge/munged.log" --seed-file="$dir/munge/seed"

# The first pair of free ports from DEKF_SLURM_PORT (default 16817) on.
port="${DEKF_SLURM_PORT:-16817}"
listening="$(ss -Hltn 2>/dev/null | awk '{ n = split($4, a, ":"); print a[n] }')"
while printf '%s\n' "$listening" | grep -qx -e "$port" -e "$((port + 1))"; do port=$((port + 2)); done
host="$(hostname -s)"
cpus="$(nproc)"
mem_mb=$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 * 9 / 10 ))
cat > "$dir/slurm.conf" <<CONF
# Written by scripts/slurm/local-cluster.sh: one node, this machine.
ClusterName=dekf-local
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$dir/munge/socket
SlurmctldPort=$port
SlurmdPort=$((port + 1))
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
SchedulerType=sched/backfill
SchedulerParameters=bf_interval=1
ReturnToService=2
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
KillWait=5
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$mem_mb State=UNKNOWN
PartitionName=local Nodes=ALL Default=YES MaxTime=INFINITE State=UP
CONF
export SLURM_CONF="$dir/slurm.conf"
slurmctld -f "$SLURM_CONF"
slurmd -f "$SLURM_CONF" -N "$host"
for _ in $(seq 100); do
  if sinfo -h -o '%t' 2>/dev/null | grep -qx idle; then
    echo "local-cluster: up ($cpus CPUs, $mem_mb MB; SLURM_CONF=$SLURM_CONF)"
    exit 0
  fi
  sleep 0.2
done
echo "local-cluster: the node did not become idle; logs in $dir/log" >&2
tail -n 20 "$dir"/log/*.log >&2 || true
stop
exit 1
