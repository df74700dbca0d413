#!/usr/bin/env bash
# Re-derives the TFDS dumps with real TensorFlow Datasets into a temp dir and diffs them
# against tests/data/tfds (which the Rust parity tests read); then loads RLDS write-backs
# (`export --format rlds`) of the embedded sample and of the real Bridge fixture with TFDS
# and compares them with their sources and the built tracks.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
repo=$(cd "$here/../.." && pwd)
fixtures="$repo/tests/fixtures/rlds"
bin=${OXS_BIN:-$repo/target/debug/openx-sound}
venv=${OXS_TF_VENV:-$repo/target/tfvenv}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
cp -r "$repo/tests/data/tfds" "$tmp/committed"
bash "$here/regenerate.sh" >/dev/null
diff -r "$tmp/committed" "$repo/tests/data/tfds"
echo "TFDS: the dumps TensorFlow Datasets decodes equal the committed ones ($(ls "$tmp/committed" | wc -l) builds)"
write_back() { # NAME SOURCE_VERSION_DIR CONTROL_HZ
  local d="$tmp/$1"
  mkdir -p "$d"
  printf 'version: 1\noutput: out\ndatasets:\n  - path: %s\n    control_hz: %s\n    splits: [train, val]\n' "$2" "$3" > "$d/m.yaml"
  "$bin" build --manifest "$d/m.yaml" -q >/dev/null
  "$bin" export --dataset "$d/out" --format rlds --out "$d/rlds" -q >/dev/null
  local version
  version=$(basename "$(ls -d "$d"/rlds/*/*/ | head -1)")
  TF_CPP_MIN_LOG_LEVEL=3 "$venv/bin/python" "$here/check_write_back.py" \
    "$(ls -d "$d"/rlds/*/"$version")" "$2" "$d/out" 2>/dev/null
}
write_back sample "$repo/sample/oxs_tabletop/1.0.0" 10
write_back bridge "$fixtures/octo_bridge_debug/bridge_dataset/1.0.0" 5
