#!/usr/bin/env bash
# Installs what openx-sound needs on a fresh Debian 12 machine (idempotent; safe to rerun).
# Rust comes from the machine's toolchain; system packages from apt; Python tools into a venv
# under target/ so nothing leaks into the system interpreter.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
need_apt=()
command -v pkg-config >/dev/null || need_apt+=(pkg-config)
command -v cc >/dev/null || need_apt+=(build-essential)
if [ ${#need_apt[@]} -gt 0 ]; then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${need_apt[@]}"
fi
# Python venv for the checks that read our output with other tools (schema validation).
venv="$repo/target/pyenv"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
"$venv/bin/pip" install -q jsonschema pyyaml
