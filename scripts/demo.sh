#!/usr/bin/env bash
# The demo command (README): sets up a fresh machine, builds the tool, runs it on the embedded sample.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
cd "$repo"
bash scripts/setup.sh
cargo build --release --locked
bin=target/release/openx-sound
"$bin" inspect sample --control-hz 10
"$bin" plan --manifest manifests/demo.yaml
"$bin" synth --manifest manifests/demo.yaml --wav-dir out/demo/wav
echo "listen: out/demo/wav/*.wav (16 kHz, exact length per episode; synth.jsonl has boundaries, seeds, stats)"
