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
# One core each (taskset), so the figures compare one thread against one thread.
taskset -c 0 /usr/bin/time -o "$work/pipeline.time" -f "%e %U %S %M" \
  "$bin" synth -q --manifest "$work/one.yaml" --pack "$pack" --limit 1 \
  --wav-dir "$work/wav" --model-inputs "$work/inputs"
status=0
taskset -c 0 /usr/bin/time -o "$work/mmaudio.time" -f "%e %U %S %M" \
  "$py" "$repo/pipelines/mmaudio/parity.py" --mmaudio-src "$src" --checkpoints "$ckpt" \
  --inputs "$work/inputs" --json "$work/parity.json" || status=$?
# Both processes' wall, CPU and peak RSS, the pipeline's model seconds, and the pack's size.
"$py" - "$work" "$pack" <<'PY'
import json, os, sys
work, pack = sys.argv[1], sys.argv[2]
def proc(name):
    wall, user, sys_, rss = open(os.path.join(work, name + ".time")).read().split()[-4:]
    return {"wall_s": float(wall), "cpu_s": float(user) + float(sys_), "peak_rss_mb": int(rss) / 1024}
synth = json.load(open(os.path.join(work, "wav", "synth.json")))
parity = json.load(open(os.path.join(work, "parity.json")))
tensors = json.load(open(os.path.join(work, "inputs", "tensors.json")))["tensors"]
audio_s = tensors["audio"]["shape"][-1] / 16000
figures = {
    "audio_s": audio_s,
    "pack_bytes": sum(os.path.getsize(os.path.join(pack, f)) for f in os.listdir(pack)),
    "pipeline": dict(proc("pipeline"), model_s=synth["stage_seconds"]["model_s"]),
    "mmaudio": dict(proc("mmaudio"), model_s=parity["mmaudio_cpu_s"]),
    "parity": parity,
}
for k in ("pipeline", "mmaudio"):
    figures[k]["model_s_per_audio_s"] = figures[k]["model_s"] / audio_s
figures["speedup_model"] = figures["mmaudio"]["model_s"] / figures["pipeline"]["model_s"]
figures["speedup_process"] = figures["mmaudio"]["wall_s"] / figures["pipeline"]["wall_s"]
with open(os.path.join(work, "figures.json"), "w") as f:
    json.dump(figures, f, indent=2)
    f.write("\n")
print(json.dumps(figures, indent=2))
PY
exit $status
