#!/usr/bin/env bash
# Opt-in (OXS_LABEL_STUDIO_LIVE=1 in scripts/test.sh): the audit's Label Studio project against
# a real Label Studio on 127.0.0.1. Installs label-studio into target/ls-venv (about 1 GB; the
# sentry-sdk pin keeps its commands from failing at start).
set -euo pipefail
repo=$(cd "$(dirname "$0")/../.." && pwd)
venv="$repo/target/ls-venv"
if [ ! -x "$venv/bin/label-studio" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q label-studio==1.23.2 "sentry-sdk<3"
fi
LS_VENV="$venv" OXS_BIN="${OXS_BIN:-$repo/target/debug/openx-sound}" python3 "$repo/tests/label_studio/check_live.py"
