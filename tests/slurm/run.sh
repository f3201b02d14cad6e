#!/usr/bin/env bash
# The cluster path on a real Slurm: a single-node cluster on this machine (munged,
# slurmctld and slurmd on loopback, in a temporary folder), a 4-task Sim-RGBD
# generation array written by `simgen slurm`, one task killed mid-scene and
# resubmitted, and a 2-task `bench run --shard auto` array. Checks that the dataset is
# the bytes of a single-process run of the same arguments and that the merged bench
# estimates and summary are a single-process bench's. Stops every daemon it started.
#
# usage: tests/slurm/run.sh BIN_DIR   (the folder holding simgen and bench)
# needs: root, Debian's slurm-wlm and munge (slurmctld, slurmd, munged, sbatch)
set -euo pipefail
bin="$(cd "${1:?usage: tests/slurm/run.sh BIN_DIR}" && pwd)"
for tool in munged slurmctld slurmd sbatch squeue scancel scontrol; do
  command -v "$tool" >/dev/null || { echo "error: $tool not found (apt-get install slurm-wlm munge)" >&2; exit 1; }
done
[ "$(id -u)" -eq 0 ] || { echo "error: slurmd runs jobs as their users and must run as root here" >&2; exit 1; }
for b in simgen bench; do
  [ -x "$bin/$b" ] || { echo "error: $bin/$b is missing (cargo build --workspace)" >&2; exit 1; }
done

work="$(mktemp -d /tmp/f2m-slurm.XXXXXX)"
host="$(hostname -s)"
export SLURM_CONF="$work/slurm.conf"
started=$SECONDS
say() { printf '[slurm test %3ds] %s\n' "$((SECONDS - started))" "$*"; }

