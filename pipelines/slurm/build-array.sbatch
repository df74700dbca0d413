#!/usr/bin/env bash
# openx-sound on a Slurm cluster: one array task per worker, all writing into the same output
# tree on a shared filesystem. Edit the #SBATCH lines and the variables, then plan once (it
# reads every source record; the tasks then read the cached plan instead of all the records
# each), build, finalize:
#   pid=$(sbatch --parsable --wrap "openx-sound build --manifest $MANIFEST --plan-only --provider ${OXS_PROVIDER:-cpu} --quiet")
#   jid=$(sbatch --parsable --dependency=afterok:$pid pipelines/slurm/build-array.sbatch)
#   sbatch --dependency=afterok:$jid pipelines/slurm/finalize.sbatch
# (Without the plan step every task plans for itself, with the same result.) The plan job,
# the tasks and any rerun must name the same execution provider and run the same ONNX
# Runtime library: build.json records both, and a tree claimed with others is refused.
# Keep the array dense (0-(N-1)) and no larger than the plan's shard count (the plan step
# prints it; a task past it has nothing to build). A task that failed can be resubmitted
# alone and keeps its share: sbatch --array=5 --export=ALL,OXS_WORKERS=8 pipelines/slurm/build-array.sbatch
#SBATCH --job-name=openx-sound
#SBATCH --array=0-7
#SBATCH --cpus-per-task=2
# Memory: what `openx-sound plan --manifest $MANIFEST --pack P` states under "memory" for 2
# workers ("N workers fit (X GiB ...)"; measured after `openx-sound calibrate`). The build
# refuses a --jobs that does not fit in what the job is given (its cgroup), before any work.
# The embedded reference pack needs under 1G; MMAudio small_16k, its weights held once and
# shared by the task's workers, peaked at 6.3G for one worker (full-size pack, unit encoders),
# so 8G. For a CUDA pack add: #SBATCH --gres=gpu:1
#SBATCH --mem=8G
#SBATCH --output=openx-sound-%A_%a.log
set -euo pipefail
OXS_BIN=${OXS_BIN:-openx-sound}                  # the binary, on every node
MANIFEST=${MANIFEST:?set MANIFEST to the subset.yaml on the shared filesystem}
PROVIDER=${OXS_PROVIDER:-cpu}                    # cpu, or cuda (a build with --features cuda)
# The worker count: the array's size unless given (reruns of single tasks must give it).
export OXS_WORKERS=${OXS_WORKERS:-$SLURM_ARRAY_TASK_COUNT}
rc=0
"$OXS_BIN" build --manifest "$MANIFEST" --provider "$PROVIDER" --jobs "${SLURM_CPUS_PER_TASK:-1}" --quiet || rc=$?
# Exit 1 = finished, some episodes skipped (recorded in the shard receipts and the report).
if [ "$rc" -eq 1 ]; then
  echo "openx-sound: worker $SLURM_ARRAY_TASK_ID finished with skipped episodes (see the report)"
  exit 0
fi
exit "$rc"
