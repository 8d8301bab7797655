"""The notebooks execute end to end (small settings; FLEXMOLD_NOTEBOOK_FULL=1 for full ones).

Each notebook asserts its own checks in its cells, so running it is a test. The kernels
share the suite's persistent JIT compilation cache (conftest.py turns it on, and its environment
variables reach the kernels), so a rerun skips compilation.
"""
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
EXPECTED = {"gradient_check", "solver_ablation", "resolution_study", "weingarten_ablation"}


def test_expected_notebooks_present():
    assert EXPECTED <= {p.stem for p in NOTEBOOKS}, f"missing notebooks: {EXPECTED - {p.stem for p in NOTEBOOKS}}"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path):
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}).execute()
