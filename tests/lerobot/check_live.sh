#!/usr/bin/env bash
# Run by scripts/test.sh (OXS_LEROBOT_LIVE=0 skips it; ~8.3 GB: lerobot pulls torch): installs
# the pinned lerobot (scripts/requirements/lerobot.txt) into its venv, exports the embedded
# sample (built in 5 shards, so 5 data and video files) to LeRobot v3.0 and loads it with
# LeRobotDataset, frame by frame (check_live.py); then a shuffled DataLoader epoch
# (shuffled.py) over it, over the vendored real Bridge fixture's export (4 cameras) and over
# the generated RT-1-like ds_b's (shape-[1] and scalar tensors, PNG frames, 3 Hz); and our
# own VSLADataset under torch's DataLoader with the shipped collate (vsla_batches.py).
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
repo=$(cd "$here/../.." && pwd)
bin=${OXS_BIN:-$repo/target/debug/openx-sound}
venv=${OXS_LEROBOT_VENV:-$repo/target/lrvenv}
bash "$repo/scripts/venv.sh" "$venv" "$repo/scripts/requirements/lerobot.txt"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
printf 'version: 1\noutput: out\npipeline:\n  shard_mb: 1.5\ndatasets:\n  - path: %s\n    control_hz: 10\n    splits: [train, val]\n' \
  "$repo/sample/oxs_tabletop/1.0.0" > "$tmp/m.yaml"
"$bin" build --manifest "$tmp/m.yaml" -q >/dev/null
"$bin" export --dataset "$tmp/out" --format lerobot --out "$tmp/lr" --audio-window-s 0.5 -q >/dev/null
HF_HUB_OFFLINE=1 "$venv/bin/python" "$here/check_live.py" "$tmp/lr/oxs_tabletop" "$tmp/out" 0.5 "$repo/python"
HF_HUB_OFFLINE=1 "$venv/bin/python" "$here/shuffled.py" "$tmp/lr/oxs_tabletop"
# Our own loader under torch's DataLoader (lerobot's venv has torch).
"$venv/bin/python" "$here/vsla_batches.py" "$tmp/out" "$repo/python"
# docs/quickstart.md's torch block, as a reader pastes it (out/demo: this build of the sample).
mkdir -p "$tmp/qs/out" && ln -s "$tmp/out" "$tmp/qs/out/demo"
(cd "$tmp/qs" && PYTHONPATH="$repo/python" "$venv/bin/python" -c '
import re, sys
text = open(sys.argv[1]).read()
torch_blocks = [b for b in re.findall(r"^```python\n(.*?)^```$", text, flags=re.S | re.M) if "import torch" in b]
assert torch_blocks, "the quickstart has no torch block"
for b in torch_blocks:
    exec(compile(b, "docs/quickstart.md", "exec"), {})
' "$repo/docs/quickstart.md")
printf 'version: 1\noutput: bridge\ndatasets:\n  - path: %s\n    splits: [train, val]\n' \
  "$repo/tests/fixtures/rlds/octo_bridge_debug/bridge_dataset/1.0.0" > "$tmp/b.yaml"
"$bin" build --manifest "$tmp/b.yaml" -q >/dev/null
"$bin" export --dataset "$tmp/bridge" --format lerobot --out "$tmp/lrb" -q >/dev/null
HF_HUB_OFFLINE=1 "$venv/bin/python" "$here/shuffled.py" "$tmp/lrb/bridge_dataset"
"$bin" make-sample --test-set ds_b --out "$tmp/dsb-src" >/dev/null
printf 'version: 1\noutput: dsb\ndatasets:\n  - path: %s\n    control_hz: 3\n' "$tmp/dsb-src/ds_b/1.0.0" > "$tmp/d.yaml"
"$bin" build --manifest "$tmp/d.yaml" -q >/dev/null
"$bin" export --dataset "$tmp/dsb" --format lerobot --out "$tmp/lrd" -q >/dev/null
HF_HUB_OFFLINE=1 "$venv/bin/python" "$here/shuffled.py" "$tmp/lrd/ds_b"
