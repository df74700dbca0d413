#!/usr/bin/env bash
# Regenerates tests/data/tfds/*.jsonl: what TensorFlow Datasets itself decodes from each RLDS
# fixture and from the embedded sample. The Rust test `tfds_parity` compares `openx-sound
# dump` against these files value by value. Run after changing fixtures, the test-set
# generator or the sample:
#   bash tests/tfds/regenerate.sh            (a pinned tensorflow-cpu + tensorflow-datasets venv, ~1.8 GiB)
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
repo=$(cd "$here/../.." && pwd)
bin=${OXS_BIN:-$repo/target/debug/openx-sound}
venv=${OXS_TF_VENV:-$repo/target/tfvenv}
bash "$repo/scripts/venv.sh" "$venv" "$repo/scripts/requirements/tfds.txt"
fixtures="$repo/tests/fixtures/rlds"
# The generated test sets, written by the binary exactly as the Rust tests write them.
generated=$(mktemp -d)
trap 'rm -rf "$generated"' EXIT
for set in ds_a ds_b; do "$bin" make-sample --test-set "$set" --out "$generated" >/dev/null; done
out="$repo/tests/data/tfds"
mkdir -p "$out"
dump() { "$venv/bin/python" "$here/dump_tfds.py" "$1" > "$out/$2.jsonl"; echo "wrote $out/$2.jsonl"; }
dump "$fixtures/octo_bridge_debug/bridge_dataset/1.0.0" octo_bridge_debug
dump "$fixtures/tfds_bridge_dummy/bridge/1.0.0" tfds_bridge_dummy
dump "$generated/ds_a/1.0.0" ds_a
dump "$generated/ds_b/1.0.0" ds_b
dump "$repo/sample/oxs_tabletop/1.0.0" sample
