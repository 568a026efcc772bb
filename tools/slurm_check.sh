#!/usr/bin/env bash
# A real Slurm run of a sweep: starts a one-node cluster on this machine
# (slurmctld + slurmd on localhost, munge with a fresh key, proctrack/linuxproc,
# no cgroups), submits the script `equirl sweep SPEC --slurm` writes for a
# tiny-preset spec of 4 runs, waits for the array, and checks that `equirl
# report` gives the same report.csv as a local `equirl sweep` of the same spec
# (same seeds, same threads: same numbers). Stops the daemons at the end.
#
# Run as root (it installs Debian's slurm-wlm and munge when missing, and runs
# the daemons as root). Skips, saying why, only where the packages cannot be
# installed or the daemons cannot start here; any failure after that fails.
#
#   EQUIRL=target/release/equirl tools/slurm_check.sh
set -euo pipefail
cd "$(dirname "$0")/.."
EQUIRL="$(realpath "${EQUIRL:-target/release/equirl}")"
export EQUIRL
skip() { echo "slurm check SKIPPED: $*"; exit 0; }

if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
  if ! { ${SUDO:-} apt-get install -y -qq slurm-wlm munge >/dev/null 2>&1 ||
         { ${SUDO:-} apt-get update -qq >/dev/null 2>&1 &&
           ${SUDO:-} apt-get install -y -qq slurm-wlm munge >/dev/null 2>&1; }; }; then
    skip "cannot install Debian's slurm-wlm and munge"
  fi
fi

work="$(mktemp -d /tmp/equirl-slurm.XXXXXX)"
chmod 755 "$work"  # the munge user must reach its socket and key
host="$(hostname -s)"
cleanup() {
  for pid in "$work"/slurmd.pid "$work"/slurmctld.pid; do
    [ -f "$pid" ] && kill "$(cat "$pid")" 2>/dev/null || true
  done
  [ -n "${munge_pid:-}" ] && kill "$munge_pid" 2>/dev/null || true
  sleep 1
}
trap cleanup EXIT

# munge: a fresh key, its own socket, run as the munge user.
mkdir -p "$work/munge"
dd if=/dev/urandom bs=1 count=1024 of="$work/munge/munge.key" status=none
chown -R munge:munge "$work/munge"
chmod 700 "$work/munge"
chmod 400 "$work/munge/munge.key"
socket="$work/munge/munge.socket"
runuser -u munge -- munged --key-file="$work/munge/munge.key" --socket="$socket" \
  --pid-file="$work/munge/munged.pid" --log-file="$work/munge/munged.log" \
  --seed-file="$work/munge/munged.seed" --force ||
  skip "munged does not start here: $(tail -2 "$work/munge/munged.log" 2>/dev/null)"
munge_pid="$(cat "$work/munge/munged.pid")"

mkdir -p "$work/state" "$work/spool"
cat > "$work/slurm.conf" <<EOF
ClusterName=equirl
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket=$socket
CredType=cred/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/backfill
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
StateSaveLocation=$work/state
SlurmdSpoolDir=$work/spool
SlurmctldPidFile=$work/slurmctld.pid
SlurmdPidFile=$work/slurmd.pid
SlurmctldLogFile=$work/slurmctld.log
SlurmdLogFile=$work/slurmd.log
ReturnToService=2
MinJobAge=600
NodeName=$host CPUs=$(nproc) State=UNKNOWN
PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP
EOF
export SLURM_CONF="$work/slurm.conf"
slurmctld || skip "slurmctld does not start here: $(tail -3 "$work/slurmctld.log" 2>/dev/null)"
slurmd || skip "slurmd does not start here: $(tail -3 "$work/slurmd.log" 2>/dev/null)"
for _ in $(seq 60); do
  sinfo -h -o %T 2>/dev/null | grep -q idle && break
  sleep 1
done
sinfo -h -o %T | grep -q idle ||
  skip "the node did not come up: $(sinfo 2>&1 | tail -1); $(tail -3 "$work/slurmd.log")"
echo "cluster up: $(sinfo -h -o '%P %a %D %T %c')"

# A tiny-preset spec: drawer opening (BC learns it in a few hundred updates,
# so the compared returns are not all 0) × 1 expert dataset (collected by the first array
# task that needs it; the others wait on its lock) × 2 variants × 2 seeds.
write_spec() {
  cat > "$1" <<EOF
preset = "tiny"
root = "$2"
tasks = ["drawer_opening"]
seeds = [0, 1]
updates = 300
eval_every = 100
eval_episodes = 5
threads = 1

[[datasets]]
kind = "expert"
episodes = [2]

[[variants]]
name = "bc"
algo = "bc"
actor = "cnn"
critic = "cnn"

[[variants]]
name = "iql"
algo = "iql"
actor = "cnn"
critic = "cnn"
EOF
}
write_spec "$work/slurm.toml" "$work/slurm-root"
write_spec "$work/local.toml" "$work/local-root"

"$EQUIRL" sweep "$work/slurm.toml" --slurm "$work/job.sbatch" --slurm-opt time=00:10:00
start=$(date +%s)
job=$(sbatch --parsable "$work/job.sbatch")
echo "submitted array job $job"
while squeue -h -j "$job" 2>/dev/null | grep -q .; do
  if [ $(( $(date +%s) - start )) -gt 600 ]; then
    squeue -j "$job"; tail -20 "$work/slurmctld.log"
    echo "slurm check FAILED: the array did not finish in 600 s"; exit 1
  fi
  sleep 2
done
echo "array states:"
scontrol -o show job "$job" 2>/dev/null | sed -E 's/.*JobId=([0-9]+) ArrayJobId=[0-9]+ ArrayTaskId=([0-9]+).*JobState=([A-Z]+).*ExitCode=([0-9:]+).*/  task \2 (job \1): \3, exit \4/'
if scontrol -o show job "$job" 2>/dev/null | grep -v -q "JobState=COMPLETED"; then
  echo "slurm check FAILED: not every array task completed"
  tail -n 20 "$work"/slurm-root/logs/* 2>/dev/null || true
  exit 1
fi
echo "array finished in $(( $(date +%s) - start )) s"

"$EQUIRL" sweep "$work/local.toml" --quiet >/dev/null
"$EQUIRL" report "$work/slurm-root" >/dev/null
"$EQUIRL" report "$work/local-root" >/dev/null
if ! cmp "$work/slurm-root/report.csv" "$work/local-root/report.csv"; then
  diff "$work/slurm-root/report.csv" "$work/local-root/report.csv" || true
  echo "slurm check FAILED: the Slurm sweep's report differs from the local one's"; exit 1
fi
# The training scalars too, run by run (less the wall-clock columns).
scalars() {
  awk -F, 'NR == 1 { for (i = 1; i <= NF; i++) keep[i] = ($i !~ /^time\//) }
           { line = ""; for (i = 1; i <= NF; i++) if (keep[i]) line = line $i ","; print line }' "$1"
}
runs=0
for m in "$work"/slurm-root/*/*/*/seed-*/metrics.csv; do
  other="$work/local-root/${m#"$work"/slurm-root/}"
  if ! cmp <(scalars "$m") <(scalars "$other"); then
    echo "slurm check FAILED: $m differs from $other"; exit 1
  fi
  runs=$((runs + 1))
done
echo "metrics.csv of all $runs runs equal the local runs' (wall-clock columns aside)"
echo "report.csv of the Slurm sweep equals the local sweep's:"
cut -d, -f1,3,5,8,9,10,11 "$work/slurm-root/report.csv"
echo "slurm check OK"
