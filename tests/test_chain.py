"""The whole design chain on TP1, no design steps: fit, supports, one deflation, the error against the panel.

Quadratic Weingarten fit of the extended panel -> four section-plane supports
(h0 of Eq. 7, clipped) -> inflate and deflate onto them -> ICP pose -> p*
(Eq. 11) on the interior sub-problem, all on a coarse graded membrane (edge
20 mm in the fine region, 40 mm toward the clamp). ``design_mold`` with
``max_steps=0`` stops there; its "initial" metrics are the Table-1 errors of
that membrane against TP1.

The bounds on the error are loose on purpose: after optimisation the paper
reports 0.41 / 2.03 mm (MAE / MAX) for TP1; a Weingarten start is a few times
that, and a 20 mm mesh adds its own error. The measured values are printed
(``pytest -s``) and attached to the test report (``record_property``).
"""
import numpy as np
import pytest

import flexmold_jax as fj
from flexmold_jax.design import WeingartenOptions
from flexmold_jax.design import DesignOptions, design_mold
from flexmold_jax.machine import MachineScene, MembraneConfig, default_scene, segment_distances

COARSE = MembraneConfig(edge=0.02, coarse_edge=0.04, fine_half_size=0.16, band_edge=None)
OPTIONS = DesignOptions(max_steps=0, rounds=1, verify=False, h0="eq7", weingarten=WeingartenOptions(relation="quadratic"))


@pytest.fixture(scope="module")
def design():
    return design_mold(fj.panels.get("TP1"), default_scene(membrane=COARSE), OPTIONS)


def test_chain_reports_the_deflated_membranes_error(design, record_property):
    m = design.metrics["initial"]
    summary = {k: m[k] for k in ("mae_mm", "max_mm", "rms_mm", "boundary_mae_mm")}
    summary.update(p_star_pa=design.p_star, h0_m=design.h0, h0_eq7_m=design.h0_eq7,
                   fit_rms_mm=1e3 * design.fit.rms_distance, fit_max_mm=1e3 * design.fit.max_distance,
                   vertices=design.scene.mesh.n_vertices,
                   **{f"{k}_s": v for k, v in design.timings.items()})
    for k, v in summary.items():
        record_property(k, v)
    print("\nTP1 chain (fit, supports, deflation, p*):", ", ".join(f"{k}={v:.4g}" for k, v in summary.items()))
    assert set(design.metrics) == {"initial", "optimized"}  # no verification run was asked for
    assert m["n_points"] == OPTIONS.target_samples**2
    assert np.isfinite([m["mae_mm"], m["max_mm"], m["rms_mm"]]).all()
    assert m["mae_mm"] < 3.0 and m["max_mm"] < 10.0
    assert m["mae_mm"] <= m["rms_mm"] <= m["max_mm"]


def test_chain_result_is_finite_and_p_star_is_admissible(design):
    assert np.isfinite(design.membrane).all() and design.membrane.shape == (design.scene.mesh.n_vertices, 3)
    lo, hi = OPTIONS.p_bounds
    assert np.isfinite(design.p_star) and lo <= design.p_star <= hi
    assert np.isfinite(design.R).all() and np.isfinite(design.t).all()
    assert np.allclose(design.R @ design.R.T, np.eye(3), atol=1e-12)
    assert design.fit.status == "converged" and design.fit.rms_distance < 1e-3
    assert 0 < design.h0 <= OPTIONS.max_h0  # Eq. 7 is clipped to what the machine can reach


def test_chain_supports_are_inside_the_machine(design):
    scene = design.scene
    assert isinstance(scene, MachineScene) and len(scene.supports) == 4  # constructing it validated them
    w, d = scene.membrane.width / 2, scene.membrane.depth / 2
    for i, s in enumerate(scene.supports):
        P, R = s.array, scene.contact_radius(i)
        assert np.isfinite(P).all()
        assert np.all(np.abs(P[:, 0]) <= w - R) and np.all(np.abs(P[:, 2]) <= d - R), f"support {i}"
        assert np.all(P[:, 1] <= scene.max_support_height) and np.all(P[:, 1] >= -scene.box_depth), f"support {i}"
    # with no design steps the supports are the initial ones
    for c, s0 in zip(design.curves, design.init.curves):
        assert np.allclose(c, s0, atol=1e-12)


def test_chain_membrane_does_not_enter_the_pipes(design):
    scene = design.scene
    R = scene.contact_radius()
    dist, _, _ = segment_distances(design.membrane, scene.segments[0])
    dist = np.asarray(dist)
    # contact vertices sit on the pipe surfaces (distance R); every other vertex stays outside them
    assert dist.min() >= R - 1e-6
    assert np.sum(np.abs(dist - R) < 1e-6) > 20  # the membrane does lie on the supports
    # the clamp is held
    b = scene.mesh.boundary_vertex
    assert np.array_equal(design.membrane[b], scene.mesh.V_rest[b])
