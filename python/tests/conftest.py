import json
import os
import pathlib
import subprocess
import sys

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "python"))


def binary() -> str:
    b = os.environ.get("OXS_BIN", str(REPO / "target" / "debug" / "openx-sound"))
    if not os.path.exists(b):
        pytest.fail(f"openx-sound binary not found at {b}: run `cargo build` (scripts/test.sh does)")
    return b


def build(tmp: pathlib.Path, control_hz: str) -> pathlib.Path:
    m = tmp / "subset.yaml"
    m.write_text(
        "version: 1\noutput: out\npipeline:\n  seed: 11\n  shard_mb: 1.5\n"
        f"datasets:\n  - path: {REPO / 'sample' / 'oxs_tabletop' / '1.0.0'}\n    control_hz: {control_hz}\n    splits: [train, val]\n"
    )
    subprocess.run([binary(), "build", "--manifest", str(m), "-q", "-j", "2"], check=True)
    return tmp / "out"


@pytest.fixture(scope="session")
def built(tmp_path_factory):
    """Two builds of the sample: at 10 Hz and at a non-integer 12.5 Hz."""
    return {hz: build(tmp_path_factory.mktemp(f"hz{hz}"), hz) for hz in ["10", "12.5"]}


def observe(root: pathlib.Path, queries: list, tmp: pathlib.Path) -> list:
    q = tmp / "queries.json"
    q.write_text(json.dumps(queries))
    out = subprocess.run([binary(), "observe", str(root), "--queries", str(q)], check=True, capture_output=True, text=True).stdout
    return [json.loads(line) for line in out.splitlines()]
