#!/usr/bin/env bash
# Makes (or keeps) a venv holding exactly a pinned requirements file:
#   bash scripts/venv.sh VENV REQUIREMENTS
# The venv records the sha256 of the file it was installed from; a venv whose record differs
# (or that an interrupted install left without one) is installed again.
set -euo pipefail
venv=$1
req=$2
want=$(sha256sum "$req" | cut -d' ' -f1)
if [ "$(cat "$venv/.oxs-requirements" 2>/dev/null)" = "$want" ] && [ -x "$venv/bin/python" ]; then
  exit 0
fi
echo "setup: installing $(basename "$req") into $venv"
rm -f "$venv/.oxs-requirements"
[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
"$venv/bin/pip" install -q --disable-pip-version-check -r "$req"
echo "$want" >"$venv/.oxs-requirements"
