#!/usr/bin/env bash
# Runs the README's two commands on a system that has exactly the machine image's Debian
# packages and nothing installed since, so a missing install step fails here as it would on
# a fresh machine (a machine that ran setup before hides it).
#
#   sudo bash scripts/fresh-check.sh [--demo-only] [--keep]
#
# It makes a minimal Debian 12 tree with debootstrap (under $OXS_FRESH_DIR, default
# /var/tmp/oxs-fresh), installs the image's packages from scripts/fresh/image-packages.txt
# (packages outside Debian's archives, such as nodejs, are reported and left out), mounts the
# machine's Rust toolchain and Python read-only, clones this repository's HEAD into it, and
# runs `bash scripts/demo.sh` then `bash scripts/test.sh` there with CI=true. About 45 min on
# 2 cores; --demo-only stops after the demo (about 15 min). --keep leaves the tree for a rerun;
# --image-only makes the tree and stops (a later run with --keep reuses it).
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
# shellcheck source=scripts/packages.sh
. "$repo/scripts/packages.sh"
demo_only=0
keep=0
image_only=0
for a in "$@"; do
  case $a in
    --demo-only) demo_only=1 ;;
    --keep) keep=1 ;;
    --image-only) image_only=1; keep=1 ;;
    *) echo "usage: scripts/fresh-check.sh [--demo-only] [--keep] [--image-only]" >&2; exit 2 ;;
  esac
done
if [ "$(id -u)" != 0 ]; then
  echo "fresh-check: needs root (debootstrap, chroot, mounts)" >&2
  exit 2
fi
start=$(date +%s)
step() { echo "== fresh-check [$(( $(date +%s) - start )) s] $*"; }

mapfile -t need < <(oxs_missing "${OXS_FRESH_CHECK_PACKAGES[@]}")
if [ ${#need[@]} -gt 0 ]; then
  step "installing ${need[*]} on this machine"
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
fi

root=${OXS_FRESH_DIR:-/var/tmp/oxs-fresh}
mounts=()
cleanup() {
  local m
  for ((i = ${#mounts[@]} - 1; i >= 0; i--)); do
    m=${mounts[i]}
    umount -l "$m" 2>/dev/null || true
  done
  if [ $keep = 0 ]; then rm -rf "$root"; fi
}
trap cleanup EXIT
bind() { # SRC DST [ro]
  mkdir -p "$2"
  mount --bind "$1" "$2"
  mounts+=("$2")
  if [ "${3:-}" = ro ]; then mount -o remount,bind,ro "$2"; fi
}

if [ ! -e "$root/.oxs-packages" ]; then
  rm -rf "$root"
  mirror=$(awk '/^URIs:/ {print $2; exit}' /etc/apt/sources.list.d/debian.sources)
  step "debootstrap bookworm from $mirror into $root"
  debootstrap --variant=minbase bookworm "$root" "$mirror" >/dev/null
  # The image's suites (updates, security), as this machine names them.
  cp /etc/apt/sources.list.d/debian.sources "$root/etc/apt/sources.list.d/"
  rm -f "$root/etc/apt/sources.list"
  cp /etc/resolv.conf "$root/etc/"
  bind /proc "$root/proc"
  chroot "$root" apt-get update -qq
  # Only names Debian's archives know: the image also has packages from other sources.
  mapfile -t wanted < <(grep -v '^#' "$repo/scripts/fresh/image-packages.txt")
  mapfile -t known < <(chroot "$root" apt-cache show --no-all-versions "${wanted[@]}" 2>/dev/null |
    awk '/^Package:/ {print $2}' | sort -u)
  skipped=$(comm -23 <(printf '%s\n' "${wanted[@]}" | sort -u) <(printf '%s\n' "${known[@]}"))
  step "installing the image's ${#known[@]} Debian packages (not in Debian's archives: $(echo $skipped))"
  chroot "$root" env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${known[@]}" \
    >"$root/.oxs-install.log" 2>&1 || { tail -20 "$root/.oxs-install.log"; exit 1; }
  # The image's own trust store and pip settings (its registries are reached through them).
  cp /usr/local/share/ca-certificates/*.crt "$root/usr/local/share/ca-certificates/" 2>/dev/null || true
  chroot "$root" update-ca-certificates >/dev/null 2>&1 || true
  [ -f /etc/pip.conf ] && cp /etc/pip.conf "$root/etc/pip.conf"
  umount -l "$root/proc"
  mounts=()
  touch "$root/.oxs-packages"
fi

if [ $image_only = 1 ]; then step "image ready in $root"; exit 0; fi
bind /proc "$root/proc"
# /sys with the mounts under it (--rbind): slurmd needs the cgroup controllers, each a
# mount of its own below /sys/fs/cgroup. rslave: unmounting the tree leaves the host's alone.
mkdir -p "$root/sys"
mount --rbind /sys "$root/sys"
mount --make-rslave "$root/sys"
mounts+=("$root/sys")
bind /dev "$root/dev"
bind /dev/pts "$root/dev/pts"
# The image's toolchains, not Debian packages: Rust by rustup, Python by pyenv.
bind "$HOME/.rustup" "$root/root/.rustup" ro
bind "$HOME/.cargo/bin" "$root/root/.cargo/bin" ro
[ -d "$HOME/.pyenv" ] && bind "$HOME/.pyenv" "$root/root/.pyenv" ro

step "what the build needs, before setup (must be missing, as on the image):"
for name in $(oxs_names "${OXS_BUILD_PACKAGES[@]}"); do
  printf '   %-18s %s\n' "$name" "$(chroot "$root" dpkg-query -W -f='${Status}' "$name" 2>/dev/null || echo 'not installed')"
done

rm -rf "$root/work/openx-sound"
mkdir -p "$root/work"
git clone -q --no-local "$repo" "$root/work/openx-sound"
run() {
  chroot "$root" env -i HOME=/root CI=true TERM=dumb LANG=C.UTF-8 \
    SSL_CERT_FILE=/etc/ssl/certs/ca-certificates.crt PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/root/.cargo/bin:/root/.pyenv/shims:/root/.pyenv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    bash -c "cd /work/openx-sound && $1"
}
step "bash scripts/demo.sh"
run "bash scripts/demo.sh" >"$root/.oxs-demo.log" 2>&1 || { tail -40 "$root/.oxs-demo.log"; step "demo FAILED"; exit 1; }
tail -3 "$root/.oxs-demo.log"
step "demo passed"
[ $demo_only = 1 ] && exit 0
step "bash scripts/test.sh"
run "bash scripts/test.sh" >"$root/.oxs-test.log" 2>&1 || { tail -60 "$root/.oxs-test.log"; step "tests FAILED"; exit 1; }
grep -E "test result|passed|failed" "$root/.oxs-test.log" | tail -20
step "tests passed"
