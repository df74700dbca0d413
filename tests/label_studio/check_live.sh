#!/usr/bin/env bash
# The audit's Label Studio project against a real Label Studio on 127.0.0.1 (scripts/test.sh
# runs it). Installs the pinned label-studio into target/ls-venv (about 1 GB; the sentry-sdk
# pin keeps its commands from failing at start).
set -euo pipefail
repo=$(cd "$(dirname "$0")/../.." && pwd)
venv="$repo/target/ls-venv"
bash "$repo/scripts/venv.sh" "$venv" "$repo/scripts/requirements/label-studio.txt"
LS_VENV="$venv" OXS_BIN="${OXS_BIN:-$repo/target/debug/openx-sound}" python3 "$repo/tests/label_studio/check_live.py"
