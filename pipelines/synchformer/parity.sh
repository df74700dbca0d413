#!/usr/bin/env bash
# The Synchformer parity check, end to end, with random weights built by av-benchmark's code:
#   OXS_AV_BENCH_SRC=DIR bash pipelines/synchformer/parity.sh
# DIR holds av-benchmark's `av_bench/` package (a checkout, or `git archive HEAD av_bench | tar -x`).
# Writes under target/synchformer/: the export (graph, sync-model.json, the seeded random
# state dict) and parity.json; the venv is target/sfvenv (pinned,
# scripts/requirements/synchformer.txt). Nothing is downloaded but the pinned Python packages.
set -euo pipefail
repo=$(cd "$(dirname "$0")/../.." && pwd)
src=${OXS_AV_BENCH_SRC:?set OXS_AV_BENCH_SRC to the folder holding av-benchmark\'s av_bench/ package}
[ -d "$src/av_bench/synchformer" ] || { echo "parity: $src has no av_bench/synchformer/" >&2; exit 2; }
work=$repo/target/synchformer
venv=$repo/target/sfvenv
bash "$repo/scripts/venv.sh" "$venv" "$repo/scripts/requirements/synchformer.txt"
py=$venv/bin/python
if [ ! -f "$work/sync-model.json" ]; then
  /usr/bin/time -f "export: %e s wall, %M KB peak RSS" \
    "$py" "$repo/pipelines/synchformer/export.py" --av-bench-src "$src" --random-seed 0 --out "$work"
fi
/usr/bin/time -f "parity: %e s wall, %M KB peak RSS" \
  "$py" "$repo/pipelines/synchformer/parity.py" --av-bench-src "$src" --model "$work" \
  --json "$work/parity.json"
