"""Contact geometry: first-touch projection (no slip from the moment of contact) and support bands."""
import dataclasses

import numpy as np
import pytest

from flexmold_jax.machine import MembraneConfig, default_scene, project_to_pipes, segment_distances
from flexmold_jax.machine.contact import first_touch, path_depth
from flexmold_jax.mesh import MeshError, banded_coordinates

R = 0.0065
PIPE = np.array([[[0.0, 0.0, -0.1], [0.0, 0.0, 0.1]]])  # a straight pipe along z through the origin


def test_first_touch_is_where_a_straight_path_meets_the_pipe():
    # path P(t) = A + t (B - A) in the x-y plane; |P(t)| = R solved in closed form
    A, B = np.array([[0.012, 0.010, 0.03]]), np.array([[0.0, 0.004, 0.03]])
    u, v = A[0, :2], B[0, :2] - A[0, :2]
    a, b, c = v @ v, 2 * u @ v, u @ u - R**2
    t = (-b - np.sqrt(b * b - 4 * a * c)) / (2 * a)
    expected = A[0] + t * (B[0] - A[0])
    got = first_touch(A, B, PIPE, np.array([R]))[0][0]
    assert np.linalg.norm(got - expected) < 1e-10
    assert abs(np.hypot(got[0], got[1]) - R) < 1e-12


def test_a_point_midway_between_two_boards_is_at_its_true_distance():
    """Two parallel boards 0.26 m apart: the midpoint is equidistant from both, and the mean of
    the two feet (the kink rule for one polyline) would lie on the point itself (distance ~0,
    a spurious contact in the middle of the panel). Brute-force distance: 0.13 m."""
    boards = np.array([[[0.13, 0.05, -0.1], [0.13, 0.05, 0.1]], [[-0.13, 0.05, -0.1], [-0.13, 0.05, 0.1]]])
    X = np.array([[0.0, 0.05, 0.0], [0.0, 0.0, 0.0]])
    d, c, _ = segment_distances(X, boards)
    assert np.allclose(d, [0.13, np.hypot(0.13, 0.05)], atol=1e-12)
    assert np.allclose(np.abs(c[:, 0]), 0.13)
    hit = project_to_pipes(X, np.ones(2, bool), boards, np.array([R, R])).hit
    assert not hit.any()


def test_projection_uses_the_path_only_for_vertices_that_crossed_during_the_step():
    X = np.array([[0.0, 0.005, 0.0], [0.003, 0.004, 0.02], [0.0, 0.02, 0.0]])  # two inside, one outside
    X_prev = np.array([[0.01, 0.01, 0.0], [0.003, 0.0045, 0.02], [0.0, 0.03, 0.0]])  # the second was inside already
    free = np.ones(3, bool)
    hit, radial, _, depth, touched = project_to_pipes(X, free, PIPE, np.array([R]))
    hit2, path, _, depth2, touched2 = project_to_pipes(X, free, PIPE, np.array([R]), X_prev=X_prev)
    assert hit.tolist() == hit2.tolist() == [True, True, False] and np.array_equal(depth, depth2)
    assert not touched.any() and touched2.tolist() == [True, False, False]
    assert np.allclose(path[1], radial[1]) and np.array_equal(path[2], X[2])
    assert np.linalg.norm(path[0] - first_touch(X_prev[:1], X[:1], PIPE, np.array([R]))[0][0]) < 1e-12
    assert np.linalg.norm(path[0] - radial[0]) > 1e-3  # an oblique approach sticks well before the radial point
    d, _, _ = segment_distances(path[hit2], PIPE)
    assert np.allclose(d, R, atol=1e-12)


def test_path_depth_sees_a_path_that_crosses_a_pipe_between_its_ends():
    # three vertical paths 30 mm down past the pipe (axis z through the origin): through its axis,
    # off-axis by x0 = 4 mm (deepest point R - x0), and clear of it (x0 = 8 mm > R)
    x0 = np.array([0.0, 0.004, 0.008])
    A = np.stack([x0, np.full(3, 0.015), np.zeros(3)], 1)
    B = A - [0.0, 0.03, 0.0]
    spacing = 1e-4  # samples 0.1 mm apart: the deepest one within 0.1 mm of the deepest point
    depth = path_depth(A, B, np.ones(3, bool), PIPE, np.array([R]), spacing)
    assert np.all(segment_distances(A, PIPE)[0] > R) and np.all(segment_distances(B, PIPE)[0] > R)  # ends outside
    np.testing.assert_allclose(depth[:2], R - x0[:2], atol=spacing)
    assert depth[2] < 0
    assert np.all(path_depth(A, B, np.zeros(3, bool), PIPE, np.array([R]), spacing) == -np.inf)  # pinned: not sampled


