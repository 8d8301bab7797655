"""Table-1 accuracy metrics (MAE, MAPE, MAX, RMAX, per axis, boundary band)."""
import json

import numpy as np
import pytest

from flexmold_jax.design.metrics import boundary_points_mask, distances, error_vectors, table1_metrics

# the flat square y = 0 over [-1, 1]^2 in x-z, two triangles (normal +y)
SQUARE_X = np.array([[-1.0, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]])
SQUARE_F = np.array([[0, 2, 1], [0, 3, 2]])


def test_heights_above_a_flat_square_by_hand():
    h = np.array([1.0, 2.0, 3.0, 4.0]) * 1e-3
    P = np.array([[-0.5, h[0], -0.5], [0.5, h[1], -0.3], [0.2, h[2], 0.6], [-0.4, h[3], 0.1]])
    e = error_vectors(SQUARE_X, SQUARE_F, P)
    assert np.allclose(e, np.c_[np.zeros(4), -h, np.zeros(4)], rtol=0, atol=1e-15)
    assert np.allclose(distances(SQUARE_X, SQUARE_F, P), h, rtol=0, atol=1e-15)
    bbox = np.array([0.2, 0.01, 0.1])  # m
    m = table1_metrics(SQUARE_X, SQUARE_F, P, bbox=bbox)
    json.dumps(m)  # plain JSON-able
    assert np.isclose(m["mae_mm"], 2.5) and np.isclose(m["max_mm"], 4.0)
    assert np.isclose(m["rms_mm"], np.sqrt((1 + 4 + 9 + 16) / 4))
    assert np.isclose(m["y"]["mae_mm"], 2.5) and np.isclose(m["y"]["max_mm"], 4.0)
    for a in "xz":
        assert max(m[a]["mae_mm"], m[a]["max_mm"], m[a]["mape_pct"]) < 1e-12  # round-off only
    diag_mm = np.sqrt(200.0**2 + 10.0**2 + 100.0**2)  # = sqrt(50100) mm
    assert np.isclose(m["diagonal_mm"], diag_mm) and np.allclose(m["bbox_mm"], [200, 10, 100])
    assert np.isclose(m["mape_pct"], 100 * 2.5 / diag_mm)
    assert np.isclose(m["rmax_pct"], 100 * 4.0 / diag_mm)
    assert np.isclose(m["y"]["mape_pct"], 100 * 2.5 / 10)  # 25 %
    assert np.isclose(m["y"]["rmax_pct"], 100 * 4.0 / 10)  # 40 %
    assert m["n_points"] == 4
    # default box: the axis-aligned box of the points, 1000 x 3 x 1100 mm
    d = table1_metrics(SQUARE_X, SQUARE_F, P)
    assert np.allclose(d["bbox_mm"], [1000.0, 3.0, 1100.0])
    assert np.isclose(d["y"]["mape_pct"], 100 * 2.5 / 3.0)
    assert np.isclose(d["mape_pct"], 100 * 2.5 / np.sqrt(1000.0**2 + 3.0**2 + 1100.0**2))


def test_in_plane_offsets_split_per_axis():
    """Points beyond the square's edge x = 1: the closest point lies on that edge."""
    a = np.array([1.0, 3.0]) * 1e-3  # overhang along x, m
    h = np.array([4.0, 4.0]) * 1e-3  # height, m
    P = np.array([[1 + a[0], h[0], 0.2], [1 + a[1], h[1], -0.5]])
    e = error_vectors(SQUARE_X, SQUARE_F, P)
    assert np.allclose(e, np.c_[-a, -h, np.zeros(2)], rtol=0, atol=1e-15)
    bbox = np.array([0.1, 0.02, 0.05])
    m = table1_metrics(SQUARE_X, SQUARE_F, P, bbox=bbox)
    norms = np.hypot(a, h) * 1e3  # sqrt(17) mm and 5 mm
    assert np.isclose(m["mae_mm"], norms.mean()) and np.isclose(m["max_mm"], 5.0)
    assert np.isclose(m["x"]["mae_mm"], 2.0) and np.isclose(m["x"]["max_mm"], 3.0)
    assert np.isclose(m["y"]["mae_mm"], 4.0) and np.isclose(m["y"]["max_mm"], 4.0)
    assert m["z"]["max_mm"] < 1e-12
    assert np.isclose(m["x"]["mape_pct"], 100 * 2.0 / 100) and np.isclose(m["x"]["rmax_pct"], 100 * 3.0 / 100)
    assert np.isclose(m["y"]["mape_pct"], 100 * 4.0 / 20) and np.isclose(m["y"]["rmax_pct"], 100 * 4.0 / 20)
    diag_mm = np.sqrt(100.0**2 + 20.0**2 + 50.0**2)
    assert np.isclose(m["mape_pct"], 100 * norms.mean() / diag_mm)
    assert np.isclose(m["rmax_pct"], 100 * 5.0 / diag_mm)


def test_boundary_band():
    """A 11 x 11 grid of points 0.1 m wide; the outer ring sits 2 mm above the square, the rest 1 mm."""
    s = np.linspace(-0.05, 0.05, 11)
    X, Z = [v.ravel() for v in np.meshgrid(s, s, indexing="ij")]
    ring = (np.abs(X) > 0.0499) | (np.abs(Z) > 0.0499)
    P = np.c_[X, np.where(ring, 2e-3, 1e-3), Z]
    mask = boundary_points_mask(P, 0.005)
    assert np.array_equal(mask, ring)  # next ring is 10 mm in, outside a 5 mm band
    m = table1_metrics(SQUARE_X, SQUARE_F, P, boundary_band=0.005)
    assert np.isclose(m["boundary_mae_mm"], 2.0) and m["n_boundary_points"] == 40
    assert m["boundary_mae_mm"] > m["mae_mm"]
    # an explicit boundary sample: only the edge x = +0.05
    edge = np.c_[np.full(101, 0.05), np.full(101, 2e-3), np.linspace(-0.05, 0.05, 101)]
    m = table1_metrics(SQUARE_X, SQUARE_F, P, boundary_band=0.005, target_boundary=edge)
    assert m["n_boundary_points"] == 11 and np.isclose(m["boundary_mae_mm"], 2.0)
    m = table1_metrics(SQUARE_X, SQUARE_F, P, boundary_band=0.0)
    assert m["boundary_mae_mm"] is None and m["n_boundary_points"] == 0


def test_bad_input_raises():
    P = np.array([[0.0, 1e-3, 0.0], [0.1, 2e-3, 0.1]])
    with pytest.raises(ValueError):
        table1_metrics(SQUARE_X, SQUARE_F, P[:, :2])
    bad = P.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError):
        table1_metrics(SQUARE_X, SQUARE_F, bad)
    with pytest.raises(ValueError):
        table1_metrics(SQUARE_X, SQUARE_F, P, bbox=[1.0, 2.0])
