#!/usr/bin/env bash
# Runs the shipped Slurm template as a real job array on a single-node Slurm started here,
# with one task made to fail; checks that finalize refuses, reruns just that task, finalizes,
# and compares the result byte for byte with a one-process build of the same manifest.
# Needs root (the daemons run as root) and slurm-wlm + munge (setup --tests). About 30-60 s.
set -euo pipefail
repo=$(cd "$(dirname "$0")/../.." && pwd)
bin=${OXS_BIN:-$repo/target/debug/openx-sound}
work=$(mktemp -d /tmp/oxs-slurm.XXXXXX)
chmod 0755 "$work"
cleanup() {
  for p in slurmd slurmctld munged; do
    [ -f "$work/$p.pid" ] && kill "$(cat "$work/$p.pid")" 2>/dev/null || true
  done
  sleep 1
}
trap cleanup EXIT
# Most steps are quiet; on failure say where, and show the job logs.
trap 'echo "slurm test FAILED at line $LINENO (exit $?)"; tail -n 20 "$work"/log/*.log "$work"/finalize.err 2>/dev/null' ERR

# slurm-wlm and munge come from `scripts/setup.sh --tests`; decided by package, as setup does.
. "$repo/scripts/packages.sh"
missing=$(oxs_missing "slurm-wlm" "munge")
if [ -n "$missing" ]; then
  echo "slurm test: missing Debian packages: $(echo $missing); run bash scripts/setup.sh --tests" >&2
  exit 2
fi

# munge with its own key, socket and files under $work.
mkdir -p "$work/munge" && chmod 0755 "$work/munge"
mungekey --create --keyfile="$work/munge/key" >/dev/null 2>&1 || /usr/sbin/mungekey --create --keyfile="$work/munge/key"
chmod 0400 "$work/munge/key"
munged --key-file="$work/munge/key" --socket="$work/munge/sock" --pid-file="$work/munged.pid" \
  --log-file="$work/munge/log" --seed-file="$work/munge/seed" --force

mkdir -p "$work/state" "$work/spool" "$work/log"
cat > "$work/slurm.conf" <<CONF
ClusterName=oxs
SlurmctldHost=localhost
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$work/munge/sock
StateSaveLocation=$work/state
SlurmdSpoolDir=$work/spool
SlurmctldPidFile=$work/slurmctld.pid
SlurmdPidFile=$work/slurmd.pid
SlurmctldLogFile=$work/log/slurmctld.log
SlurmdLogFile=$work/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
SwitchType=switch/none
MpiDefault=none
MailProg=/bin/true
ReturnToService=2
NodeName=node1 NodeAddr=127.0.0.1 CPUs=$(nproc) RealMemory=1000
PartitionName=debug Nodes=node1 Default=YES MaxTime=INFINITE State=UP
CONF
export SLURM_CONF="$work/slurm.conf"
slurmctld -f "$SLURM_CONF"
slurmd -f "$SLURM_CONF" -N node1
for _ in $(seq 60); do
  sinfo -h -o %T 2>/dev/null | grep -q idle && break
  sleep 0.5
done
if ! sinfo -h -o %T | grep -q idle; then
  echo "slurm did not come up"; cat "$work"/log/*.log; exit 1
fi

# The manifest (several small shards so three workers each get some), over a copy of the
# sample with one episode whose frames do not decode: the task that owns it finishes with
# exit 1, which the templates must take as done.
cp -r "$repo/sample/oxs_tabletop/1.0.0" "$work/source"
python3 "$repo/tests/slurm/break_frames.py" "$work/source/oxs_tabletop-train.tfrecord-00001-of-00002" 0
mkdir -p "$work/array" "$work/single"
for d in array single; do
  cat > "$work/$d/subset.yaml" <<YAML
version: 1
output: out
pipeline:
  seed: 5
  shard_mb: 1.5
datasets:
  - path: $work/source
    control_hz: 10
    splits: [train, val]
YAML
done
rc=0
"$bin" build --manifest "$work/single/subset.yaml" --quiet >/dev/null 2>"$work/single.err" || rc=$?
if [ "$rc" -ne 1 ]; then echo "FAIL: the one-process build should exit 1 (one episode skipped), got $rc"; cat "$work/single.err"; exit 1; fi

export OXS_BIN="$bin" MANIFEST="$work/array/subset.yaml"
# Plan once, as a job, as the template's header says; the tasks read the cached plan.
sbatch --wait --output="$work/log/plan.log" --wrap "$bin build --manifest $MANIFEST --plan-only --quiet" >/dev/null
test -s "$work/array/out/.openx-sound/plan.json"
plan_sha=$(sha256sum "$work/array/out/.openx-sound/plan.json")
# First run: worker 1 is killed by the test hook before it writes anything.
# (A condition, so the ERR trap does not report this expected failure.)
if OXS_TEST_ABORT_WORKER=1 OXS_TEST_ABORT_AFTER=0 sbatch --wait --array=0-2 --cpus-per-task=1 --mem=300M \
  --output="$work/log/task-%a.log" "$repo/pipelines/slurm/build-array.sbatch" >/dev/null; then
  rc=0
else
  rc=$?
fi
if [ "$rc" -eq 0 ]; then echo "FAIL: the array should have failed"; exit 1; fi
if "$bin" build --manifest "$MANIFEST" --finalize --quiet 2>"$work/finalize.err"; then
  echo "FAIL: finalize accepted a build with a failed worker"; exit 1
fi
grep -q "not finished" "$work/finalize.err"
# Rerun just the failed task; it keeps its share through OXS_WORKERS.
sbatch --wait --array=1 --cpus-per-task=1 --mem=300M --export=ALL,OXS_WORKERS=3 \
  --output="$work/log/rerun-%a.log" "$repo/pipelines/slurm/build-array.sbatch" >/dev/null
# The finalize job succeeds although finalize exits 1 (the skipped episode is reported).
sbatch --wait --mem=300M --output="$work/log/finalize.log" "$repo/pipelines/slurm/finalize.sbatch" >/dev/null
grep -q "finished with skipped episodes" "$work"/log/task-*.log "$work"/log/rerun-*.log
grep -q "skipped episode 3" "$work/log/finalize.log" "$work"/log/task-*.log "$work"/log/rerun-*.log
"$bin" validate "$work/array/out" >/dev/null
# Reports hold each run's timings and memory: the rest must be byte-identical.
# The plan cache names the manifest and source paths: not part of the dataset.
diff -r -x reports -x report.json -x report.html -x .openx-sound "$work/single/out" "$work/array/out"
[ "$(sha256sum "$work/array/out/.openx-sound/plan.json")" = "$plan_sha" ]
test -s "$work/array/out/report.html"
echo "slurm: plan job + 3-task array (one task failing, one skipping an episode) + failed-task rerun + finalize == one-process build: 1 passed, 0 failed"
