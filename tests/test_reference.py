"""Parity with the original C++ LibShell (energies, gradients, Hessians, static equilibria).

Parametrised over every .npz in FLEXMOLD_REFERENCE_DIR: files with ``hess_vals`` are
energy cases, files with ``pinned`` are static cases. A missing or empty folder fails.
"""
import numpy as np
import pytest
import scipy.sparse as sp

from conftest import load_reference, reference_files
from flexmold_jax import Material, Mesh, energy_gradient, energy_hessian, energy_parts, solve_equilibrium

pytestmark = pytest.mark.reference
LARGE = 5000  # static cases with more vertices are marked slow (CI budget); `pytest -m reference` runs all


def _param(f):
    if f is None:
        return pytest.param(None, id="MISSING")
    with np.load(f) as d:
        big = "pinned" in d and d["V_rest"].shape[0] > LARGE
    return pytest.param(f, id=f.stem, marks=[pytest.mark.slow] if big else [])


FILES = [_param(f) for f in reference_files()] or [_param(None)]


def _case(path):
    d = load_reference(path)
    mesh = Mesh.from_arrays(d["V_rest"], d["F"])
    mat = Material(float(d["E"]), float(d["nu"]), float(d["h"]), float(d["rho"]))
    return d, mesh, mat, float(d["p"]), float(d["g"])


def _rel(a, b):
    return np.linalg.norm(np.asarray(a) - b) / max(np.linalg.norm(b), 1e-300)


@pytest.mark.parametrize("path", FILES)
def test_reference_case(path):
    d, mesh, mat, p, g = _case(path)
    if "hess_vals" in d:
        _check_energy_case(d, mesh, mat, p, g)
    elif "pinned" in d:
        _check_static_case(d, mesh, mat, p, g)
    else:
        pytest.fail(f"{path}: neither an energy case (hess_vals) nor a static case (pinned)")


def _check_energy_case(d, mesh, mat, p, g):
    parts = energy_parts(mesh, mat, d["V"], p, g)
    for key in ("stretch", "bend", "pressure", "gravity", "total"):
        ref = float(d[f"energy_{key}"])
        assert abs(float(parts[key]) - ref) <= 1e-12 * max(abs(ref), 1e-300) or ref == float(parts[key]), key
    assert _rel(energy_gradient(mesh, mat, d["V"], p, g), d["grad"]) <= 1e-10
    n = 3 * mesh.n_vertices
    H_ref = sp.coo_matrix((d["hess_vals"], (d["hess_rows"], d["hess_cols"])), shape=(n, n)).tocsr()
    H = energy_hessian(mesh, mat, d["V"], p, g)
    assert sp.linalg.norm(H - H_ref) <= 1e-10 * sp.linalg.norm(H_ref)


def _check_static_case(d, mesh, mat, p, g):
    sol = solve_equilibrium(mesh, mat, d["V_init"], d["pinned"], p, g)
    assert sol.converged, sol.summary()
    assert np.abs(sol.x - d["V"]).max() <= 1e-8
    assert np.array_equal(sol.x[d["pinned"]], d["V_init"][d["pinned"]])
    free = ~np.repeat(d["pinned"], 3)
    g_ref_state = np.asarray(energy_gradient(mesh, mat, d["V"], p, g))
    assert np.abs(g_ref_state[free]).max() < 1e-6
