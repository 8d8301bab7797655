"""A small slice of the stability stress test (experiments/stress.py), through its CLI.

Every case either converges (residual < tol, reported and recomputed, finite positions) or returns
a named non-converged Status with a RuntimeWarning, never NaN positions; bad input raises the
expected exception type with a message and writes nothing.
"""
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

import flexmold_jax as fj

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("flexmold_stress", ROOT / "experiments" / "stress.py")
stress = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = stress  # dataclasses look their module up
_spec.loader.exec_module(stress)

CASES = stress.small_cases()
BAD = stress.bad_input_cases()


def _no_nan(token):
    raise AssertionError(f"stress.json holds {token}")


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """Run `python experiments/stress.py --out DIR --slice small` once (in process)."""
    out = tmp_path_factory.mktemp("stress")
    try:
        rc, error = stress.main(["--out", str(out), "--slice", "small"]), None
    except AssertionError as err:  # contract violated: the tables were written first
        rc, error = None, err
    data = json.loads((out / "stress.json").read_text(), parse_constant=_no_nan)
    return dict(rc=rc, error=error, data=data, md=(out / "stress.md").read_text(),
                runs={r["name"]: r for r in data["runs"]})


def test_cli_contract_and_tables(small_run):
    assert small_run["error"] is None, str(small_run["error"])
    assert small_run["rc"] == 0
    data, md = small_run["data"], small_run["md"]
    assert data["summary"]["n_runs"] == len(CASES) and data["summary"]["n_violations"] == 0
    assert data["summary"]["n_bad_input_ok"] == data["summary"]["n_bad_input"] == len(BAD)
    for r in data["runs"]:
        assert r["name"] in md and (r["converged"] or f"**{r['status']}**" in md)
    for b in data["bad_input"]:
        assert b["ok"] and b["wrote"] == [] and b["message"], b


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_case_converges_or_names_its_failure(small_run, case):
    r = small_run["runs"][case.name]
    assert r["finite"] is True, f"{case.name}: non-finite positions ({r['status']})"
    assert r["residual"] is not None and np.isfinite(r["residual"])
    if r["converged"]:
        assert r["status"] == "CONVERGED"
        assert r["residual"] < stress.TOL and r["residual_recomputed"] < stress.TOL, r
    else:
        assert r["status"] in fj.Status.__members__ and r["status"] != "CONVERGED", r["status"]
        assert r["status_message"] and r["warned"], f"{case.name}: silent failure {r['status']}"
    assert stress.contract_violations(r) == []


@pytest.mark.parametrize("name,fn,expected", BAD, ids=[b[0] for b in BAD])
def test_bad_input_raises(name, fn, expected, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(expected) as info:
        fn()
    assert str(info.value).strip(), f"{name}: {type(info.value).__name__} without a message"
    assert {p.name for p in tmp_path.iterdir()} <= {f"target{s}" for s in (".json", ".npz", ".obj", ".ply")}


def test_sliver_mesh_is_valid_and_thin():
    mesh = stress.sliver_rectangle(0.2, 0.2, 0.02, thinness=1e-4)
    assert mesh.n_vertices == 121
    assert stress.min_quality(mesh) < 1e-3
