"""Mesh construction and validation: every bad input gives a clear MeshError."""
import numpy as np
import pytest

from flexmold_jax import Mesh, MeshError, rectangle, rectangle_by_edge
from flexmold_jax import mesh as fmesh
from flexmold_jax.geometry.polyline import closest_on_polyline


def test_rectangle_topology_counts_and_orientation():
    nx, nz = 6, 5
    for pattern in ("regular", "alternating"):
        m = rectangle(0.3, 0.2, nx, nz, pattern=pattern, jitter=0.1)
        assert m.n_faces == 2 * (nx - 1) * (nz - 1)
        # Euler: V - E + F = 1 for a disc
        assert m.n_vertices - m.edges.shape[0] + m.n_faces == 1
        x = m.V_rest[m.F]
        assert np.all(np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])[:, 1] > 0)
        assert m.boundary_vertex.sum() == 2 * (nx + nz) - 4
        # every opposite vertex really is the third vertex of a face sharing the edge
        for f in range(m.n_faces):
            for i in range(3):
                o = m.opposite[f, i]
                if o < 0:
                    continue
                a, b = m.F[f, (i + 1) % 3], m.F[f, (i + 2) % 3]
                assert any({a, b, o} == set(g) for g in m.F.tolist())


def test_rectangle_by_edge_spacing():
    m = rectangle_by_edge(0.66, 0.88, 0.02)
    assert abs(m.mean_edge_length - 0.02) < 0.01


def _square():
    V = np.array([[0, 0, 0], [0, 0, 1], [1, 0, 0], [1, 0, 1.0]])
    F = np.array([[0, 1, 2], [1, 3, 2]])
    return V, F


@pytest.mark.parametrize("mutate, match", [
    (lambda V, F: (np.where(V == 1, np.nan, V), F), "NaN"),
    (lambda V, F: (V, F + 2), "indices"),
    (lambda V, F: (V, np.array([[0, 1, 1], [1, 3, 2]])), "repeat"),
    (lambda V, F: (np.array([[0, 0, 0], [0, 0, 1], [0, 0, 2], [1, 0, 1.0]]), np.array([[0, 1, 2], [1, 3, 2]])), "zero area"),
    (lambda V, F: (V, np.array([[0, 1, 2], [1, 2, 3]])), "orientation"),
    (lambda V, F: (V, F[:, :2]), "shape"),
    (lambda V, F: (np.vstack([V, [[5, 5, 5]]]), F), "no face"),
])
def test_bad_meshes_raise_clear_errors(mutate, match):
    with pytest.raises(MeshError, match=match):
        Mesh.from_arrays(*mutate(*_square()))


def test_non_manifold_edge_is_rejected():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 0, 1], [0, 1, 0], [0, -1, 0.0]])
    F = np.array([[0, 1, 2], [1, 0, 3], [1, 0, 4]])
    with pytest.raises(MeshError, match="non-manifold"):
        Mesh.from_arrays(V, F)


def test_mesh_cache_computes_once_and_forgets_a_collected_mesh():
    """A MeshCache builds a value once per mesh object and key, and drops a mesh's entries when
    the mesh is garbage collected (or on clear())."""
    import gc

    from flexmold_jax.mesh import MeshCache

    cache, builds = MeshCache("test values"), []
    mesh = rectangle(0.2, 0.1, 4, 3)
    build = lambda: builds.append(1) or np.zeros(3)  # noqa: E731
    first = cache.get(mesh, "zeros", build)
    assert cache.get(mesh, "zeros", build) is first and len(builds) == 1 and len(cache) == 1
    other = rectangle(0.2, 0.1, 4, 3)  # equal arrays, another object: its own entry
    assert cache.get(other, "zeros", build) is not first and len(builds) == 2
    del mesh
    gc.collect()
    assert len(cache) == 1
    cache.clear()
    assert len(cache) == 0


