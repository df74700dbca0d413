#!/usr/bin/env bash
# The test command (README): sets up a fresh machine, then runs every test.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
cd "$repo"
bash scripts/setup.sh
cargo test --locked
# The Python loader: equations, agreement with the Rust loader, and third-party readers
# (pyarrow, polars, duckdb, HF datasets) on real shards built by the binary.
OXS_BIN="$repo/target/debug/openx-sound" target/pyenv/bin/python -m pytest python/tests -q
# Manifests validate against the JSON Schema we publish.
target/pyenv/bin/python tests/python/check_schemas.py
# Optional, heavy (~1.8 GiB): re-derive the TFDS reference dumps with TensorFlow and diff them.
if [ "${OXS_TFDS_LIVE:-0}" = 1 ]; then
  bash tests/tfds/check_live.sh
fi