def test_banded_coordinates_resolve_the_bands_and_end_at_the_clamp():
    bands = [(0.11, 0.15), (-0.15, -0.11)]
    x = banded_coordinates(0.66, 0.02, 0.17, 0.03, bands, 0.002)
    h = np.diff(x)
    assert x[0] == -0.33 and x[-1] == 0.33 and np.all(h > 0) and np.allclose(x, -x[::-1])
    mid = 0.5 * (x[1:] + x[:-1])
    in_band = np.any([(mid > lo) & (mid < hi) for lo, hi in bands], axis=0)
    assert in_band.sum() >= 2 * 0.04 / 0.002 - 2 and h[in_band].max() <= 0.002 + 1e-12
    assert h.max() <= 0.03 * 1.1 and max(np.max(h[1:] / h[:-1]), np.max(h[:-1] / h[1:])) <= 1 / 0.75 + 1e-9  # growth 1.25
    with pytest.raises(MeshError, match="lo <= hi"):
        banded_coordinates(0.66, 0.02, 0.17, 0.03, [(0.15, 0.11)], 0.002)


def test_scene_refinement_follows_the_supports_and_survives_support_moves():
    membrane = MembraneConfig(edge=0.02, coarse_edge=0.03, band_edge=0.002, band_half_width=0.02)
    sc = default_scene(membrane=membrane)
    assert all(np.array_equal(line, s.array[:, [0, 2]]) for line, s in zip(sc.membrane.band_lines, sc.supports))
    # strips: along the board at x = 0.13 (away from the corners) every triangle within the core of the
    # strip (6 mm either side) is at most 2 mm wide across it, and at most 2 mm x 1.25^k beyond
    P = sc.mesh.V_rest[sc.mesh.F]
    c = P.mean(1)
    core = (np.abs(c[:, 0] - 0.13) < membrane.band_core - 0.002) & (np.abs(c[:, 2]) < 0.09)
    assert core.sum() > 100 and np.ptp(P[core][:, :, 0], axis=1).max() <= 0.002 + 1e-9
    strip = (np.abs(c[:, 0] - 0.13) < 0.018) & (np.abs(c[:, 2]) < 0.09)
    assert np.ptp(P[strip][:, :, 0], axis=1).max() <= 0.002 + 0.25 * (0.02 - membrane.band_core) + 1e-9
    # the grid layout: x-lines every 2 mm across the same board, over the whole membrane
    grid = default_scene(membrane=dataclasses.replace(membrane, layout="grid"))
    for axis in (0, 2):
        assert np.allclose(sorted(grid.membrane.bands(axis)), [(-0.15, -0.11), (0.11, 0.15)])
    xs = np.unique(np.round(grid.mesh.V_rest[:, 0], 12))
    near = xs[np.abs(xs - 0.13) < 0.02]
    assert np.diff(near).max() <= 0.002 + 1e-12
    moved = tuple(dataclasses.replace(s, points=tuple(map(tuple, s.array + [0.002, 0.0, 0.0]))) for s in sc.supports)
    for scene in (sc, grid):
        # a design's boards move, its mesh stays
        assert dataclasses.replace(scene, supports=moved).mesh is scene.mesh
    with pytest.raises(ValueError, match="band_edge"):
        MembraneConfig(edge=0.01, band_edge=-0.002)
    assert MembraneConfig(edge=0.01, band_edge=0).band_edge is None  # TOML's way to switch bands off
    assert MembraneConfig(edge=0.04).coarse_edge == 0.04  # the default coarse edge never undercuts edge


def _brute_distances(X, segments):
    """(n, S) point-segment distances, every pair, numpy."""
    A, B = segments[:, 0], segments[:, 1]
    t = np.clip(np.einsum("nsk,sk->ns", X[:, None] - A, B - A) / np.sum((B - A) ** 2, axis=1), 0, 1)
    return np.linalg.norm(X[:, None] - (A + t[..., None] * (B - A)), axis=2)


@pytest.mark.parametrize("within", [None, 0.02])
def test_segment_distances_equal_the_brute_force_minimum(within):
    """Points near the curves, at their kinks, between boards and far away: the distance is the
    minimum over every segment (with ``within``, at least wherever that minimum is within it)."""
    rng = np.random.default_rng(3)
    s = np.linspace(-0.12, 0.12, 31)
    curves = [np.stack([np.full_like(s, x) + 0.004 * np.sin(40 * s), 0.05 + 0.02 * s ** 2 * 30, s], 1)
              for x in (-0.13, 0.13)]
    curves += [np.stack([s, 0.05 + 0.003 * np.cos(30 * s), np.full_like(s, z)], 1) for z in (-0.13, 0.13)]
    segments = np.concatenate([np.stack([c[:-1], c[1:]], 1) for c in curves])
    X = np.concatenate([rng.uniform([-0.3, -0.1, -0.3], [0.3, 0.2, 0.3], (3000, 3)),  # anywhere
                        np.concatenate(curves) + rng.normal(0, 0.006, (124, 3)),  # near the curves
                        np.concatenate(curves) + [0.0, 0.0065, 0.0]])  # above the kinks
    d, c, seg = segment_distances(X, segments, within=within)
    D = _brute_distances(X, segments)
    best = D.min(axis=1)
    measured = np.isfinite(d)
    assert np.all(measured[best <= (np.inf if within is None else within)]) and measured.sum() > 200
    # above a kink the two nearest segments tie, and the foot is the mean of theirs (nearer by
    # ~1e-8 m); everywhere else d is the brute-force minimum
    second = np.sort(D, axis=1)[:, 1]
    tie = second ** 2 - best ** 2 <= 1e-9 * best ** 2
    near = measured & ~tie
    assert tie.sum() > 50
    np.testing.assert_allclose(d[near], best[near], rtol=0, atol=1e-12)
    np.testing.assert_allclose(d[tie & measured], best[tie & measured], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(X[near] - c[near], axis=1), d[near], atol=1e-12)
    assert np.all(D[near, seg[near]] <= best[near] + 1e-9)  # the reported segment is (one of) the nearest


