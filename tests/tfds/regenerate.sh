#!/usr/bin/env bash
# Regenerates tests/data/tfds/*.jsonl: what TensorFlow Datasets itself decodes from each RLDS
# fixture and from the embedded sample. The Rust test `tfds_parity` compares `openx-sound
# dump` against these files value by value. Run after changing fixtures or the sample:
#   bash tests/tfds/regenerate.sh            (creates a venv with tensorflow-cpu + tensorflow-datasets, ~1.8 GiB)
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
repo=$(cd "$here/../.." && pwd)
fixtures=${OXS_FIXTURES:-$repo/../shared/fixtures/rlds}
venv=${OXS_TF_VENV:-$repo/target/tfvenv}
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q tensorflow-cpu tensorflow-datasets pyarrow
fi
out="$repo/tests/data/tfds"
mkdir -p "$out"
dump() { "$venv/bin/python" "$here/dump_tfds.py" "$1" > "$out/$2.jsonl"; echo "wrote $out/$2.jsonl"; }
dump "$fixtures/octo_bridge_debug/bridge_dataset/1.0.0" octo_bridge_debug
dump "$fixtures/tfds_bridge_dummy/bridge/1.0.0" tfds_bridge_dummy
dump "$fixtures/ds_a/1.0.0" ds_a
dump "$fixtures/ds_b/1.0.0" ds_b
dump "$repo/sample/oxs_tabletop/1.0.0" sample