# Our jobs' processes: whatever carries this test's SLURM_CONF in its environment.
our_processes() {
  grep -lsz "^SLURM_CONF=$SLURM_CONF\$" /proc/[0-9]*/environ 2>/dev/null |
    sed -n 's|^/proc/\([0-9]*\)/environ$|\1|p' | grep -vx "$$" || true
}
stop_daemons() {
  if [ -s "$work/slurmctld.pid" ]; then
    scancel --quiet --user=root 2>/dev/null || true
    # Let slurmd end the jobs' steps before it goes (bounded).
    for _ in $(seq 50); do
      [ -z "$(squeue -h 2>/dev/null)" ] && break
      sleep 0.2
    done
  fi
  for p in slurmd slurmctld munged; do
    if [ -s "$work/$p.pid" ]; then
      kill "$(cat "$work/$p.pid")" 2>/dev/null || true
    fi
  done
  # Wait for them to go, then kill whatever is left, so that nothing outlives the test.
  for _ in $(seq 50); do
    alive=0
    for p in slurmd slurmctld munged; do
      [ -s "$work/$p.pid" ] && kill -0 "$(cat "$work/$p.pid")" 2>/dev/null && alive=1
    done
    [ $alive -eq 0 ] && break
    sleep 0.2
  done
  for p in slurmd slurmctld munged; do
    [ -s "$work/$p.pid" ] && kill -KILL "$(cat "$work/$p.pid")" 2>/dev/null || true
  done
  for pid in $(our_processes); do
    kill -KILL "$pid" 2>/dev/null || true
  done
}
on_exit() {
  rc=$?
  stop_daemons
  if [ $rc -ne 0 ]; then
    echo "--- slurm test failed; daemon logs follow ($work)" >&2
    tail -n 20 "$work"/*.log "$work"/jobs/logs/* >&2 2>/dev/null || true
  else
    rm -rf "$work"
  fi
}
trap on_exit EXIT
trap 'exit 143' TERM INT

say "munge and a single-node Slurm in $work"
mkdir -p "$work/munge" "$work/state" "$work/spool"
chmod 700 "$work/munge"
head -c 1024 /dev/urandom >"$work/munge/munge.key"
chmod 400 "$work/munge/munge.key"
munged --key-file="$work/munge/munge.key" --socket="$work/munge/munge.sock" \
  --pid-file="$work/munged.pid" --log-file="$work/munged.log" \
  --seed-file="$work/munge/munge.seed" --force
cat >"$SLURM_CONF" <<EOF
ClusterName=f2m-test
SlurmctldHost=$host(127.0.0.1)
SlurmctldPort=16817
SlurmdPort=16818
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$work/munge/munge.sock
SlurmUser=root
SlurmdUser=root
StateSaveLocation=$work/state
SlurmdSpoolDir=$work/spool
SlurmctldPidFile=$work/slurmctld.pid
SlurmdPidFile=$work/slurmd.pid
SlurmctldLogFile=$work/slurmctld.log
SlurmdLogFile=$work/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU_Memory
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
ReturnToService=2
SchedulerParameters=sched_interval=1
MinJobAge=600
NodeName=$host NodeAddr=127.0.0.1 CPUs=$(nproc) RealMemory=2048 State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
slurmctld -f "$SLURM_CONF"
slurmd -f "$SLURM_CONF"
for _ in $(seq 100); do
  sinfo -h -o %T 2>/dev/null | grep -qE '^(idle|mixed|allocated)' && break
  sleep 0.2
done
sinfo -h -o '%N %T %c CPUs' | grep -qE 'idle|mixed' || { echo "error: the node did not come up" >&2; sinfo >&2; exit 1; }
say "node up: $(sinfo -h -o '%N %T %c CPUs')"

# Waits until job $1 (all of an array's tasks) has left the queue, at most $2 seconds
# (a failed squeue, the controller busy for a moment, is asked again).
wait_job() {
  local deadline=$((SECONDS + $2)) queued
  while :; do
    if queued="$(squeue -h -j "$1" 2>/dev/null)"; then
      [ -z "$queued" ] && return 0
    fi
    if [ $SECONDS -ge $deadline ]; then
      echo "error: job $1 still queued after $2 s" >&2
      squeue >&2 || true
      exit 1
    fi
    sleep 0.3
  done
}
# The state of job $1 (an array task as ID_TASK).
job_state() { scontrol -o show job "$1" | grep -o 'JobState=[A-Z_]*' | cut -d= -f2; }

# Tiny scenes, but slow enough (spp) that a task can be killed in the middle of one.
gen=(--scenes 4 --pairs-per-scene 2 --objects 12 --width 64 --height 48 --spp 96 --seed 7)
registry="$work/datasets.toml"

say "single-process reference run"
"$bin/simgen" "${gen[@]}" --out "$work/single/sim" --name sim_single \
  --register --datasets "$registry" >"$work/single.log" 2>&1

say "simgen slurm: the scripts"
"$bin/simgen" slurm --script-dir "$work/jobs" --tasks 4 --max-running 2 --cpus-per-task 1 \
  --mem-mib 256 --simgen "$bin/simgen" -- \
  "${gen[@]}" --out "$work/array/sim" --name sim_array --register --datasets "$registry"
grep -q -- '--array=0-3%2' "$work/jobs/generate.sbatch"
grep -q -- '--shard auto/4' "$work/jobs/generate.sbatch"

say "submitting the array and its finishing job"
# Tasks inherit this environment: a progress line every 0.1 s in their logs.
export F2M_PROGRESS_EVERY_S=0.1
submitted="$(bash "$work/jobs/submit.sh")"
echo "$submitted"
array="$(echo "$submitted" | sed -n 's/^generation array \([0-9]*\) .*/\1/p')"
finish="$(echo "$submitted" | sed -n 's/.*finishing job \([0-9]*\).*/\1/p')"
[ -n "$array" ] && [ -n "$finish" ] || { echo "error: submit.sh did not name its jobs" >&2; exit 1; }

# Task 2 generates scene 2: kill it mid-scene, once it has written its first frame.
scene2="$work/array/sim/scenes/scene_0002"
deadline=$((SECONDS + 120))
until [ -e "$scene2/color/000000.png" ]; do
  [ $SECONDS -lt $deadline ] || { echo "error: task 2 never wrote a frame of scene 2" >&2; exit 1; }
  sleep 0.02
done
scancel "${array}_2"
say "killed task ${array}_2 in scene 2 ($(find "$scene2" -type f | wc -l) files written)"
wait_job "$array" 240
wait_job "$finish" 120
[ ! -e "$work/array/sim/scenes/scene_0002/scene.json" ] ||
  { echo "error: scene 2 finished before its task was killed: raise the fixture's --spp" >&2; exit 1; }
[ "$(job_state "${array}_2")" = CANCELLED ] || { echo "error: task 2 is $(job_state "${array}_2"), not CANCELLED" >&2; exit 1; }
for t in 0 1 3; do
  [ "$(job_state "${array}_$t")" = COMPLETED ] || { echo "error: task $t is $(job_state "${array}_$t")" >&2; exit 1; }
done
# The finishing job ran after every task had ended and failed, naming the missing scene.
[ "$(job_state "$finish")" = FAILED ] || { echo "error: the finishing job is $(job_state "$finish"), not FAILED" >&2; exit 1; }
grep -q 'scene_0002' "$work/jobs/logs/finish-$finish.out" ||
  { echo "error: the finishing job's log does not name scene_0002:" >&2; cat "$work/jobs/logs/finish-$finish.out" >&2; exit 1; }
grep -q '"complete": false' "$work/array/sim/manifest.json"

say "resubmitting task 2 as it is, then the finishing job"
again="$(sbatch --parsable --array=2 "$work/jobs/generate.sbatch")"
again="${again%%;*}"
wait_job "$again" 240
[ "$(job_state "${again}_2")" = COMPLETED ] || { echo "error: the resubmitted task is $(job_state "${again}_2")" >&2; exit 1; }
finish2="$(sbatch --parsable "$work/jobs/finish.sbatch")"
finish2="${finish2%%;*}"
wait_job "$finish2" 120
[ "$(job_state "$finish2")" = COMPLETED ] || { echo "error: the second finishing job is $(job_state "$finish2")" >&2; cat "$work/jobs/logs/finish-$finish2.out" >&2; exit 1; }
grep -q 'sim_array' "$work/jobs/logs/finish-$finish2.out"
# A task log is a cluster user's log: progress lines, not a terminal's bar.
grep -qE 'Z simgen: [0-9]+/[0-9]+ frames' "$work"/jobs/logs/generate-*.out ||
  { echo "error: no progress line in the tasks' logs:" >&2; cat "$work"/jobs/logs/generate-*.out >&2; exit 1; }

say "the array's dataset against the single run's"
diff -r "$work/single/sim" "$work/array/sim"
say "identical: $(find "$work/array/sim" -type f | wc -l) files"

say "bench: single process, then a 2-task array of shards"
job=(--datasets "$registry" --dataset sim_array --protocol defined --methods identity,icp)
"$bin/bench" run "${job[@]}" --out "$work/bench-single" >"$work/bench-single.log" 2>&1
"$bin/bench" eval "${job[@]}" --out "$work/bench-single" >>"$work/bench-single.log" 2>&1
cat >"$work/jobs/bench.sbatch" <<EOF
#!/bin/bash
#SBATCH --job-name=bench-shards
#SBATCH --array=0-1
#SBATCH --cpus-per-task=1
#SBATCH --mem=256M
#SBATCH --time=0-00:10:00
#SBATCH --chdir=$work
#SBATCH --output=$work/jobs/logs/bench-%A_%a.out
set -euo pipefail
export RAYON_NUM_THREADS=1
exec "$bin/bench" run ${job[*]} --out "$work/bench-array" --shard auto
EOF
bench_array="$(sbatch --parsable "$work/jobs/bench.sbatch")"
bench_array="${bench_array%%;*}"
wait_job "$bench_array" 240
for t in 0 1; do
  [ "$(job_state "${bench_array}_$t")" = COMPLETED ] || { echo "error: bench task $t is $(job_state "${bench_array}_$t")" >&2; cat "$work/jobs/logs/bench-${bench_array}_$t.out" >&2; exit 1; }
done
"$bin/bench" eval "${job[@]}" --out "$work/bench-array" >"$work/bench-array.log" 2>&1
grep -q 'merged 2 shards' "$work/bench-array.log"
for f in runs/identity.jsonl runs/icp.jsonl summary.json errors.csv; do
  a=("$work"/bench-single/*/"$f")
  b=("$work"/bench-array/*/"$f")
  [ -s "${a[0]}" ] || { echo "error: no ${a[0]}" >&2; exit 1; }
  cmp "${a[0]}" "${b[0]}"
done
say "bench: merged shards equal the single run ($(wc -l <"${b[0]}") per-pair rows)"
say "passed"