def test_polyline_closest_points_in_numpy_and_jax_agree_with_dense_sampling():
    """segment_feet is one expression for numpy and jax.numpy: the same values; closest_on_polyline's
    distance, foot and arc length match a dense sampling of the polyline."""
    import jax
    import jax.numpy as jnp

    from flexmold_jax.geometry.polyline import closest_on_polyline, segment_feet

    rng = np.random.default_rng(5)
    P = np.cumsum(rng.normal(0, 0.05, (9, 3)), axis=0)
    X = P[rng.integers(0, 8, 50)] + rng.normal(0, 0.02, (50, 3))
    for a, b in zip(segment_feet(X, P[:-1], P[1:]), jax.jit(lambda *a: segment_feet(*a, jnp))(X, P[:-1], P[1:])):
        np.testing.assert_allclose(a, np.asarray(b), rtol=1e-15, atol=1e-16)
    hit = closest_on_polyline(P, X)
    L = np.linalg.norm(np.diff(P, axis=0), axis=1)
    u = np.linspace(0, 1, 20001)
    dense = np.concatenate([P[i] + u[:, None] * (P[i + 1] - P[i]) for i in range(len(L))])
    arc = np.concatenate([np.cumsum(np.r_[0, L])[i] + u * L[i] for i in range(len(L))])
    j = np.argmin(np.linalg.norm(X[:, None] - dense[None], axis=2), axis=1)
    step = L.max() / 20000
    np.testing.assert_allclose(hit.distance, np.linalg.norm(X - dense[j], axis=1), atol=step)
    np.testing.assert_allclose(hit.distance, np.linalg.norm(X - hit.foot, axis=1), atol=1e-15)
    np.testing.assert_allclose(hit.arc, arc[j], atol=2 * step)


@pytest.mark.parametrize("edge_depth", [0.0, 0.002])
def test_edge_test_finds_every_edge_sample_inside_a_pipe(edge_depth):
    """On a mesh coarser than the pipe, edges pass through it between their vertices. Only edges
    near a pipe are sampled (the rest cannot reach it): the hits and depths must equal a
    brute-force test of every edge's samples at 1/4, 1/2, 3/4, the nearer free endpoint hit,
    counting a sample only where it is deeper than ``edge_depth`` and then by its depth beyond it."""
    from flexmold_jax import rectangle

    mesh = rectangle(0.2, 0.2, 8, 8)  # 28.6 mm edges, no vertex on the pipe's axis x = 0
    rng = np.random.default_rng(5)
    X = mesh.V_rest + np.stack([np.zeros(mesh.n_vertices), rng.uniform(0.0005, 0.008, mesh.n_vertices),
                                np.zeros(mesh.n_vertices)], 1)
    free = ~mesh.boundary_vertex
    E = mesh.edges
    got = project_to_pipes(X, free, PIPE, np.array([R]), edges=E, edge_depth=edge_depth)
    d = _brute_distances(X, PIPE)[:, 0]
    hit, depth = free & (d < R), np.where(free, R - d, -np.inf)
    near = np.where(d[E[:, 0]] <= d[E[:, 1]], E[:, 0], E[:, 1])
    pick = np.where(free[near], near, np.where(near == E[:, 0], E[:, 1], E[:, 0]))
    for t in (0.25, 0.5, 0.75):
        de = _brute_distances((1 - t) * X[E[:, 0]] + t * X[E[:, 1]], PIPE)[:, 0]
        inside = (de < R - edge_depth) & free[pick]
        hit[pick[inside]] = True
        np.maximum.at(depth, pick[inside], (R - de - edge_depth)[inside])
    edge_only = hit & ~(free & (d < R))
    assert edge_only.sum() >= 3  # the case this test is about: contacts that only an edge sees
    if edge_depth:  # and some that the threshold leaves to the vertex test
        assert (project_to_pipes(X, free, PIPE, np.array([R]), edges=E).hit & ~got.hit).sum() >= 2
    assert np.array_equal(got.hit, hit)
    measured = np.isfinite(got.depth)  # free vertices within reach of the pipe
    assert np.all(depth[~measured] < 0) and measured.sum() > 10
    np.testing.assert_allclose(got.depth[measured], depth[measured], atol=1e-12)