def _strip_faces(mesh, line, reach, others):
    """Corners (k, 3, 2) in plan of the faces whose centroid lies within ``reach`` of ``line``, more
    than 30 mm from the ``others`` (where strips cross, the earlier one's nodes take over) and more
    than 15 mm from the line's ends (where the strip continues beyond them)."""
    P = mesh.V_rest[mesh.F][:, :, [0, 2]]
    c = P.mean(1)
    away = np.all([closest_on_polyline(o, c).distance > 0.03 for o in others], axis=0)
    away &= np.linalg.norm(c[:, None] - line[[0, -1]], axis=2).min(1) > 0.015
    return P[(closest_on_polyline(line, c).distance < reach) & away]


def test_strip_mesh_fills_the_rectangle_and_resolves_each_strip():
    xs, zs = fmesh.graded_coordinates(0.4, 0.02, 0.1, 0.04), fmesh.graded_coordinates(0.5, 0.02, 0.1, 0.04)
    lines = [np.array([[0.08, -0.1], [0.1, 0.0], [0.07, 0.1]]), np.array([[-0.1, 0.09], [0.1, 0.06]])]
    m = fmesh.strip_mesh(xs, zs, lines, across=0.002, along=0.008, half_width=0.01)
    V = m.V_rest
    normals = np.cross(V[m.F[:, 1]] - V[m.F[:, 0]], V[m.F[:, 2]] - V[m.F[:, 0]])
    assert np.all(normals[:, 1] > 0) and np.allclose(normals[:, [0, 2]], 0)
    assert np.isclose(0.5 * normals[:, 1].sum(), 0.4 * 0.5)  # the triangles tile the rectangle
    bv = V[m.boundary_vertex]
    on_edge = np.isclose(np.abs(bv[:, 0]), 0.2) | np.isclose(np.abs(bv[:, 2]), 0.25)
    assert on_edge.all() and np.isclose(np.abs(V[:, 0]).max(), 0.2)
    for i, line in enumerate(lines):
        tri = _strip_faces(m, line, 0.008, lines[:i] + lines[i + 1:])
        assert len(tri) > 100
        # within a strip, every triangle fits between two neighbouring offset lines and two stations
        # (offsets follow the interpolated normals, so at a kink they are 1 % off the distance)
        d = np.stack([closest_on_polyline(line, tri[:, k]).distance for k in range(3)], 1)
        assert np.ptp(d, axis=1).max() <= 0.002 * 1.01
        assert np.linalg.norm(tri - tri.mean(1, keepdims=True), axis=2).max() <= np.hypot(0.002, 0.008) * 1.01


def test_strip_mesh_cost_does_not_depend_on_the_boards_direction():
    """A frame of boards turned by 30 degrees costs the same nodes as one aligned with x and z
    (tensor-grid bands would widen to cover each turned board)."""
    xs = zs = fmesh.graded_coordinates(0.6, 0.02, 0.15, 0.04)
    s = np.linspace(-0.1, 0.1, 11)
    frame = [np.stack([np.full_like(s, c), s], 1)[:, order] for c in (-0.1, 0.1) for order in ([0, 1], [1, 0])]
    turn = np.array([[np.cos(0.5236), -np.sin(0.5236)], [np.sin(0.5236), np.cos(0.5236)]])
    counts = [fmesh.strip_mesh(xs, zs, [P @ R.T for P in frame], across=0.002, along=0.01, half_width=0.01).n_vertices
              for R in (np.eye(2), turn)]
    assert abs(counts[1] - counts[0]) < 0.05 * counts[0]


def test_strip_mesh_rejects_bad_strips():
    xs = zs = np.linspace(-0.1, 0.1, 11)
    with pytest.raises(fmesh.MeshError, match="across <= along"):
        fmesh.strip_mesh(xs, zs, [np.array([[0.0, -0.05], [0.0, 0.05]])], across=0.01, along=0.005, half_width=0.01)
    with pytest.raises(fmesh.MeshError, match="polyline"):
        fmesh.strip_mesh(xs, zs, [np.array([[0.0, 0.05]])], across=0.002, along=0.005, half_width=0.01)
