"""The derivative of a deflation through its contact history against central finite differences."""
import dataclasses

import numpy as np
import pytest

from flexmold_jax.machine import MembraneConfig, Sensor, Support, deflate, default_scene, square_supports
from flexmold_jax.machine.history import support_nodes, support_tangent

EPS = 1e-7  # m: small enough that the same vertices stick in the same load steps (asserted)


@pytest.fixture(scope="module")
def scene():
    # boards 30 mm short of the corners: where two boards meet, a vertex near both ends sticks on
    # whichever pipe is nearer, a kink of the map that central differences straddle. The
    # intermediate states are solved to 1e-9 N (not the default 1e-4 N), or their residual
    # (~3e-8 m) would swamp differences of 1e-7 m moves.
    sc = default_scene(membrane=MembraneConfig(edge=0.02, coarse_edge=None, band_edge=None),
                       supports=square_supports(corner_gap=0.03))
    return dataclasses.replace(sc, contact=dataclasses.replace(sc.contact, loose_tol=1e-9))


def _moved(scene, delta):
    sup = list(scene.supports)
    sup[0] = Support(tuple(map(tuple, (sup[0].array + delta).tolist())), sup[0].radius)
    return dataclasses.replace(scene, supports=tuple(sup))


@pytest.fixture(scope="module")
def recorded(scene):
    base = deflate(scene, record=True)
    return (base, *support_tangent(scene, base, final_state=True))


def test_support_tangent_matches_central_differences_of_the_deflation(scene, recorded):
    base, T, dX = recorded
    nodes, _ = support_nodes(scene)
    assert T.shape == dX.shape == (scene.mesh.n_vertices, 3, 3 * nodes.shape[0])
    assert not T[~base.contact].any()  # only stuck vertices have a stuck-position tangent
    direction = np.array([0.8, 0.6, 0.0])  # board 0 outward and up
    theta = np.zeros_like(nodes)
    theta[:len(scene.supports[0].array)] = direction
    pred = dX @ theta.ravel()
    plus, minus = deflate(_moved(scene, EPS * direction)), deflate(_moved(scene, -EPS * direction))
    events = lambda r: sorted((e["step"], e["vertex"]) for e in r.events)
    assert events(plus) == events(base) == events(minus), "the event sequence changed: lower EPS"
    fd = (plus.x - minus.x) / (2 * EPS)
    err = np.linalg.norm(fd - pred, axis=1)
    scale = np.linalg.norm(fd, axis=1).max()
    assert scale > 0.5  # the stuck membrane follows the board: O(1) per unit move
    # measured 1.8e-6 (x) and 3.2e-7 (y) of the largest response, separately
    assert err.max() < 1e-4 * scale, err.max() / scale
    assert np.abs(pred[base.contact] - (T @ theta.ravel())[base.contact]).max() == 0.0


def test_recording_leaves_the_deflation_unchanged_and_needs_a_history(scene):
    plain = default_scene(membrane=MembraneConfig(edge=0.03, coarse_edge=None, band_edge=None))
    a, b = deflate(plain), deflate(plain, record=True)
    assert a.history is None and len(b.history) > 0
    assert np.array_equal(a.x, b.x) and np.array_equal(a.pinned, b.pinned)
    assert sum(len(h["hit"]) for h in b.history) == len(b.events)
    with pytest.raises(ValueError, match="record=True"):
        support_tangent(plain, a)
    with pytest.raises(ValueError, match="sensor mode"):
        deflate(plain, sensor=Sensor(0.0, 0.0, 0.02), record=True)


def test_the_history_design_model_moves_stuck_vertices_by_the_tangent(scene, recorded):
    """contact_motion = "history": a step of the centerline nodes moves each design vertex by the
    tangent's prediction (the loop's merged corner nodes are the supports' own, as the gap leaves none)."""
    from flexmold_jax.design import Ablations, DesignOptions
    from flexmold_jax.design.parametrization import parametrize

    base, T, _ = recorded
    with pytest.raises(ValueError, match="parametrization"):
        Ablations(contact_motion="history", parametrization="vertex")
    opts = DesignOptions(ablation=Ablations(contact_motion="history"))
    param = parametrize(scene, base.x, base.contact_curve, opts, tangent=T)
    delta = np.random.default_rng(0).normal(size=param.nodes0.shape) * 1e-4
    assert param.nodes0.shape[0] * 3 == T.shape[2]
    np.testing.assert_allclose(param.move(delta), (T @ delta.ravel())[param.dof_index], rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="without the tangent"):
        parametrize(scene, base.x, base.contact_curve, opts).move(delta)
