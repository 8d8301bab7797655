"""Mesh construction and validation: every bad input gives a clear MeshError."""
import numpy as np
import pytest

from flexmold_jax import Mesh, MeshError, rectangle, rectangle_by_edge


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
