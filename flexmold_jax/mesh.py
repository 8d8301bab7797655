"""Triangle-mesh topology for the membrane (paper Sec. 5.3: the mesh {V, E, F}).

A :class:`Mesh` holds the rest positions and everything about the connectivity
that the energies need, computed once with numpy:

* ``edges`` (n_edges, 2): unique undirected edges, ``edges[:, 0] < edges[:, 1]``.
* ``face_edges`` (m, 3): edge id opposite corner ``i`` of each face, i.e. the
  edge joining corners ``i+1`` and ``i+2`` (indices mod 3).
* ``opposite`` (m, 3): the vertex of the neighbouring face across that edge,
  ``-1`` on a boundary edge. This is the midedge-average bending stencil.
* ``boundary_edge`` (n_edges,), ``boundary_vertex`` (n,): boundary flags.

Conventions: vertex positions in metres, y is up, rest faces oriented so that
the normal ``(x1 - x0) x (x2 - x0)`` points +y (for a flat sheet in the x-z
plane); orientation must be consistent across every interior edge.

Generators build rectangles in the x-z plane centred at the origin. The tensor
grids number grid node (i, j) (i along x, j along z) as ``i * nz + j``, the
same numbering as the LibShell reference data; :func:`strip_mesh` refines a
graded grid along given curves (the support boards) with a constrained
Delaunay triangulation (Shewchuk's Triangle).
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .geometry.polyline import closest_on_polyline

__all__ = ["Mesh", "MeshError", "MeshCache", "rectangle", "rectangle_by_edge", "grid", "graded_coordinates",
           "banded_coordinates", "strip_mesh", "STRIP_MIN_ANGLE", "max_strip_aspect"]

GOLDEN = (1 + 5 ** 0.5) / 2
STRIP_MIN_ANGLE = 10.0
"""Triangle's quality bound in :func:`strip_mesh`, degrees: no triangle gets a smaller angle."""


def max_strip_aspect(min_angle: float = STRIP_MIN_ANGLE) -> float:
    """The longest ``along / across`` a strip cell may have and keep its rows, 1 / tan(min_angle).

    A cell ``across`` x ``along`` splits into two triangles whose smallest angle is
    atan(across / along). Below ``min_angle`` Triangle inserts nodes inside the strip to lift it,
    and the strip is no longer rows of nodes parallel to its board: at 10 degrees, above 5.67:1."""
    return np.inf if min_angle <= 0 else 1.0 / np.tan(np.radians(min_angle))


class MeshError(ValueError):
    """An input mesh that the shell model cannot use, with the reason."""


