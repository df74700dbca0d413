#!/usr/bin/env bash
# Installs what openx-sound needs on a fresh Debian 12 machine (idempotent; safe to rerun).
#   bash scripts/setup.sh            what the build and the demo need
#   bash scripts/setup.sh --tests    that, plus what the tests need (scripts/test.sh passes it)
#   bash scripts/setup.sh --check    installs nothing: names what is missing (exit 2) or exits 0
#   bash scripts/setup.sh --gpu      also the GPU build of ONNX Runtime (target/onnxruntime-gpu/),
#                                    and says which CUDA and cuDNN it was built against
# Rust comes from the machine's toolchain; system packages from apt (scripts/packages.sh
# names each with its reason); Python tools into venvs under target/, never the system's.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
# shellcheck source=scripts/packages.sh
. "$repo/scripts/packages.sh"
tests=0
check=0
gpu=0
for a in "$@"; do
  case $a in
    --tests) tests=1 ;;
    --check) check=1 ;;
    --gpu) gpu=1 ;;
    *) echo "usage: scripts/setup.sh [--tests] [--check] [--gpu]" >&2; exit 2 ;;
  esac
done

lists=("${OXS_BUILD_PACKAGES[@]}")
[ $tests = 1 ] && lists+=("${OXS_TEST_PACKAGES[@]}")
mapfile -t need < <(oxs_missing "${lists[@]}")
if [ ${#need[@]} -gt 0 ]; then
  if [ $check = 1 ] || [ "$(id -u)" != 0 ]; then
    # One line a user can act on, before any build log: which packages, and the command.
    echo "openx-sound needs Debian packages that are not installed: ${need[*]} (as root: apt-get install --no-install-recommends ${need[*]}, or run bash scripts/setup.sh)" >&2
    exit 2
  fi
  echo "setup: installing ${need[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
  # Checked again by package: an install that left one out fails here, not in a build log.
  mapfile -t still < <(oxs_missing "${lists[@]}")
  if [ ${#still[@]} -gt 0 ]; then
    echo "openx-sound setup: apt-get did not install: ${still[*]}" >&2
    exit 2
  fi
fi

[ $check = 1 ] && exit 0

# ONNX Runtime: ort loads libonnxruntime.so at run time (no build-time download is possible).
# The PyPI wheel ships it; unpack just the shared libraries into target/onnxruntime/, where
# openx-sound looks for them (or set ORT_DYLIB_PATH). The stamp names the version unpacked.
ort_version=1.31.1
# unpack_ort PACKAGE DIR: the PyPI wheel PACKAGE==$ort_version's libonnxruntime* into DIR,
# stamped with the version. A GPU wheel's own build info names the CUDA and cuDNN it needs
# on the machine; they are kept in DIR/REQUIRES and said.
unpack_ort() {
  local package=$1 dir=$2 tmp
  [ "$(cat "$dir/.version" 2>/dev/null)" = "$ort_version" ] && return 0
  tmp=$(mktemp -d)
  python3 -m pip download -q --no-deps "$package==$ort_version" -d "$tmp"
  mkdir -p "$dir"
  python3 - "$tmp" "$dir" <<'PY'
import glob, os, re, sys, zipfile
wheel = glob.glob(os.path.join(sys.argv[1], "*.whl"))[0]
with zipfile.ZipFile(wheel) as z:
    for name in z.namelist():
        base = os.path.basename(name)
        if name.startswith("onnxruntime/capi/") and base.startswith("libonnxruntime"):
            with open(os.path.join(sys.argv[2], base), "wb") as f:
                f.write(z.read(name))
    info_name = "onnxruntime/capi/build_and_package_info.py"
    info = z.read(info_name).decode() if info_name in z.namelist() else ""
    # cuDNN is not in the build info of every version; the wheel's metadata pins it as the
    # `cudnn` extra (nvidia-cudnn-cu13~=9.0 for 1.31.1).
    meta = "".join(z.read(n).decode() for n in z.namelist() if n.endswith(".dist-info/METADATA"))
need = dict(re.findall(r"^(cuda_version|cudnn_version)\s*=\s*['\"]([^'\"]*)['\"]", info, re.M))
pin = re.search(r"^Requires-Dist: (nvidia-cudnn-cu\d+)~=([\d.]+)", meta, re.M)
if "cuda_version" in need:
    cudnn = need.get("cudnn_version") or (f"{pin.group(2)} ({pin.group(1)})" if pin else "unknown")
    line = f"CUDA {need['cuda_version']}, cuDNN {cudnn}"
    open(os.path.join(sys.argv[2], "REQUIRES"), "w").write(line + "\n")
    print(f"{os.path.basename(wheel)} unpacked into {sys.argv[2]}: it needs {line} on this machine")
PY
  rm -rf "$tmp"
  echo "$ort_version" >"$dir/.version"
}

# ONNX Runtime: ort loads libonnxruntime.so at run time (no build-time download is possible).
# The PyPI wheel ships it; unpack just the shared libraries into target/onnxruntime/, where
# openx-sound looks for them (or set ORT_DYLIB_PATH).
unpack_ort onnxruntime "$repo/target/onnxruntime"
# The GPU build of the same version (`openx-sound ... --provider cuda` with a binary built
# with `--features cuda`, ORT_DYLIB_PATH=target/onnxruntime-gpu/libonnxruntime.so.VERSION):
# the onnxruntime-gpu wheel's libraries, its CUDA provider among them.
[ $gpu = 1 ] && unpack_ort onnxruntime-gpu "$repo/target/onnxruntime-gpu"

[ $tests = 1 ] || exit 0
# The tests' Python venv: the pack generator and the checks that read our output with other
# tools. Every version is pinned (the generator must reproduce the shipped graphs byte for
# byte); the venv is remade when the requirements change, decided by their hash.
bash "$repo/scripts/venv.sh" "$repo/target/pyenv" "$repo/scripts/requirements/test.txt"
