"""Seams between facade panels: the gap and kink metrics on analytic surfaces, the seam sampling of the
3 x 3 facade, the consensus target, and a coarse two-panel facade whose seam shrinks when the two
panels are designed together."""
import json

import numpy as np
import pytest
from conftest import coarse_facade

from flexmold_jax import experiment, facade
from flexmold_jax.design import Target
from flexmold_jax.design.seams import (Seam, SeamOptions, consensus_points, facade_seams, footprint, seam_metrics,
                                       seam_target, surface_samples, to_facade, vertex_normals)
from flexmold_jax.geometry import panels


def grid_mesh(f, h=0.01, half=0.1, shift=0.0):
    """A triangulated height field y = f(x, z) over |x|, |z| <= half on a grid of cells h (shifted by
    ``shift`` m in x and z, so two meshes of one surface do not share vertices)."""
    g = np.arange(-half - shift, half + h, h) + shift
    X, Z = np.meshgrid(g, g, indexing="ij")
    x = np.column_stack([X.ravel(), f(X.ravel(), Z.ravel()), Z.ravel()])
    n = len(g)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    F = np.concatenate([np.stack([a, a + 1, a + n + 1], 1), np.stack([a, a + n + 1, a + n], 1)])
    return x, F


def edge_seam(f, samples=21):
    """A seam along x = 0, |z| <= 0.05, on the design surface y = f (one row, the edge)."""
    z = np.linspace(-0.05, 0.05, samples)
    P = np.column_stack([np.zeros_like(z), f(np.zeros_like(z), z), z])
    return Seam("A", "B", P[None], np.zeros(1))


def measure(seam, A, B):
    return seam_metrics(seam, surface_samples(*A, seam.points.reshape(-1, 3)),
                        surface_samples(*B, seam.points.reshape(-1, 3)))


def test_gap_and_kink_of_two_planes_are_exact():
    gap, theta = 0.7e-3, np.radians(2.5)
    flat = lambda x, z: 0.0 * x
    tilted = lambda x, z: gap + np.tan(theta) * x
    m = measure(edge_seam(flat), grid_mesh(flat), grid_mesh(tilted, shift=0.0037))
    # the design-surface point lies on A; its closest point on B's plane is g cos(theta) away
    assert m["gap_mean_mm"] == pytest.approx(1e3 * gap * np.cos(theta), rel=1e-9)
    assert m["gap_max_mm"] == pytest.approx(1e3 * gap * np.cos(theta), rel=1e-9)
    assert m["kink_mean_deg"] == pytest.approx(2.5, abs=1e-9) and m["kink_max_deg"] == pytest.approx(2.5, abs=1e-9)


def test_one_curved_surface_meshed_twice_has_no_kink():
    """Interpolated vertex normals: two 10 mm meshes of one cylinder (R = 0.3 m) meet without a kink;
    their flat faces alone differ by up to h / (2 R) = 0.95 degrees."""
    R = 0.3
    cyl = lambda x, z: R - np.sqrt(R**2 - (x + 0.05) ** 2)
    A, B = grid_mesh(cyl), grid_mesh(cyl, shift=0.0043)
    m = measure(edge_seam(cyl), A, B)
    assert m["kink_max_deg"] < 0.05 and m["gap_max_mm"] < 0.05
    n = vertex_normals(*A)
    x = A[0]
    exact = np.column_stack([-(x[:, 0] + 0.05), np.sqrt(R**2 - (x[:, 0] + 0.05) ** 2), 0 * x[:, 0]]) / R
    inner = np.all(np.abs(x[:, [0, 2]]) < 0.095, axis=1)  # a boundary vertex sees its faces on one side
    angle = np.degrees(np.arccos(np.clip(np.sum(n[inner] * exact[inner], axis=1), -1, 1)))
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0) and angle.max() < 0.1  # O(h^2 / R^2); a face: h / (2 R)


