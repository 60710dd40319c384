"""Execute every notebook headless in fast mode; any cell error fails the test.

The notebooks are jupytext percent scripts (``notebooks/*.py``, the source of truth)
paired with ``.ipynb`` files committed without outputs. Each test checks the pair is in
sync, then runs the script's cells through ``nbclient`` on a kernel that is this
interpreter (a kernelspec written to a temporary ``JUPYTER_PATH``), with
``MAGNUS_MPC_FAST=1`` and the figures written to a temporary directory.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import jupytext
import nbformat
import pytest
from nbclient import NotebookClient

from magnus_mpc.control.mpc import MPCConfig
from magnus_mpc.params import load_toml_section

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.py"))
KERNEL = "magnus-mpc-test"


def test_all_four_notebooks_present() -> None:
    names = [p.stem for p in NOTEBOOKS]
    assert names == ["01_reproduce_study", "02_tune_mpc", "03_tune_ukf", "04_disturbances"]


@pytest.fixture
def venv_kernel(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    """A kernelspec running this very interpreter (the project's venv)."""
    spec = tmp_path / "jupyter" / "kernels" / KERNEL
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "magnus-mpc (test)", "language": "python"}))
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path / "jupyter"))
    return KERNEL


def _sources(nb: nbformat.NotebookNode) -> list[tuple[str, str]]:
    return [(c.cell_type, c.source.strip()) for c in nb.cells]


@pytest.mark.slow
@pytest.mark.parametrize("script", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_in_fast_mode(script: Path, venv_kernel: str, tmp_path: Path,
                                    monkeypatch: pytest.MonkeyPatch) -> None:
    nb = jupytext.read(script)
    paired = nbformat.read(script.with_suffix(".ipynb"), as_version=4)
    assert _sources(paired) == _sources(nb), (
        f"{script.name} and its .ipynb differ: run 'jupytext --sync {script}'")
    assert all(not c.get("outputs") for c in paired.cells if c.cell_type == "code"), (
        f"{script.with_suffix('.ipynb').name} is committed with outputs")
    assert any("parameters" in c.metadata.get("tags", []) for c in nb.cells)

    out = tmp_path / "out"
    monkeypatch.setenv("MAGNUS_MPC_FAST", "1")
    monkeypatch.setenv("MAGNUS_MPC_OUT", str(out))
    monkeypatch.delenv("DISPLAY", raising=False)
    client = NotebookClient(nb, timeout=600, kernel_name=venv_kernel,
                            resources={"metadata": {"path": str(ROOT)}})
    client.execute()  # raises CellExecutionError on the first failing cell

    text = "\n".join(o.get("text", "") for c in nb.cells if c.cell_type == "code"
                     for o in c.get("outputs", []) if o.get("output_type") == "stream")
    assert "FAST_MODE=True" in text  # the parameter reached the kernel
    figures = list((out / script.stem).glob("*.png"))
    assert figures, f"{script.stem} wrote no figure to {out}"
    if script.stem == "02_tune_mpc":
        # the saved tuning loads, and holds exactly the knobs the choice was made over
        # (not the economic term's: its calm sweep is an illustration, and the calm winner
        # cost turbulent-10 a sixth of its power)
        path = out / script.stem / "mpc_tuned.toml"
        MPCConfig.from_toml(path)
        assert set(load_toml_section(path, "mpc")) == {"q_position", "q_velocity",
                                                        "horizon_s"}
