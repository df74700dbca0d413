#!/usr/bin/env bash
# Re-derives the TFDS dumps with real TensorFlow Datasets into a temp dir and diffs them
# against tests/data/tfds (which the Rust parity tests read).
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
repo=$(cd "$here/../.." && pwd)
tmp=$(mktemp -d)
cp -r "$repo/tests/data/tfds" "$tmp/committed"
bash "$here/regenerate.sh" >/dev/null
diff -r "$tmp/committed" "$repo/tests/data/tfds"
echo "TFDS dumps unchanged: 1 passed, 0 failed"
