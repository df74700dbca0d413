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
rm -rf out/demo out/demo-wav out/demo-audit
"$bin" build --manifest manifests/demo.yaml --jobs 2
"$bin" validate out/demo
"$bin" synth --manifest manifests/demo.yaml --wav-dir out/demo-wav --quiet
# The audit of the build: previews, pictures, sheets, Label Studio project, key.
"$bin" audit --dataset out/demo --sample 500 --out out/demo-audit --jobs 2
"$bin" sync-check --dataset out/demo --quiet
echo "dataset: out/demo (dataset.json, data/, report.html); WAVs to listen to: out/demo-wav/"
echo "audit: out/demo-audit (annotator-1/index.html opens in a browser; key.json is the organiser's)"
