#!/usr/bin/env bash
# Installs what openx-sound needs on a fresh Debian 12 machine (idempotent; safe to rerun).
# Rust comes from the machine's toolchain; system packages from apt; Python tools into a venv
# under target/ so nothing leaks into the system interpreter.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
need_apt=()
command -v pkg-config >/dev/null || need_apt+=(pkg-config)
command -v cc >/dev/null || need_apt+=(build-essential)
# ffmpeg-next (audit previews) links Debian's FFmpeg 5.1 and runs bindgen, which needs libclang.
pkg-config --exists libavcodec libavformat libavutil libswscale 2>/dev/null ||
  need_apt+=(libavcodec-dev libavformat-dev libavutil-dev libswscale-dev)
ls /usr/lib/llvm-*/lib/libclang*.so* >/dev/null 2>&1 || need_apt+=(clang libclang-dev)
# Tests: ffprobe checks every preview; headless Chromium plays the annotator pages.
command -v ffprobe >/dev/null || need_apt+=(ffmpeg)
command -v chromium >/dev/null || need_apt+=(chromium)
if [ ${#need_apt[@]} -gt 0 ]; then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${need_apt[@]}"
fi
# ONNX Runtime: ort loads libonnxruntime.so at run time (no build-time download is possible).
# The PyPI wheel ships it; unpack just the shared libraries into target/onnxruntime/, where
# openx-sound looks for them (or set ORT_DYLIB_PATH).
ort_version=1.31.1
ort_dir="$repo/target/onnxruntime"
if ! ls "$ort_dir"/libonnxruntime.so.$ort_version >/dev/null 2>&1; then
  tmp=$(mktemp -d)
  python3 -m pip download -q --no-deps "onnxruntime==$ort_version" -d "$tmp"
  mkdir -p "$ort_dir"
  python3 - "$tmp" "$ort_dir" <<'PY'
import glob, os, sys, zipfile
wheel = glob.glob(os.path.join(sys.argv[1], "onnxruntime-*.whl"))[0]
with zipfile.ZipFile(wheel) as z:
    for name in z.namelist():
        base = os.path.basename(name)
        if name.startswith("onnxruntime/capi/") and base.startswith("libonnxruntime"):
            with open(os.path.join(sys.argv[2], base), "wb") as f:
                f.write(z.read(name))
PY
  rm -rf "$tmp"
fi
# Python venv for the generators and for checks that read our output with other tools.
# Versions are pinned: the model-pack generator must reproduce the shipped graphs byte for byte.
venv="$repo/target/pyenv"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
"$venv/bin/pip" install -q jsonschema pyyaml onnx==1.23.2 numpy==2.4.6 protobuf==7.37.0 \
    pyarrow==26.0.1 polars==2.2.0 duckdb==2.0.1 datasets==5.2.0 pillow pytest \
    mcap==1.6.0 mcap-protobuf-support==0.6.0 "moto[server]==5.2.7"
