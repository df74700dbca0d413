#!/usr/bin/env bash
# The test command (README): sets up a fresh machine, then runs every test.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
cd "$repo"
bash scripts/setup.sh
cargo test --locked
# Manifests validate against the JSON Schema we publish.
target/pyenv/bin/python tests/python/check_schemas.py
# Optional, heavy (~1.8 GiB): re-derive the TFDS reference dumps with TensorFlow and diff them.
if [ "${OXS_TFDS_LIVE:-0}" = 1 ]; then
  bash tests/tfds/check_live.sh
fi
