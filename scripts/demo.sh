#!/usr/bin/env bash
# The demo command (README): sets up a fresh machine, builds the tool, runs it on the embedded sample.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
cd "$repo"
bash scripts/setup.sh
cargo build --release --locked
bin=target/release/openx-sound
"$bin" inspect sample --control-hz 10
"$bin" build --manifest manifests/demo.yaml --dry-run
# The demo builds from scratch: a tree left by an earlier openx-sound would be refused, not mixed.
rm -rf out/demo out/demo-wav
"$bin" build --manifest manifests/demo.yaml --jobs 2
"$bin" validate out/demo
"$bin" synth --manifest manifests/demo.yaml --wav-dir out/demo-wav --quiet
echo "dataset: out/demo (dataset.json, data/, report.html); WAVs to listen to: out/demo-wav/"