@dataclass(frozen=True, eq=False)
class Mesh:
    """Membrane mesh: rest positions and topology (immutable; hashed by identity).

    Build with :meth:`Mesh.from_arrays` or the generators, which validate.

    Attributes:
        V_rest: (n, 3) float64 rest vertex positions, m.
        F: (m, 3) int32 faces, consistently oriented.
        edges: (n_edges, 2) int32 unique edges, sorted per row.
        face_edges: (m, 3) int32 edge id opposite each corner.
        opposite: (m, 3) int32 vertex across the edge opposite each corner, -1 if none.
        boundary_edge: (n_edges,) bool.
        boundary_vertex: (n,) bool.
    """

    V_rest: np.ndarray
    F: np.ndarray
    edges: np.ndarray = field(repr=False)
    face_edges: np.ndarray = field(repr=False)
    opposite: np.ndarray = field(repr=False)
    boundary_edge: np.ndarray = field(repr=False)
    boundary_vertex: np.ndarray = field(repr=False)

    @property
    def n_vertices(self) -> int:
        return self.V_rest.shape[0]

    @property
    def n_faces(self) -> int:
        return self.F.shape[0]

    @cached_property
    def stencil(self) -> np.ndarray:
        """(m, 6) int32: the face's corners then the three opposite vertices.

        A missing opposite vertex (boundary edge) is replaced by the corner it
        faces, so the stencil never leaves the face's own vertices; the energy
        masks that slot out with :attr:`has_neighbor`.
        """
        opp = np.where(self.opposite >= 0, self.opposite, self.F)
        return np.concatenate([self.F, opp], axis=1).astype(np.int32)

    @cached_property
    def has_neighbor(self) -> np.ndarray:
        """(m, 3) bool: whether the edge opposite each corner is interior."""
        return self.opposite >= 0

    @cached_property
    def mean_edge_length(self) -> float:
        """Mean rest edge length, m."""
        d = self.V_rest[self.edges[:, 0]] - self.V_rest[self.edges[:, 1]]
        return float(np.linalg.norm(d, axis=1).mean())

    @classmethod
    def from_arrays(cls, V_rest, F) -> "Mesh":
        """Validate ``(V_rest, F)`` and compute the topology.

        Args:
            V_rest: (n, 3) rest positions, m.
            F: (m, 3) vertex indices per face.

        Raises:
            MeshError: NaN/inf positions, bad shapes, out-of-range indices,
                repeated or zero-area faces, non-manifold edges, unused
                vertices, or faces whose orientation disagrees with a neighbour.
        """
        V = np.asarray(V_rest, dtype=np.float64)
        Fa = np.asarray(F)
        if V.ndim != 2 or V.shape[1] != 3 or V.shape[0] < 3:
            raise MeshError(f"V_rest must have shape (n>=3, 3), found {V.shape}")
        if Fa.ndim != 2 or Fa.shape[1] != 3 or Fa.shape[0] < 1:
            raise MeshError(f"F must have shape (m>=1, 3), found {Fa.shape}")
        if not np.issubdtype(Fa.dtype, np.integer):
            if not np.all(np.isfinite(Fa)) or np.any(Fa != np.round(Fa)):
                raise MeshError("F must hold integer vertex indices")
        Fa = Fa.astype(np.int64)
        if not np.all(np.isfinite(V)):
            bad = np.unique(np.nonzero(~np.isfinite(V))[0])
            raise MeshError(f"V_rest has NaN/inf at {bad.size} vertices (first: {bad[:5].tolist()})")
        n = V.shape[0]
        if Fa.min() < 0 or Fa.max() >= n:
            raise MeshError(f"F indices must lie in [0, {n - 1}], found [{Fa.min()}, {Fa.max()}]")
        repeated = (Fa[:, 0] == Fa[:, 1]) | (Fa[:, 1] == Fa[:, 2]) | (Fa[:, 0] == Fa[:, 2])
        if repeated.any():
            raise MeshError(f"{repeated.sum()} faces repeat a vertex (first: face {np.argmax(repeated)})")
        cross = np.cross(V[Fa[:, 1]] - V[Fa[:, 0]], V[Fa[:, 2]] - V[Fa[:, 0]])
        area2 = np.linalg.norm(cross, axis=1)
        scale = max(np.ptp(V, axis=0).max(), 1e-300) ** 2
        degenerate = area2 <= 1e-14 * scale
        if degenerate.any():
            raise MeshError(f"{degenerate.sum()} faces have (near) zero area (first: face {np.argmax(degenerate)})")
        unused = np.setdiff1d(np.arange(n), Fa.ravel())
        if unused.size:
            raise MeshError(f"{unused.size} vertices belong to no face (first: {unused[:5].tolist()})")
        return cls(V, Fa.astype(np.int32), *_topology(Fa, n))

    def restrict(self, faces) -> "Mesh":
        """The elements ``faces`` (indices or mask) of this mesh, on the same vertex set.

        Opposite vertices keep pointing into the full mesh, so every element
        keeps its full bending stencil: the energy of the restricted mesh is the
        sum of exactly those elements' energies. Used for sub-problems in which
        all vertices outside the chosen elements are held fixed.
        """
        idx = np.asarray(faces)
        idx = np.nonzero(idx)[0] if idx.dtype == bool else idx
        return Mesh(self.V_rest, self.F[idx], self.edges, self.face_edges[idx], self.opposite[idx],
                    self.boundary_edge, self.boundary_vertex)

    def with_rest(self, V_rest) -> "Mesh":
        """Same topology, new rest positions (validated for finiteness and shape)."""
        V = np.asarray(V_rest, dtype=np.float64)
        if V.shape != self.V_rest.shape or not np.all(np.isfinite(V)):
            raise MeshError(f"V_rest must be finite with shape {self.V_rest.shape}, found {V.shape}")
        return Mesh(V, self.F, self.edges, self.face_edges, self.opposite,
                    self.boundary_edge, self.boundary_vertex)


