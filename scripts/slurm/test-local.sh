#!/usr/bin/env bash
# End-to-end test of scripts/slurm/search-array.sh on a single-node Slurm on this machine:
# starts munged, slurmctld and slurmd with a throwaway configuration, submits a 4-trial
# search array on a tiny dataset plus its summarize job, waits, checks the leaderboard and
# stops the daemons. Needs root and Debian's packages:
#
#   apt-get install slurm-wlm munge
#   cargo build --release && scripts/slurm/test-local.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
repo="$(pwd)"
bin="$repo/target/release/roadsense"
[ -x "$bin" ] || { echo "test-local.sh: build first (cargo build --release)" >&2; exit 1; }
for tool in slurmctld slurmd sbatch squeue sinfo munged; do
    command -v "$tool" >/dev/null || { echo "test-local.sh: $tool missing (apt-get install slurm-wlm munge)" >&2; exit 1; }
done
work="$(mktemp -d /tmp/roadsense-slurm.XXXXXX)"
host="$(hostname -s)"
cleanup() {
    [ -f "$work/slurmd.pid" ] && kill "$(cat "$work/slurmd.pid")" 2>/dev/null || true
    [ -f "$work/slurmctld.pid" ] && kill "$(cat "$work/slurmctld.pid")" 2>/dev/null || true
}
trap cleanup EXIT

# munge: one key, one daemon (reused if already running).
if ! pgrep -x munged >/dev/null; then
    mkdir -p /etc/munge /var/lib/munge /var/log/munge /run/munge
    [ -f /etc/munge/munge.key ] || { dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 2>/dev/null; chmod 400 /etc/munge/munge.key; }
    chown -R munge:munge /etc/munge /var/lib/munge /var/log/munge /run/munge 2>/dev/null || true
    munged --force 2>/dev/null || su -s /bin/sh munge -c "munged --force"
fi

export SLURM_CONF="$work/slurm.conf"
mkdir -p "$work/state" "$work/spool"
cat > "$SLURM_CONF" <<CONF
ClusterName=roadsense-test
SlurmctldHost=$host
SlurmUser=root
AuthType=auth/munge
StateSaveLocation=$work/state
SlurmdSpoolDir=$work/spool
SlurmctldPidFile=$work/slurmctld.pid
SlurmdPidFile=$work/slurmd.pid
SlurmctldLogFile=$work/slurmctld.log
SlurmdLogFile=$work/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/backfill
ReturnToService=2
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
NodeName=$host CPUs=$(nproc) State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
slurmctld -f "$SLURM_CONF"
slurmd -f "$SLURM_CONF"
for _ in $(seq 60); do
    sinfo -h -o %T 2>/dev/null | grep -qE "idle|mixed" && break
    sleep 1
done
sinfo

# A tiny dataset, a base train config and a 4-trial search.
cat > "$work/data.json" <<'JSON'
{"input_set": "paper", "window": 16, "stride": 25,
 "scenarios": [{"name": "c60", "runs": 5, "duration_s": 0.6, "speed_kmh": 60}],
 "validation_fraction": 0.2, "test_fraction": 0.2, "seed": 3}
JSON
"$bin" dataset --config "$work/data.json" --out "$work/ds" >/dev/null
cat > "$work/base.json" <<'JSON'
{"dataset": "ds", "checkpoint": "unused", "model": {"inputs": 5, "layers": 1, "hidden": 4},
 "max_epochs": 50, "initial_learning_rate": 0.01, "learning_rate_drop_period_epochs": 20,
 "learning_rate_drop_factor": 0.5, "mini_batch_size": 16, "seed": 1}
JSON
cat > "$work/search.json" <<'JSON'
{"base": "base.json", "trials": 4, "seed": 9,
 "space": {"initial_learning_rate": {"type": "log-uniform", "min": 0.001, "max": 0.02},
           "hidden": {"type": "choice", "values": [3, 5]}},
 "budget": {"max_epochs": 3}}
JSON
ROADSENSE_BIN="$bin" scripts/slurm/search-array.sh "$work/search.json" "$work/out"
for _ in $(seq 300); do
    [ -z "$(squeue -h 2>/dev/null)" ] && break
    sleep 1
done
[ -z "$(squeue -h)" ] || { echo "test-local.sh: jobs still queued after 300 s" >&2; squeue; exit 1; }
rows=$(($(wc -l < "$work/out/leaderboard.csv") - 1))
if [ "$rows" -ne 4 ]; then
    echo "test-local.sh: leaderboard has $rows trials, expected 4" >&2
    cat "$work/out/slurm/"*.out >&2 || true
    exit 1
fi
cat "$work/out/leaderboard.md"
echo "test-local.sh: ok — 4 trials ran as a Slurm array, summary in $work/out"
