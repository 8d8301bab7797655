"""Mesh construction and validation: every bad input gives a clear MeshError."""
import numpy as np
import pytest

from flexmold_jax import Mesh, MeshError, rectangle, rectangle_by_edge
from flexmold_jax import mesh as fmesh
from flexmold_jax.geometry.polyline import closest_on_polyline
from flexmold_jax.machine import MembraneConfig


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


def _offsets_of(mesh, line, lo, hi):
    """Distances (mm, rounded to 1e-6 mm) to the straight ``line`` (along z) of the vertices within 30 mm
    of its middle whose distance lies in [lo, hi) m: the strip's rows there, plus any node Triangle added."""
    V = mesh.V_rest[:, [0, 2]]
    cp = closest_on_polyline(line, V)
    sel = (np.abs(V[:, 1] - line[:, 1].mean()) < 0.03) & (cp.distance >= lo) & (cp.distance < hi)
    return np.unique(np.round(cp.distance[sel] * 1e3, 6))


def test_strip_rows_survive_up_to_the_aspect_bound_and_longer_cells_are_refused():
    """Triangle keeps every angle >= 10 degrees: strip cells up to 5.67:1 stay rows of nodes (no node is
    added inside a strip), longer ones are refused before meshing, by the mesher and by the config."""
    xs = zs = fmesh.graded_coordinates(0.4, 0.02, 0.1, 0.04)
    line = np.array([[0.05, -0.12], [0.05, 0.12]])
    rows = np.round(np.linspace(0.0, 0.01, 6) * 1e3, 6)  # 2 mm rows out to the 10 mm half width
    m = fmesh.strip_mesh(xs, zs, [line], across=0.002, along=0.0112, half_width=0.01)  # 5.6:1
    assert np.array_equal(_offsets_of(m, line, 0.0, 0.0099), rows[:-1])
    assert fmesh.max_strip_aspect() == pytest.approx(1 / np.tan(np.radians(10.0)))
    with pytest.raises(fmesh.MeshError, match="longer than 5.67:1"):
        fmesh.strip_mesh(xs, zs, [line], across=0.002, along=0.012, half_width=0.01)
    # the config: band_along follows band_edge at 5:1 unless given, and a longer one is refused with the reason
    assert MembraneConfig(band_edge=0.0015).band_along == pytest.approx(0.0075)
    with pytest.raises(ValueError, match="band_along .* more than 5.67 x band_edge"):
        MembraneConfig(band_edge=0.0015, band_along=0.01)


def test_graded_strip_rows_are_fine_in_the_core_and_grow_by_at_most_a_quarter_beyond():
    xs = zs = fmesh.graded_coordinates(0.4, 0.02, 0.1, 0.04)
    line = np.array([[0.05, -0.12], [0.05, 0.12]])
    m = fmesh.strip_mesh(xs, zs, [line], across=0.001, along=0.005, half_width=0.012, core=0.004)
    rows = _offsets_of(m, line, 0.0, 0.0119) / 1e3
    assert np.allclose(rows[:5], np.arange(5) * 0.001)  # the core: 1 mm rows out to 4 mm
    gaps = np.diff(rows[4:])
    assert gaps.min() > 0.001 and np.all(gaps[1:] / gaps[:-1] <= 1.25 + 1e-6)  # graded beyond it
    uniform = fmesh.strip_mesh(xs, zs, [line], across=0.001, along=0.005, half_width=0.012)
    assert m.n_vertices < 0.8 * uniform.n_vertices


def test_staggered_rows_take_every_position_across_the_board_in_turn():
    """With stagger 4 the rows of consecutive stations sit a quarter spacing apart across the board
    (centred on it), cycling every four stations; Triangle adds no node inside the sheared strip."""
    xs = zs = fmesh.graded_coordinates(0.4, 0.02, 0.1, 0.04)
    line = np.array([[0.05, -0.12], [0.05, 0.12]])
    m = fmesh.strip_mesh(xs, zs, [line], across=0.001, along=0.005, half_width=0.004, stagger=4)
    V = m.V_rest[:, [0, 2]]
    inner = (np.abs(V[:, 0] - 0.05) < 0.0035) & (np.abs(V[:, 1]) < 0.06)
    phase = np.round(((V[inner, 0] - 0.05) * 1e3) % 1.0, 6)  # position across, in row spacings
    assert np.allclose(np.unique(phase), [0.125, 0.375, 0.625, 0.875])
    stations = np.unique(np.round(V[inner, 1], 9))
    by_station = [np.round(((V[inner][np.isclose(V[inner, 1], z), 0] - 0.05) * 1e3) % 1.0, 6) for z in stations]
    assert all(len(set(p)) == 1 for p in by_station)  # one position per station: the rows are whole
    step = np.diff([p[0] for p in by_station]) % 1.0  # a quarter spacing from one station to the next
    assert len(stations) > 20 and np.allclose(np.minimum(step, 1.0 - step), 0.25)


def test_the_default_membrane_mesh_keeps_every_angle_at_or_above_ten_degrees():
    """Triangle's bound holds on the default machine mesh (strips staggered and graded, corners where two
    strips cross): no sliver anywhere, and the strip cells keep their 5:1 shape (angles near 11 degrees)."""
    from flexmold_jax.machine import default_scene

    m = default_scene().mesh
    P = m.V_rest[m.F][:, :, [0, 2]]
    angles = []
    for k in range(3):
        u, v = P[:, (k + 1) % 3] - P[:, k], P[:, (k + 2) % 3] - P[:, k]
        angles.append(np.degrees(np.arccos(np.sum(u * v, 1) / np.linalg.norm(u, axis=1) / np.linalg.norm(v, axis=1))))
    angles = np.stack(angles, 1)
    assert angles.min() >= fmesh.STRIP_MIN_ANGLE - 1e-6
    assert np.sum(angles.min(1) < 13.0) > 1000  # the strips' long cells are there


def test_golden_stagger_gives_every_station_its_own_position_and_keeps_the_rows():
    """stagger="golden": the rows of station j sit at frac(j phi) - 1/2 of a spacing across the board, so no two
    stations along a strip share a position, and Triangle adds no node inside the strip."""
    xs = zs = fmesh.graded_coordinates(0.4, 0.02, 0.1, 0.04)
    line = np.array([[0.05, -0.12], [0.05, 0.12]])
    m = fmesh.strip_mesh(xs, zs, [line], across=0.001, along=0.005, half_width=0.004, stagger="golden")
    V = m.V_rest[:, [0, 2]]
    inner = (np.abs(V[:, 0] - 0.05) < 0.0035) & (np.abs(V[:, 1]) < 0.06)
    stations = np.unique(np.round(V[inner, 1], 9))
    by_station = [np.round(((V[inner][np.isclose(V[inner, 1], z), 0] - 0.05) * 1e3) % 1.0, 6) for z in stations]
    assert all(len(set(p)) == 1 for p in by_station)  # whole rows at every station
    positions = np.array([p[0] for p in by_station])
    assert len(stations) > 20 and len(np.unique(np.round(positions, 4))) == len(stations)
    with pytest.raises(fmesh.MeshError, match="stagger"):
        fmesh.strip_mesh(xs, zs, [line], across=0.001, along=0.005, half_width=0.004, stagger="random")
