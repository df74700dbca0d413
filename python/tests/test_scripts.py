"""The project's Python scripts answer --help without their heavy imports (torch, numpy,
ONNX), so a user can read how to run an exporter before installing what it needs."""

import pathlib
import subprocess
import sys

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
SCRIPTS = sorted(
    p
    for d in ("pipelines", "audit")
    for p in (REPO / d).rglob("*.py")
    if "tools" not in p.parts or p.name == "make_packs.py"
)
HEAVY = ["torch", "numpy", "onnx", "onnxruntime", "open_clip", "mmaudio", "omegaconf"]


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: str(p.relative_to(REPO)))
def test_help_needs_no_heavy_import(script):
    # A module set to None in sys.modules makes its import fail, so --help must get by
    # without it whether or not the venv has it.
    code = (
        "import runpy, sys\n"
        f"for m in {HEAVY!r}: sys.modules[m] = None\n"
        f"sys.argv = [{str(script)!r}, '--help']\n"
        f"sys.path.insert(0, {str(script.parent)!r})\n"
        f"runpy.run_path({str(script)!r}, run_name='__main__')\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "usage:" in r.stdout, r.stdout


def test_every_pipeline_script_is_covered():
    names = {str(p.relative_to(REPO)) for p in SCRIPTS}
    assert "pipelines/mmaudio/export.py" in names and "pipelines/synchformer/parity.py" in names
