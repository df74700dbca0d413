#!/usr/bin/env bash
# Verifies every worker's shards (sha256) and writes dataset.json and the report.
# Submit after the array: sbatch --dependency=afterok:<array job id> pipelines/slurm/finalize.sbatch
#SBATCH --job-name=openx-sound-finalize
#SBATCH --cpus-per-task=1
#SBATCH --output=openx-sound-finalize-%j.log
set -euo pipefail
OXS_BIN=${OXS_BIN:-openx-sound}
MANIFEST=${MANIFEST:?set MANIFEST to the subset.yaml on the shared filesystem}
rc=0
"$OXS_BIN" build --manifest "$MANIFEST" --finalize --quiet || rc=$?
[ "$rc" -le 1 ] || exit "$rc"
