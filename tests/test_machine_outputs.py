"""Optimal pressure against a reachable target, the panel weight, and the machine's output files."""
import meshio
import numpy as np
import pytest

from flexmold_jax.design import Target, optimal_pressure
from flexmold_jax.machine import MembraneConfig, deflate, default_scene
from flexmold_jax.output import render_deflation, write_deflation
from flexmold_jax.machine.deflate import panel_load

COARSE = MembraneConfig(edge=0.02, coarse_edge=None, band_edge=None)


@pytest.fixture(scope="module")
def scene():
    return default_scene(membrane=COARSE)


@pytest.fixture(scope="module")
def made(scene):
    return deflate(scene, p=-800.0)


def test_optimal_pressure_recovers_the_pressure_that_made_the_target(scene, made):
    """The target is the machine's own membrane at -800 Pa: p* must come back to it."""
    inside = scene.panel_mask(scene.mesh.V_rest) & ~made.pinned
    res = optimal_pressure(scene, Target(made.x[inside]), p0=-1000.0)
    assert abs(res.p_star + 800.0) < 5.0, res.history
    assert res.D < 1e-3 * res.history[0][1]
    assert res.deflation.pressure == pytest.approx(res.p_star)


def test_panel_weight_is_the_weight_of_the_panel_region(scene):
    weighted = default_scene(membrane=COARSE, panel_weight=70.0)
    load = panel_load(weighted)
    assert panel_load(scene) is None
    hx, hz = weighted.panel_half_size
    # lumped vertex areas of the vertices inside the region: the region's area to within one cell row
    h = COARSE.edge
    assert 70.0 * (2 * hx - h) * (2 * hz - h) <= load.sum() <= 70.0 * (2 * hx + h) * (2 * hz + h)
    assert np.all(load[~weighted.panel_mask()] == 0)


def test_writers_round_trip(scene, made, tmp_path):
    res = made
    paths = write_deflation(scene, res, tmp_path)
    for p in paths:
        m = meshio.read(p)
        assert np.allclose(m.points, res.x, atol=1e-12)
        assert np.array_equal(np.asarray(m.point_data["pinned"]).astype(bool).ravel(), res.pinned)
        assert np.array_equal(np.asarray(m.point_data["contact_curve"]).ravel(), res.contact_curve)
    png = render_deflation(scene, res, tmp_path / "membrane.png")
    assert png.stat().st_size > 10_000
