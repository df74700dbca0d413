"""docs/quickstart.md's offline steps, run as a reader runs them: every ```python block, in
a folder whose out/demo is the demo's build. The torch block runs where torch is installed
(the LeRobot venv of scripts/test.sh runs it too: tests/lerobot/check_live.sh)."""

import os
import pathlib
import re
import subprocess
import sys

import pytest

from conftest import REPO, binary

QUICKSTART = REPO / "docs" / "quickstart.md"


def blocks():
    text = QUICKSTART.read_text()
    return re.findall(r"^```python\n(.*?)^```$", text, flags=re.S | re.M)


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """A folder holding out/demo, built from manifests/demo.yaml as the demo builds it."""
    home = tmp_path_factory.mktemp("quickstart")
    text = (REPO / "manifests" / "demo.yaml").read_text()
    text = text.replace("../out/demo", "out/demo").replace("../sample/", f"{REPO}/sample/")
    (home / "demo.yaml").write_text(text)
    subprocess.run([binary(), "build", "--manifest", str(home / "demo.yaml"), "-q"], check=True)
    return home


def test_the_quickstart_has_its_blocks():
    code = blocks()
    assert len(code) >= 5, code
    assert any("hf.with_audio" in c for c in code) and any("load_dataset" in c for c in code)


@pytest.mark.parametrize("i", range(len(blocks())))
def test_a_quickstart_block_runs(demo, i):
    code = blocks()[i]
    if "import torch" in code:
        pytest.importorskip("torch")
    env = dict(os.environ, PYTHONPATH=str(REPO / "python"), HF_DATASETS_CACHE=str(demo / "hf-cache"))
    r = subprocess.run([sys.executable, "-c", code], cwd=demo, env=env, capture_output=True, text=True)
    assert r.returncode == 0, f"block {i}:\n{code}\n{r.stderr}"
    assert r.stdout.strip(), f"block {i} printed nothing"
