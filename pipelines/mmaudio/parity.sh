#!/usr/bin/env bash
# The MMAudio parity check, end to end, with random weights built by MMAudio's own code:
#   OXS_MMAUDIO_SRC=DIR bash pipelines/mmaudio/parity.sh
# DIR holds MMAudio's `mmaudio/` package (a checkout, or `git archive HEAD mmaudio | tar -x`).
# Writes under target/mmaudio/: the venv (pinned, scripts/requirements/mmaudio.txt), the five
# random-init checkpoints, the exported pack, the pipeline's first-window tensors and
# parity.json. Steps already done are kept (delete the folder to start over). Nothing is
# downloaded but the pinned Python packages.
set -euo pipefail
repo=$(cd "$(dirname "$0")/../.." && pwd)
src=${OXS_MMAUDIO_SRC:?set OXS_MMAUDIO_SRC to the folder holding MMAudio\'s mmaudio/ package}
[ -d "$src/mmaudio" ] || { echo "parity: $src has no mmaudio/ package" >&2; exit 2; }
work=$repo/target/mmaudio
venv=$repo/target/mmvenv
mkdir -p "$work"
bash "$repo/scripts/venv.sh" "$venv" "$repo/scripts/requirements/mmaudio.txt"
py=$venv/bin/python
ckpt=$work/checkpoints
pack=${OXS_MMAUDIO_PACK:-$work/pack}
if [ ! -f "$ckpt/.complete" ]; then
  "$py" "$repo/pipelines/mmaudio/random_checkpoints.py" --mmaudio-src "$src" --out "$ckpt" --seed 0
  touch "$ckpt/.complete"
fi
if [ ! -f "$pack/pack.json" ]; then
  /usr/bin/time -f "export: %e s wall, %M KB peak RSS" \
    "$py" "$repo/pipelines/mmaudio/export.py" --mmaudio-src "$src" --checkpoints "$ckpt" --out "$pack"
fi
# OXS_BIN: the binary to check (the opt-in test passes its own); else the release build.
bin=${OXS_BIN:-$repo/target/release/openx-sound}
[ -x "$bin" ] || (cd "$repo" && cargo build --release --locked)
# One episode of the embedded sample, with its instruction, through the pipeline on one
# thread; its first window's tensors and audio are what MMAudio then gets.
cat >"$work/one.yaml" <<EOF
version: 1
output: out
datasets:
  - path: $repo/sample/oxs_tabletop/1.0.0
    control_hz: 10
    splits: [train]
EOF
rm -rf "$work/inputs" "$work/wav"
OMP_NUM_THREADS=1 /usr/bin/time -f "pipeline: %e s wall, %U s user, %M KB peak RSS" \
  "$bin" synth -q --manifest "$work/one.yaml" --pack "$pack" --limit 1 \
  --wav-dir "$work/wav" --model-inputs "$work/inputs"
/usr/bin/time -f "mmaudio: %e s wall, %U s user, %M KB peak RSS" \
  "$py" "$repo/pipelines/mmaudio/parity.py" --mmaudio-src "$src" --checkpoints "$ckpt" \
  --inputs "$work/inputs" --json "$work/parity.json"
