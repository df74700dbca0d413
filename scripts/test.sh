#!/usr/bin/env bash
# The test command (README): sets up a fresh machine, then runs every test.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
cd "$repo"
bash scripts/setup.sh
# In-process tests and Python's onnxruntime load the runtime directly, without the binary's
# opt-out: keep its telemetry store out of ~/.cache.
export ORT_DISABLE_TELEMETRY=1
cargo test --locked
# The Python loader: equations, agreement with the Rust loader, and third-party readers
# (pyarrow, polars, duckdb, HF datasets) on real shards built by the binary.
OXS_BIN="$repo/target/debug/openx-sound" target/pyenv/bin/python -m pytest python/tests -q
# The shipped Slurm template as a real job array on a single-node Slurm (installs slurm-wlm +
# munge with apt, so it needs root; CI runs as root).
if [ "$(id -u)" = 0 ] || command -v sbatch >/dev/null; then
  OXS_BIN="$repo/target/debug/openx-sound" bash tests/slurm/run.sh
else
  echo "skipping the Slurm test: it needs root to install slurm-wlm and munge"
fi
# Manifests validate against the JSON Schema we publish.
target/pyenv/bin/python tests/python/check_schemas.py
# Optional, heavy (~1 GB): the audit's Label Studio project in a real Label Studio on loopback.
if [ "${OXS_LABEL_STUDIO_LIVE:-0}" = 1 ]; then
  OXS_BIN="$repo/target/debug/openx-sound" bash tests/label_studio/check_live.sh
fi
# Optional, heavy (~1.8 GiB): re-derive the TFDS reference dumps with TensorFlow and diff them,
# and load RLDS write-backs (export --format rlds) with TensorFlow Datasets.
if [ "${OXS_TFDS_LIVE:-0}" = 1 ]; then
  OXS_BIN="$repo/target/debug/openx-sound" bash tests/tfds/check_live.sh
fi
# Optional, heavy (~6 GB, lerobot pulls torch): load the LeRobot export with LeRobotDataset.
if [ "${OXS_LEROBOT_LIVE:-0}" = 1 ]; then
  OXS_BIN="$repo/target/debug/openx-sound" bash tests/lerobot/check_live.sh
fi
