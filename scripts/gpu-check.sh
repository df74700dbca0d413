#!/usr/bin/env bash
# The GPU path, checked on the machine it will run on (no network needed):
#   bash scripts/gpu-check.sh [--provider cuda|cpu] [--pack DIR] [--episodes N]
# Generates N episodes of the embedded sample with the MMAudio-shaped twin pack, and with
# --pack a full pack too, through `openx-sound synth` on the provider, and prints per pack:
# seconds per window in the model, the CPU stages' seconds per window beside them (inputs,
# assembly, alignment), whether the model waited on the CPU stages, and the GPU's peak
# memory (nvidia-smi, sampled while it runs). Exits non-zero on any failure. CI runs it with
# --provider cpu so it cannot rot. A cuda run needs a binary built with `--features cuda`
# (OXS_BIN names it) and the GPU runtime from `bash scripts/setup.sh --gpu` (ORT_DYLIB_PATH).
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
provider=cuda
packs=("$repo/tests/data/packs/mmaudio-twin")
episodes=2
while [ $# -gt 0 ]; do
  case $1 in
    --provider) provider=$2; shift 2 ;;
    --pack) packs+=("$(cd "$2" && pwd)"); shift 2 ;;
    --episodes) episodes=$2; shift 2 ;;
    -h|--help) sed -n '2,11p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "gpu-check: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
case $provider in cpu|cuda) ;; *) echo "gpu-check: --provider is cpu or cuda, not $provider" >&2; exit 2 ;; esac
bin=${OXS_BIN:-$repo/target/release/openx-sound}
[ -x "$bin" ] || { echo "gpu-check: no binary at $bin (cargo build --release, or set OXS_BIN)" >&2; exit 2; }
if [ "$provider" = cuda ] && ! command -v nvidia-smi >/dev/null; then
  echo "gpu-check: --provider cuda, but nvidia-smi is not here: no NVIDIA driver on this machine" >&2
  exit 2
fi
tmp=$(mktemp -d)
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$tmp"' EXIT
printf 'version: 1\noutput: out\ndatasets:\n  - path: %s\n    control_hz: 10\n    splits: [train, val]\n' \
  "$repo/sample/oxs_tabletop/1.0.0" > "$tmp/m.yaml"
echo "gpu-check: provider $provider, $episodes episodes of the sample per pack, binary $bin"
for pack in "${packs[@]}"; do
  name=$(basename "$pack")
  out="$tmp/$name"
  mem="$tmp/$name.mem"
  : > "$mem"
  if [ "$provider" = cuda ]; then
    # The GPU's memory in use, every 0.2 s while the run lasts.
    (while true; do nvidia-smi --query-gpu=memory.used --format=csv,noheader,nounits >> "$mem" 2>/dev/null || true; sleep 0.2; done) &
    sampler=$!
  fi
  "$bin" synth --quiet --manifest "$tmp/m.yaml" --pack "$pack" --provider "$provider" \
    --limit "$episodes" --wav-dir "$out"
  if [ "$provider" = cuda ]; then kill "$sampler" 2>/dev/null || true; fi
  python3 - "$out/synth.json" "$mem" "$name" "$provider" <<'PY'
import json, sys
summary, mem, name, provider = sys.argv[1:5]
s = json.load(open(summary))
st = s["stage_seconds"]
windows = st.get("batch_windows", 0)
if s.get("skipped", 0) or windows == 0:
    sys.exit(f"gpu-check: {name}: {s.get('skipped', 0)} episodes skipped, {windows} windows run")
model = st["model_s"] / windows
cpu = (st.get("inputs_s", 0) + st.get("assemble_s", 0) + st.get("align_s", 0)) / windows
used = [int(v) for v in open(mem).read().split() if v.strip().isdigit()]
peak = f"{max(used)} MiB" if used else "n/a (no GPU sampled)"
waited = "yes: the CPU stages took longer than the model" if cpu > model else "no"
print(f"{name}: {windows} windows on {provider}: model {model:.4f} s per window; CPU stages {cpu:.4f} s per window; "
      f"model waited on the CPU: {waited}; GPU memory peak {peak}")
PY
done
echo "gpu-check: ok"