class MeshCache:
    """A documented cache of values derived from a mesh, kept per :class:`Mesh` object.

    Entries are keyed on the mesh object (by identity, held weakly: they go when the mesh is
    garbage collected) and on a hashable ``key`` naming the derived value. A cached value must
    not refer to its mesh (that would keep the mesh alive). The modules above the mesh that
    derive per-mesh data (device topology, Hessian pattern, Newton's linear systems) each own one
    instance, named in their docstrings; ``clear()`` empties it, which only costs recomputation.

    Args:
        what: what the cache holds (for ``repr``).
    """

    def __init__(self, what: str):
        self.what = what
        self._entries: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

    def get(self, mesh: "Mesh", key, build):
        """The value ``key`` of ``mesh``, computed by ``build()`` on first use."""
        per_mesh = self._entries.setdefault(mesh, {})
        if key not in per_mesh:
            per_mesh[key] = build()
        return per_mesh[key]

    def clear(self) -> None:
        """Forget every entry."""
        self._entries.clear()

    def __len__(self) -> int:
        """Number of meshes with entries."""
        return len(self._entries)

    def __repr__(self) -> str:
        return f"MeshCache({self.what!r}, {len(self)} meshes)"


def _topology(F: np.ndarray, n: int):
    """Edges, per-face edge ids, opposite vertices and boundary flags."""
    m = F.shape[0]
    # Directed half-edge opposite corner i runs from corner i+1 to corner i+2.
    a = F[:, [1, 2, 0]].ravel()
    b = F[:, [2, 0, 1]].ravel()
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    key = lo * n + hi
    uniq, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    if counts.max() > 2:
        bad = uniq[counts > 2][0]
        raise MeshError(f"non-manifold edge ({bad // n}, {bad % n}) is shared by {counts.max()} faces")
    dkey = a * n + b
    if np.unique(dkey).size != dkey.size:
        # Two faces traverse an edge in the same direction: orientation flips there.
        _, first, cnt = np.unique(dkey, return_index=True, return_counts=True)
        e = first[cnt > 1][0]
        raise MeshError(
            f"inconsistent face orientation across edge ({a[e]}, {b[e]}) "
            f"(face {e // 3} and a neighbour list it in the same direction)")
    edges = np.stack([uniq // n, uniq % n], axis=1).astype(np.int32)
    face_edges = inverse.reshape(m, 3).astype(np.int32)
    # Opposite vertex: the corner of the other half-edge of the same edge.
    corner = F.ravel()  # corner i of face f faces half-edge 3 f + i
    order = np.argsort(inverse, kind="stable")
    opposite = np.full(3 * m, -1, dtype=np.int64)
    sorted_e = inverse[order]
    pair = np.nonzero(sorted_e[1:] == sorted_e[:-1])[0]
    h0, h1 = order[pair], order[pair + 1]
    opposite[h0] = corner[h1]
    opposite[h1] = corner[h0]
    boundary_edge = counts == 1
    boundary_vertex = np.zeros(n, dtype=bool)
    boundary_vertex[edges[boundary_edge].ravel()] = True
    return edges, face_edges, opposite.reshape(m, 3).astype(np.int32), boundary_edge, boundary_vertex


def rectangle(width: float, depth: float, nx: int, nz: int, *, pattern: str = "regular",
              jitter: float = 0.0, seed: int = 0) -> Mesh:
    """Triangulated rectangle ``[-w/2, w/2] x {0} x [-d/2, d/2]`` in the x-z plane.

    Args:
        width: extent along x, m.
        depth: extent along z, m.
        nx, nz: number of grid nodes along x and z (>= 2).
        pattern: ``"regular"`` (every quad split along (i, j)-(i+1, j+1)) or
            ``"alternating"`` (checkerboard of diagonals).
        jitter: interior nodes moved in x and z by uniform offsets in
            ``[-jitter, jitter]`` times the grid spacing (0 <= jitter < 0.5).
        seed: random seed for the jitter.

    Returns:
        A validated :class:`Mesh`; node (i, j) has index ``i * nz + j``; faces +y.
    """
    if nx < 2 or nz < 2:
        raise MeshError(f"need at least 2 x 2 grid nodes, found {nx} x {nz}")
    if not (width > 0 and depth > 0):
        raise MeshError(f"width and depth must be positive, found {width}, {depth}")
    return grid(np.linspace(-width / 2, width / 2, nx), np.linspace(-depth / 2, depth / 2, nz),
                pattern=pattern, jitter=jitter, seed=seed)


def grid(xs, zs, *, pattern: str = "regular", jitter: float = 0.0, seed: int = 0) -> Mesh:
    """Tensor-product triangulated grid on increasing coordinates ``xs`` (nx,), ``zs`` (nz,), m.

    Same numbering, patterns and jitter as :func:`rectangle` (jitter relative to
    the local spacing); graded grids come from :func:`graded_coordinates`.
    """
    xs, zs = np.asarray(xs, float), np.asarray(zs, float)
    if xs.ndim != 1 or zs.ndim != 1 or xs.size < 2 or zs.size < 2:
        raise MeshError(f"need at least 2 x 2 grid nodes, found {xs.shape} x {zs.shape}")
    if np.any(np.diff(xs) <= 0) or np.any(np.diff(zs) <= 0):
        raise MeshError("grid coordinates must be strictly increasing")
    if pattern not in ("regular", "alternating"):
        raise MeshError(f"pattern must be 'regular' or 'alternating', found {pattern!r}")
    if not 0 <= jitter < 0.5:
        raise MeshError(f"jitter must lie in [0, 0.5), found {jitter}")
    nx, nz = xs.size, zs.size
    X, Z = np.meshgrid(xs, zs, indexing="ij")
    V = np.stack([X.ravel(), np.zeros(X.size), Z.ravel()], axis=1)
    if jitter > 0:
        rng = np.random.default_rng(seed)
        inner = np.zeros((nx, nz), dtype=bool)
        inner[1:-1, 1:-1] = True
        dx = np.minimum(np.diff(xs, prepend=np.inf), np.diff(xs, append=np.inf))
        dz = np.minimum(np.diff(zs, prepend=np.inf), np.diff(zs, append=np.inf))
        DX, DZ = np.meshgrid(dx, dz, indexing="ij")
        inner = inner.ravel()
        V[inner, 0] += rng.uniform(-jitter, jitter, inner.sum()) * DX.ravel()[inner]
        V[inner, 2] += rng.uniform(-jitter, jitter, inner.sum()) * DZ.ravel()[inner]
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(nz - 1), indexing="ij")
    i, j = i.ravel(), j.ravel()
    v00, v01, v10, v11 = i * nz + j, i * nz + j + 1, (i + 1) * nz + j, (i + 1) * nz + j + 1
    flip = ((i + j) % 2 == 1) if pattern == "alternating" else np.zeros(i.size, bool)
    # Diagonal v00-v11: faces (v00, v11, v10), (v00, v01, v11); other diagonal v01-v10.
    fa = np.where(flip[:, None], np.stack([v00, v01, v10], 1), np.stack([v00, v11, v10], 1))
    fb = np.where(flip[:, None], np.stack([v01, v11, v10], 1), np.stack([v00, v01, v11], 1))
    F = np.stack([fa, fb], axis=1).reshape(-1, 3)
    return Mesh.from_arrays(V, F)


def rectangle_by_edge(width: float, depth: float, edge: float, **kwargs) -> Mesh:
    """:func:`rectangle` with grid spacing as close as possible to ``edge`` metres."""
    if not edge > 0:
        raise MeshError(f"edge length must be positive, found {edge}")
    nx = max(2, int(round(width / edge)) + 1)
    nz = max(2, int(round(depth / edge)) + 1)
    return rectangle(width, depth, nx, nz, **kwargs)


def graded_coordinates(length: float, fine_edge: float, fine_half: float, coarse_edge: float,
                       growth: float = 1.25) -> np.ndarray:
    """Symmetric node coordinates on ``[-length/2, length/2]``, m.

    Spacing ``fine_edge`` on ``[-fine_half, fine_half]``, then growing
    geometrically by ``growth`` per cell up to ``coarse_edge`` toward the ends.
    """
    if not (0 < fine_edge <= coarse_edge and 0 <= fine_half < length / 2 and growth >= 1):
        raise MeshError(f"need 0 < fine_edge <= coarse_edge, 0 <= fine_half < length/2, growth >= 1; found "
                        f"{fine_edge}, {coarse_edge}, {fine_half}, {growth}")
    half = length / 2
    n_fine = max(1, int(np.ceil(fine_half / fine_edge)))
    pos = list(np.linspace(0.0, n_fine * fine_edge, n_fine + 1))
    h = fine_edge
    while pos[-1] < half:
        h = min(h * growth, coarse_edge)
        pos.append(pos[-1] + h)
    pos = np.array(pos)
    if pos[-1] - half > 0 and len(pos) > 2:
        # end exactly at the clamp: drop the overshoot and stretch the outer cells
        pos = pos[:-1] if (half - pos[-2]) < 0.5 * (pos[-1] - pos[-2]) else pos
        outer = pos > n_fine * fine_edge
        span0 = pos[-1] - n_fine * fine_edge
        pos[outer] = n_fine * fine_edge + (pos[outer] - n_fine * fine_edge) * (half - n_fine * fine_edge) / span0
    return np.concatenate([-pos[:0:-1], pos])


def banded_coordinates(length: float, fine_edge: float, fine_half: float, coarse_edge: float | None,
                       bands, band_edge: float, growth: float = 1.25) -> np.ndarray:
    """Node coordinates on ``[-length/2, length/2]`` with fine bands, m.

    The spacing is ``fine_edge`` on ``[-fine_half, fine_half]``, grows linearly
    (by ``growth - 1`` per unit length, i.e. about ``growth`` per cell) up to
    ``coarse_edge`` outside it (None: uniform), and is at most ``band_edge``
    inside each interval ``(lo, hi)`` of ``bands``, growing at the same rate away
    from it. Marched outward from 0 on each side, then the nodes beyond the last
    fine feature are stretched to end exactly at the clamp.
    """
    bands = np.asarray(bands, dtype=float).reshape(-1, 2)
    coarse = fine_edge if coarse_edge is None else coarse_edge
    half = length / 2
    if not (0 < band_edge and 0 < fine_edge <= coarse and 0 <= fine_half < half and growth >= 1):
        raise MeshError(f"need 0 < band_edge, 0 < fine_edge <= coarse_edge, 0 <= fine_half < length/2, growth >= 1; "
                        f"found {band_edge}, {fine_edge}, {coarse_edge}, {fine_half}, {growth}")
    if bands.size and np.any(bands[:, 1] < bands[:, 0]):
        raise MeshError(f"bands must be (lo, hi) intervals with lo <= hi, found {bands.tolist()}")

    def spacing(x):
        s = min(coarse, fine_edge + (growth - 1) * max(0.0, abs(x) - fine_half))
        for lo, hi in bands:
            s = min(s, band_edge + (growth - 1) * max(0.0, lo - x, x - hi))
        return s

    def side(sign):
        pos = [0.0]
        while pos[-1] < half:
            pos.append(pos[-1] + spacing(sign * pos[-1]))
        pos = np.array(pos)
        if len(pos) > 2 and half - pos[-2] < 0.5 * (pos[-1] - pos[-2]):
            pos = pos[:-1]
        features = [fine_half] + [sign * b for b in bands.ravel() if 0 < sign * b < half]
        lo = max(features)
        lo = lo if np.any(pos > lo) and lo < pos[-1] else 0.0
        out = pos > lo
        pos[out] = lo + (pos[out] - lo) * (half - lo) / (pos[-1] - lo)
        return pos

    return np.concatenate([-side(-1.0)[:0:-1], side(1.0)])


def strip_mesh(xs, zs, lines, *, across: float, along: float, half_width: float, core: float | None = None,
               stagger: int | str = 1, growth: float = 1.25, min_angle: float = STRIP_MIN_ANGLE) -> Mesh:
    """A graded grid refined in strips that follow ``lines`` (board-aligned, anisotropic).

    Each line (a board's centerline in plan) gets a structured strip of nodes: rows at offsets
    ``-core .. core`` across it at spacing ``across`` (``core`` None: out to ``half_width``), then
    rows whose spacing grows by ``growth - 1`` per unit length (at most ``along``) out to
    ``half_width``; stations along it at spacing ``along``, refined where the strip crosses another
    strip (at the corners of a frame of boards, where the membrane wraps both boards) to the other
    strip's row spacing at that distance from its line. With ``stagger`` k > 1 the rows of station
    j are shifted across by ((j mod k) / k - (k - 1) / 2k) x ``across``: along a board the rows then
    take k positions relative to it, in turn, every k stations. The strips reach
    ``half_width`` beyond each end of their line. An earlier strip takes precedence where two
    overlap. The background is the tensor grid ``xs`` x ``zs`` (its boundary is the clamp),
    thinned where it comes within half its local spacing of a strip. The nodes are joined by
    Triangle's constrained Delaunay triangulation of the rectangle, which adds nodes only where
    a triangle would have an angle below ``min_angle`` (degrees; the strips' own cells, about
    ``across`` x ``along``, stay as long as ``along / across`` is at most :func:`max_strip_aspect`,
    which is checked). Unlike tensor bands, a strip costs nodes only along its own
    board, whatever the board's direction.

    Args:
        xs, zs: (nx,), (nz,) increasing background coordinates, m (the rectangle's extent).
        lines: sequence of (k_i, 2) polylines of (x, z) points, m, k_i >= 2.
        across, along: node spacing across and along a strip, m.
        half_width: how far a strip reaches either side of (and beyond the ends of) its line, m.
        core: how far the rows at spacing ``across`` reach either side of a line, m (None: all of
            ``half_width``).
        stagger: how many positions across the rows take in turn along a strip (1: rows parallel
            to the line); "golden": station j's rows shifted by (frac(j phi) - 1/2) x ``across``,
            phi the golden ratio, so that no two stations of a strip share a position.
        growth: spacing growth of the rows beyond ``core`` and of the stations away from a
            crossing (per cell, as in the grids).
        min_angle: Triangle's quality bound, degrees (at most 20).

    Returns:
        A validated :class:`Mesh` with faces +y; boundary = the rectangle.
    """
    import triangle
    from scipy.spatial import cKDTree

    xs, zs = np.asarray(xs, float), np.asarray(zs, float)
    core = half_width if core is None else core
    if not (0 < across <= along and 0 < core <= half_width and growth >= 1 and 0 <= min_angle <= 20
            and (stagger == "golden" or (isinstance(stagger, int) and stagger >= 1))):
        raise MeshError(f"need 0 < across <= along, 0 < core <= half_width, growth >= 1, 0 <= min_angle <= 20, "
                        f"stagger >= 1 or 'golden'; found {across}, {along}, {core}, {half_width}, {growth}, {min_angle}, {stagger}")
    if along > max_strip_aspect(min_angle) * across * (1 + 1e-9):
        raise MeshError(f"strip cells {across * 1e3:g} x {along * 1e3:g} mm are longer than {max_strip_aspect(min_angle):.2f}:1: "
                        f"Triangle would split them with extra nodes to keep its {min_angle:g} degree angle bound, "
                        "and the strips would lose their rows")
    ends = [_extended(np.asarray(l, float), half_width) for l in lines]
    half = np.array([xs[-1] - xs[0], zs[-1] - zs[0]]) / 2
    centre = np.array([xs[-1] + xs[0], zs[-1] + zs[0]]) / 2
    nodes = np.zeros((0, 2))
    for i, line in enumerate(ends):
        P = _strip_nodes(line, [o for j, o in enumerate(ends) if j != i], across, along, half_width, core, growth,
                         stagger)
        P = P[np.all(np.abs(P - centre) < half - 0.5 * across, axis=1)]
        for earlier in ends[:i]:
            P = P[closest_on_polyline(earlier, P).distance > half_width + 0.5 * across]
        if len(nodes) and len(P):
            P = P[cKDTree(nodes).query(P)[0] > 0.4 * across]
        nodes = np.vstack([nodes, P])
    X, Z = np.meshgrid(xs, zs, indexing="ij")
    B = np.stack([X.ravel(), Z.ravel()], axis=1)
    h = np.maximum.outer(np.diff(xs, append=xs[-1]) + np.diff(xs, prepend=xs[0]),
                         np.diff(zs, append=zs[-1]) + np.diff(zs, prepend=zs[0])).ravel() / 2
    grid_boundary = np.zeros(X.shape, bool)
    grid_boundary[[0, -1], :] = grid_boundary[:, [0, -1]] = True
    grid_boundary = grid_boundary.ravel()
    keep = np.ones(len(B), bool)
    for line in ends:
        keep &= closest_on_polyline(line, B).distance > half_width + 0.5 * h
    if len(nodes):
        keep &= cKDTree(nodes).query(B)[0] > 0.5 * h
    keep |= grid_boundary
    B, grid_boundary = B[keep], grid_boundary[keep]
    ring = np.nonzero(grid_boundary)[0]
    ring = ring[np.argsort(np.arctan2((B[ring, 1] - centre[1]) / half[1], (B[ring, 0] - centre[0]) / half[0]))]
    out = triangle.triangulate(dict(vertices=np.vstack([B, nodes]), segments=np.stack([ring, np.roll(ring, -1)], 1)),
                               f"pq{min_angle:g}Q")
    V2 = out["vertices"]
    V = np.stack([V2[:, 0], np.zeros(len(V2)), V2[:, 1]], axis=1)
    return Mesh.from_arrays(V, out["triangles"][:, [0, 2, 1]])  # counter-clockwise in (x, z) is -y: flip


def _extended(line, reach: float) -> np.ndarray:
    """The polyline with a straight piece of length ``reach`` added at each end, along its end tangents."""
    if line.ndim != 2 or line.shape[1] != 2 or line.shape[0] < 2 or not np.all(np.isfinite(line)):
        raise MeshError(f"a strip line must be a finite (k >= 2, 2) polyline, found shape {line.shape}")
    t0, t1 = line[1] - line[0], line[-1] - line[-2]
    if min(np.linalg.norm(t0), np.linalg.norm(t1)) == 0:
        raise MeshError("a strip line repeats its end points")
    return np.vstack([line[0] - reach * t0 / np.linalg.norm(t0), line, line[-1] + reach * t1 / np.linalg.norm(t1)])


def _graded_spacing(distance, across, along, start, growth):
    """A strip's node spacing ``distance`` m from a line: ``across`` out to ``start``, then growing by
    ``growth - 1`` per unit length, at most ``along`` (its rows beyond the core; its stations near
    another strip's line)."""
    return min(along, across + (growth - 1) * max(0.0, abs(distance) - start))


def _row_offsets(across, along, half_width, core, growth) -> np.ndarray:
    """The rows' offsets from the line, m: ``-core .. core`` at about ``across``, graded beyond, ending
    at ``+-half_width`` (the graded rows stretched to meet it, never squeezed)."""
    inner = np.linspace(-core, core, int(round(2 * core / across)) + 1)
    outer = [core]
    while outer[-1] < half_width:
        outer.append(outer[-1] + _graded_spacing(outer[-1], across, along, core, growth))
    outer = np.array(outer)
    if len(outer) > 2:  # stretch (never squeeze: no row closer than across, so no cell longer than planned)
        outer = outer[:-1]
    if len(outer) > 1:
        outer = core + (outer - core) * (half_width - core) / (outer[-1] - core)
    return np.concatenate([-outer[:0:-1], inner, outer[1:]])


def _strip_nodes(line, others, across, along, half_width, core, growth, stagger: int | str = 1) -> np.ndarray:
    """(N, 2) structured nodes of one strip around the (extended) polyline ``line``."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
    tangent = np.gradient(line, s, axis=0)

    def frame(t):
        c = np.stack([np.interp(t, s, line[:, k]) for k in (0, 1)], axis=-1)
        u = np.stack([np.interp(t, s, tangent[:, k]) for k in (0, 1)], axis=-1)
        u = u / np.linalg.norm(u, axis=-1, keepdims=True)
        return c, np.stack([-u[..., 1], u[..., 0]], axis=-1)

    def spacing(t):
        gap = min((closest_on_polyline(o, frame(np.array([t]))[0]).distance[0] for o in others), default=np.inf)
        return _graded_spacing(gap, across, along, core, growth)

    stations = [0.0]
    while stations[-1] < s[-1]:
        stations.append(stations[-1] + spacing(stations[-1]))
    stations = np.array(stations)
    if len(stations) > 2 and s[-1] - stations[-2] < 0.5 * (stations[-1] - stations[-2]):
        stations = stations[:-1]
    stations *= s[-1] / stations[-1]
    offsets = _row_offsets(across, along, half_width, core, growth)
    # station j's rows shifted across by a share of the spacing: ``stagger`` values in turn, or never the same
    j = np.arange(len(stations))
    if stagger == "golden":
        shift = across * ((j * GOLDEN) % 1.0 - 0.5)
    else:
        shift = across * ((j % stagger) / stagger - (stagger - 1) / (2 * stagger))
    c, n = frame(stations)
    return (c[:, None] + (offsets[None, :] + shift[:, None])[..., None] * n[:, None]).reshape(-1, 2)
