# The Debian packages openx-sound needs, each named once with the reason beside it, and the
# one rule for deciding what is missing: the package's dpkg status, never a file probe (a
# file such as libclang-cpp.so.14 can come from a package other than the one a step needs).
# Sourced by scripts/setup.sh and scripts/fresh-check.sh.

# Building the tool (`cargo build`): demo and tests.
OXS_BUILD_PACKAGES=(
  "pkg-config          ffmpeg-sys-next finds FFmpeg's libraries through it"
  "build-essential     cc/c++ for the crates that build C (zstd-sys, aws-lc-sys, ring)"
  "libclang-dev        bindgen (ffmpeg-sys-next) loads libclang.so; the image has only libclang-cpp14"
  "libavcodec-dev      ffmpeg-next: H.264/AAC encoders of the audit previews and LeRobot videos"
  "libavformat-dev     ffmpeg-next: the MP4 muxer"
  "libavutil-dev       ffmpeg-next: frames, options, rationals"
  "libswscale-dev      ffmpeg-next: RGB to YUV for the encoders"
  "python3-venv        venvs under target/ for the pack generator and the consumer checks"
)

# Running the tests (`bash scripts/test.sh`), beyond the build.
OXS_TEST_PACKAGES=(
  "ffmpeg              ffprobe checks every preview and exported video"
  "chromium            headless Chromium plays the annotator pages (tests/audit_page.rs)"
  "slurm-wlm           the shipped Slurm templates as a real job array (tests/slurm/run.sh)"
  "munge               Slurm's authentication daemon, for the same test"
)

# The fresh-system check (scripts/fresh-check.sh) only.
OXS_FRESH_CHECK_PACKAGES=(
  "debootstrap         a minimal Debian 12 tree that stands in for a fresh machine"
)

# The package names of a list (its first words).
oxs_names() {
  local line
  for line in "$@"; do
    printf '%s\n' "${line%% *}"
  done
}

# Prints the packages of the list that dpkg does not report as installed.
oxs_missing() {
  local name status
  for name in $(oxs_names "$@"); do
    status=$(dpkg-query -W -f='${Status}' "$name" 2>/dev/null || true)
    [ "$status" = "install ok installed" ] || printf '%s\n' "$name"
  done
}