def test_facade_seams_are_the_twelve_shared_edges_and_continuous():
    ps = [panels.get(f"P{k}") for k in range(1, 10)]
    opts = SeamOptions(rows=5, band=0.01, samples=21)
    seams = facade_seams(ps, opts)
    assert sorted(s.key for s in seams) == sorted(["P1-P2", "P2-P3", "P4-P5", "P5-P6", "P7-P8", "P8-P9", "P1-P4",
                                                     "P4-P7", "P2-P5", "P5-P8", "P3-P6", "P6-P9"])
    for s in seams:
        assert s.points.shape == (5, 21, 3) and np.allclose(s.across, [-0.01, -0.005, 0.0, 0.005, 0.01])
        fa, fb = footprint(panels.get(s.a)), footprint(panels.get(s.b))
        axis = 0 if abs(fa[1] - fb[0]) < 1e-9 else 2  # x = const seam, else z = const
        line = fa[1] if axis == 0 else fa[3]
        assert np.allclose(s.edge[:, axis], line, atol=1e-12)
        # the facade surface: the two panels agree on their shared edge (each sampled from its own side)
        pb = panels.get(s.b)
        u = np.clip((s.edge[:, 0] - fb[0]) / (fb[1] - fb[0]), 0, 1)
        v = np.clip((fb[3] - s.edge[:, 2]) / (fb[3] - fb[2]), 0, 1)
        on_b = np.asarray(pb.surface(u, v)).reshape(-1, 3) + np.asarray(pb.offset)
        assert np.abs(on_b - s.edge).max() < 1e-9


def test_to_facade_inverts_the_pose():
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    t, offset = rng.normal(size=3), np.array([0.2, 0.05, -0.2])
    y = rng.normal(size=(7, 3))
    assert np.allclose(to_facade(y @ R.T + t, R, t, offset), y + offset, atol=1e-14)


def test_seam_target_keeps_the_panel_metrics_on_its_own_points():
    base = Target(np.zeros((4, 3)) + np.arange(4)[:, None] * 1e-3)
    extra = np.ones((3, 3))
    tg = seam_target(base, extra, weight=2.0)
    assert tg.n_panel == 4 and tg.points.shape == (7, 3) and np.allclose(tg.panel_posed, base.points)
    assert np.allclose(tg.weights[4:], 2.0 * 0.25) and np.allclose(tg.with_pose(np.eye(3), np.ones(3)).n_panel, 4)
    a, b = (np.zeros((3, 3)), None), (np.full((3, 3), 2.0), None)
    assert np.allclose(consensus_points(a, b), 1.0)
    with pytest.raises(ValueError, match="n_panel"):
        Target(np.zeros((2, 3)), n_panel=3)


@pytest.mark.parametrize("field,value", [("passes", -1), ("passes", 10**6), ("rounds", 0), ("rows", 4),
                                         ("weight", float("nan")), ("band", 0.2), ("samples", 1.5)])
def test_bad_seam_options_are_refused(field, value):
    with pytest.raises(ValueError, match=f"{field}"):
        SeamOptions(**{field: value})


# a coarse two-panel facade (P5 above P8 share an edge): two rounds alone, then one seam pass of two
def two(weight: float) -> str:
    return coarse_facade(rounds=2, max_steps=6, seams=f"passes = 1\nrounds = 2\nweight = {weight}")


@pytest.mark.slow  # about 6 minutes on two cores: four coarse designs on a LocalCluster
def test_a_seam_pass_shrinks_the_seam_of_two_coarse_panels(tmp_path):
    cfg_path = tmp_path / "two.toml"
    cfg_path.write_text(two(SeamOptions().weight))
    cfg = experiment.load_facade_config(cfg_path)
    record = facade.run_facade(cfg, tmp_path / "out", workers=2, progress=False)
    assert record["n_failed"] == 0 and len(record["passes"]) == 2
    alone, together = (p["seams"][0] for p in record["passes"])
    assert alone["panels"] == ["P5", "P8"]
    assert together["gap_mean_mm"] < 0.8 * alone["gap_mean_mm"]
    for a, b in zip(record["passes"][0]["panels"], record["passes"][1]["panels"]):
        assert b["mae_mm"] < 1.25 * a["mae_mm"]  # the seam costs the panels little
    # the last pass in OUT/<panel>, the one before in OUT/passes/0/<panel>, the picture and the report
    out = tmp_path / "out"
    assert (out / "P5" / "verification.vtu").is_file() and (out / "passes" / "0" / "P8" / "run.json").is_file()
    assert json.loads((out / "P8" / "run.json").read_text())["facade_pass"] == 1
    assert (out / "assembled.png").stat().st_size > 10_000
    assert "| P5-P8 |" in (out / "facade.md").read_text()
