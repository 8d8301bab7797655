"""The flexible-mold machine (paper Sec. 3, 4.1, 5.1): membrane, supports, pressure schedule.

Machine coordinates: the membrane's clamp plane is y = 0, the membrane covers
``[-width/2, width/2] x [-depth/2, depth/2]`` in x-z (660 x 880 mm), y is up and
the rest faces point +y; the vacuum box is below. Support boards stand inside
the box; only their bullnose top edges touch the membrane, modelled as pipe
surfaces of radius r around 3D centerlines (polylines here). The membrane's
midsurface touches a pipe at distance R = r + h/2 from its centerline.

Choices where the paper is ambiguous (each a config option):

* Support height vs the clamp plane: centerlines may sit anywhere in
  ``y`` in ``[-box_depth, max_support_height]``; the paper raises the curves'
  centroid by h0 (Eq. 7) above the clamp plane to pre-stretch the membrane, so
  positive heights are normal. The membrane is first inflated (p > 0) until it
  clears every support, then deflated onto them, as the machine is run.
* The contact test: a free vertex is in contact when its distance to a
  centerline is below R, or (``contact.test = "edge"``, the default) when one
  of its edges passes inside a pipe and it is that edge's free endpoint nearer
  the pipe; it is projected to distance R along its closest-point direction
  and pinned (no slip) from then on (the paper's step-and-project, Sec. 5.3.2).
  The edge test matches the machine, where the membrane cannot pass through a
  board between two mesh vertices.
* Load steps: the deflation step is halved whenever a step would push a vertex
  deeper than ``schedule.max_penetration`` into a pipe, so contact is detected
  where it starts rather than where a big step lands.
"""
from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, field, replace
from functools import lru_cache
from typing import Literal

import numpy as np

from ..material import Material
from ..geometry.polyline import closest_on_polyline, plan_crossings
from ..mesh import Mesh, banded_coordinates, graded_coordinates, grid, max_strip_aspect, strip_mesh
from ..ranges import check_fields, number

__all__ = ["BOARD_RADIUS", "STRIP_ASPECT", "MAX_PENETRATION", "EDGE_DEPTH", "membrane_mesh", "MembraneConfig", "MaterialConfig", "Support", "Schedule", "ContactConfig",
           "MachineScene", "default_scene", "SquareBoards", "square_supports"]


BOARD_RADIUS = 0.005
"""The radius of a support board's bullnose top edge, m (5 mm)."""
MAX_PENETRATION = 3e-4
"""The deepest a load step may push a vertex into a pipe without refinement, m (0.3 mm)."""
EDGE_DEPTH = 1e-4
"""How deep an edge's interior must go into a pipe for the edge test on a membrane with strips, m (0.1 mm)."""

STRIP_ASPECT = 5.0
"""``band_along / band_edge`` when ``band_along`` is left out: strip cells of 5:1, inside the 5.67:1
that Triangle's 10 degree bound leaves them (:func:`~flexmold_jax.mesh.max_strip_aspect`)."""


def _require(ok: bool, message: str):
    if not ok:
        raise ValueError(message)


@dataclass(frozen=True)
class MembraneConfig:
    """Membrane size and mesh.

    The defaults (10 mm in the centre, 30 mm toward the clamp, strips along each board with rows
    1.5 mm apart within 6 mm of its centerline, graded to 3 mm at 15 mm, stations 7.5 mm apart and
    the rows staggered across by a quarter spacing from station to station: 5,607 vertices on the
    default scene) come from the resolution study (``docs/machine.md``).

    Attributes:
        width, depth: clamp frame inner size along x and z, m (paper: 0.66 x 0.88).
        edge: mesh edge length, m (in the fine region when graded).
        coarse_edge: edge length toward the clamp, m (raised to ``edge`` when smaller);
            None for a uniform mesh.
        fine_half_size: half-size of the square fine region around the centre, m.
        pattern: triangulation pattern of the tensor grid, "alternating" (symmetric) or "regular".
        band_edge: node spacing across the support boards, m (None or 0: no refinement;
            a value not below ``edge`` means none either).
            The membrane wraps the 6.5 mm bullnose over a few millimetres, and
            under no-slip contact *where* material sticks sets the pre-stretch of
            the whole panel region: a mesh that is coarse across the boards moves
            the panel by millimetres (``docs/machine.md``, resolution study).
        band_half_width: how far the refinement reaches either side of a board's centerline, m
            (covers the contact arc, about 2R, plus what a design moves the board).
        band_core: how far the rows at ``band_edge`` reach either side of a board's centerline, m
            ("strips"); beyond it the rows' spacing grows by 1.25 per row (at most ``band_along``)
            out to ``band_half_width``. None: ``band_edge`` all the way.
        band_stagger: the rows of consecutive stations are shifted across the board by a quarter of
            ``band_edge`` in turn (4, default; 1: rows parallel to the board). The contact line lies
            between two rows, and where it lies moves the panel (on 1 mm parallel rows by up to
            0.1 mm, ``docs/machine.md``); staggered, every board meets every position of the rows
            every four stations (30 mm on the default strips), the error alternates along the board
            and dies out before the panel region, and a board that moves across its strip no
            longer changes it (the panel's spread over the positions falls to 0.003-0.016 mm).
            "golden": station j shifted by frac(j phi) - 1/2 of ``band_edge`` (phi the golden
            ratio), so that no two stations share a position and no set of them sticks at once
            (a smoother answer to a board moved across its strip, but on the TP1 design a
            larger spread over the rows' positions, 0.029 mm at 1.5 mm rows; docs/machine.md).
        layout: how the boards are refined. "strips" (default): a structured strip along each
            board, ``band_edge`` across by ``band_along`` along, in a constrained Delaunay mesh
            (:func:`~flexmold_jax.mesh.strip_mesh`); it follows a board in any direction and
            costs nodes only along it. "grid": the tensor grid with bands of x-lines across boards
            that run along z and vice versa, over the membrane's whole length (the older layout;
            a skewed board widens its band).
        band_along: node spacing along a board inside its strip, m ("strips"; refined to
            ``band_edge`` where two strips cross). None (default): :data:`STRIP_ASPECT` times
            ``band_edge``, so that refining across refines along too. An explicit value above
            :func:`~flexmold_jax.mesh.max_strip_aspect` (5.67) times ``band_edge`` is refused:
            Triangle would break such cells up with extra nodes, and the membrane on those
            meshes is measured up to 1 mm off (``docs/machine.md``).
        band_lines: the boards' centerlines in plan, ((x, z), ...) per board, m, that the
            refinement follows. Left empty, a scene fills them in from its supports when it is
            created (and keeps them when only the supports are replaced, so a design's mesh
            stays fixed while its boards move).
    """

    width: float = number(0.66, "(0, 5]", "m")
    depth: float = number(0.88, "(0, 5]", "m")
    edge: float = number(0.01, "(0, 1]", "m")
    coarse_edge: float | None = number(0.03, "(0, 1]", "m", optional=True)
    fine_half_size: float = number(0.17, "(0, 2.5)", "m")
    pattern: Literal["regular", "alternating"] = "alternating"
    band_edge: float | None = number(0.0015, "[0, 0.1]", "m", optional=True)
    band_half_width: float = number(0.015, "(0, 0.5]", "m")
    band_core: float | None = number(0.006, "(0, 0.5]", "m", optional=True)
    band_stagger: int | Literal["golden"] = number(4, "[1, 1000]", integer=True, words=("golden",))
    layout: Literal["strips", "grid"] = "strips"
    band_along: float | None = number(None, "(0, 0.5]", "m")
    band_lines: tuple[tuple[tuple[float, float], ...], ...] = number((), "[-5, 5]", "m")

    def __post_init__(self):
        check_fields(self)
        if self.band_edge == 0:  # TOML has no null: band_edge = 0 switches the bands off
            object.__setattr__(self, "band_edge", None)
        # the defaults (30 mm coarse, 2 mm bands) must not make a coarser or finer edge invalid
        if self.coarse_edge is not None and self.coarse_edge < self.edge:
            object.__setattr__(self, "coarse_edge", self.edge)
        if self.band_edge is not None and self.band_edge >= self.edge:
            object.__setattr__(self, "band_edge", None)
        _require(self.band_core is None or 0 < self.band_core <= self.band_half_width,
                 f"membrane.band_core must lie in (0, band_half_width = {self.band_half_width}], found {self.band_core}")
        _require(self.layout in ("strips", "grid"), f"membrane.layout must be 'strips' or 'grid', found {self.layout!r}")
        if self.band_edge is not None:
            if self.band_along is None:
                object.__setattr__(self, "band_along", STRIP_ASPECT * self.band_edge)
            elif self.band_along < self.band_edge:
                object.__setattr__(self, "band_along", self.band_edge)
            limit = max_strip_aspect() * self.band_edge
            _require(self.layout != "strips" or self.band_along <= limit * (1 + 1e-9),
                     f"membrane.band_along = {self.band_along:g} m is more than {max_strip_aspect():.2f} x band_edge "
                     f"({limit:.4g} m): Triangle would split such strip cells with extra nodes and the strips "
                     f"lose their rows (leave band_along out: it follows band_edge at {STRIP_ASPECT:g}:1)")
        _require(all(len(line) >= 2 and all(len(p) == 2 for p in line) for line in self.band_lines),
                 f"membrane.band_lines must hold polylines of (x, z) points, found {self.band_lines}")
        short = min(self.width, self.depth)
        _require(self.edge <= short / 4, f"membrane.edge must be at most a quarter of the membrane's shorter side "
                                         f"({short / 4:g} m), found {self.edge:g}")
        _require(self.fine_half_size < short / 2, f"membrane.fine_half_size must be below half the membrane's shorter "
                                                  f"side ({short / 2:g} m), found {self.fine_half_size:g}")

    def vertex_estimate(self) -> int:
        """About how many vertices :func:`membrane_mesh` makes of this config, from its sizes alone
        (nothing is meshed; within a factor of two of the real count on the shipped configs).

        Without ``band_lines`` (a design's membrane, whose boards are not made yet) the strips
        are counted along four boards of 0.45 x the membrane's shorter side each."""
        def axis(length, bands=0.0):  # nodes along one axis of the background grid
            half, c = length / 2, self.coarse_edge or self.edge
            fine = min(self.fine_half_size, half)
            graded = math.log(c / self.edge) / math.log(1.25) + max(0.0, half - fine - 4 * (c - self.edge)) / c
            return 2 * (fine / self.edge + graded + bands) + 1

        if self.band_edge is None:
            return int(axis(self.width) * axis(self.depth))
        lines = [np.asarray(line, float) for line in self.band_lines] or [
            np.array([[0.0, 0.0], [0.45 * min(self.width, self.depth), 0.0]])] * 4
        a, along, hw = self.band_edge, self.band_along, self.band_half_width
        core = self.band_core or hw
        graded = math.log(along / a) / math.log(1.25) + max(0.0, hw - core - 4 * (along - a)) / along
        rows = 2 * (core / a + graded) + 1
        if self.layout == "grid":  # bands across the whole membrane, in x and in z
            bands = len(lines) / 2 * rows / 2
            return int(axis(self.width, bands) * axis(self.depth, bands))
        length = sum(float(np.sum(np.linalg.norm(np.diff(P, axis=0), axis=1))) + 2 * hw for P in lines)
        return int(axis(self.width) * axis(self.depth) + rows * length / along)

    def with_bands(self, supports) -> "MembraneConfig":
        """This config with ``band_lines`` placed on ``supports`` (no-op without ``band_edge``)."""
        if self.band_edge is None:
            return self
        return replace(self, band_lines=tuple(tuple(map(tuple, s.array[:, [0, 2]].tolist())) for s in supports))

    def bands(self, axis: int) -> tuple[tuple[float, float], ...]:
        """The "grid" layout's bands as (lo, hi) intervals of x (``axis`` 0) or z (2), m: a board that
        runs along z (spans less in x than in z) gets the x-band ``[min x - w, max x + w]`` and vice
        versa (w = band_half_width)."""
        w = self.band_half_width
        return tuple((float(P[:, axis // 2].min() - w), float(P[:, axis // 2].max() + w))
                     for P in map(np.asarray, self.band_lines) if _across(P) == axis)

    def outside_bands(self, supports, reach: float) -> tuple[int, ...]:
        """Indices of the ``supports`` whose centerline, widened by ``reach`` (m) across the board, does
        not lie inside the mesh's refinement (a strip, or a band of the "grid" layout). There the
        membrane meets the board on the coarser mesh. Empty without refinement."""
        if self.band_edge is None:
            return ()
        out = []
        for i, sup in enumerate(supports):
            P = sup.array[:, [0, 2]]
            if self.layout == "strips":
                gap = np.min([closest_on_polyline(line, P).distance for line in self.band_lines], axis=0)
                inside = bool(np.all(gap <= self.band_half_width - reach))
            else:
                a = _across(P)
                lo, hi = P[:, a // 2].min() - reach, P[:, a // 2].max() + reach
                inside = any(b0 <= lo and hi <= b1 for b0, b1 in self.bands(a))
            if not inside:
                out.append(i)
        return tuple(out)


def _across(P) -> int:
    """The axis (0: x, 2: z) across a board with centerline points P (m, 2) in plan, (x, z): x for a
    board that runs along z (spans less in x than in z), z otherwise."""
    return 0 if np.ptp(P[:, 0]) <= np.ptp(P[:, 1]) else 2


@lru_cache(maxsize=8)
def membrane_mesh(m: MembraneConfig) -> Mesh:
    """The mesh of membrane config ``m`` (uniform, graded, with strips or bands), memoised by value.

    A documented cache: the meshes of the 8 most recent configs are kept, so every scene of a
    design (the start, each height, each verification) gets the same :class:`Mesh` object, and
    the per-mesh caches behind it (topology, Hessian pattern, Newton systems: ``MeshCache``)
    are built once. ``membrane_mesh.cache_clear()`` drops them.
    """
    refined = m.band_edge is not None and bool(m.band_lines)
    if refined and m.layout == "grid":
        xs = banded_coordinates(m.width, m.edge, m.fine_half_size, m.coarse_edge, m.bands(0), m.band_edge)
        zs = banded_coordinates(m.depth, m.edge, m.fine_half_size, m.coarse_edge, m.bands(2), m.band_edge)
    elif m.coarse_edge is None or m.coarse_edge == m.edge:
        nx = max(2, int(round(m.width / m.edge)) + 1)
        nz = max(2, int(round(m.depth / m.edge)) + 1)
        xs, zs = np.linspace(-m.width / 2, m.width / 2, nx), np.linspace(-m.depth / 2, m.depth / 2, nz)
    else:
        xs = graded_coordinates(m.width, m.edge, m.fine_half_size, m.coarse_edge)
        zs = graded_coordinates(m.depth, m.edge, m.fine_half_size, m.coarse_edge)
    if refined and m.layout == "strips":
        return strip_mesh(xs, zs, [np.asarray(line) for line in m.band_lines], across=m.band_edge,
                          along=m.band_along, half_width=m.band_half_width, core=m.band_core, stagger=m.band_stagger)
    return grid(xs, zs, pattern=m.pattern)


@dataclass(frozen=True)
class MaterialConfig:
    """Silicone membrane (paper Sec. 5.1): E Pa, nu, thickness h m, density rho kg/m^3."""

    E: float = number(1.2e6, "(0, 1e12]", "Pa")
    nu: float = number(0.5, "(-1, 0.5]")
    h: float = number(3e-3, "(0, 0.1]", "m")
    rho: float = number(1190.0, "[0, 1e5]", "kg/m^3")

    def material(self) -> Material:
        return Material(self.E, self.nu, self.h, self.rho)

    def __post_init__(self):
        check_fields(self)


@dataclass(frozen=True)
class Support:
    """One support board: its bullnose centerline (k, 3) polyline, m, and radius r, m."""

    points: tuple[tuple[float, float, float], ...] = number(MISSING, "[-5, 5]", "m")
    radius: float = number(BOARD_RADIUS, "(0, 0.1]", "m")

    def __post_init__(self):
        check_fields(self)
        P = np.asarray(self.points, dtype=float)
        _require(P.ndim == 2 and P.shape[1] == 3 and P.shape[0] >= 2,
                 f"support points must be a list of >= 2 [x, y, z] triples, found shape {P.shape}")
        _require(bool(np.all(np.linalg.norm(np.diff(P, axis=0), axis=1) > 0)), "support points repeat a point")

    @property
    def array(self) -> np.ndarray:
        return np.asarray(self.points, dtype=float)


@dataclass(frozen=True)
class Schedule:
    """How the machine is run: inflate until the membrane clears the supports, then deflate.

    Attributes:
        inflate_pressure: first inflation pressure tried, Pa (> 0); doubled until
            the inflated membrane clears every support by ``clearance``.
        max_inflate_pressure: give up (error) above this, Pa.
        clearance: required gap between the inflated membrane and the pipes, m.
        step: initial deflation step, Pa.
        min_step: smallest step the adaptive halving may take, Pa.
        max_penetration: a step that pushes a free vertex deeper than this into
            a pipe is retried at half the step, m. None (default): the gap between a pipe
            and the strip's next row of nodes beyond the contact line, band_edge^2 / (2R),
            at most 0.3 mm (:attr:`MachineScene.penetration_limit`): a step then moves the
            contact line by about one row. Deeper steps stick rows that the membrane, held by
            the rows stuck before them, would not have reached: on 1 mm strips 0.3 mm put the
            default scene's panel 0.04 mm low, on 0.5 mm strips 0.08 mm (``docs/machine.md``).
        path_spacing: the path of every free vertex over a load step is sampled this
            often, m, and a path that went deeper than ``max_penetration`` into a pipe
            halves the step too, even where it ends outside again: a step that carries the
            membrane through a board (more than 2R = 13 mm in one step, low boards) is
            otherwise not seen. None: only the end points are tested.
        adaptive: halve/grow steps (False: fixed steps of ``step``).
    """

    inflate_pressure: float = number(400.0, "(0, 5000]", "Pa")
    max_inflate_pressure: float = number(20000.0, "(0, 1e5]", "Pa")
    clearance: float = number(0.002, "[0, 0.1]", "m")
    step: float = number(200.0, "[1, 1e5]", "Pa")
    min_step: float = number(2.0, "[0.01, 1e5]", "Pa")
    max_penetration: float | None = number(None, "[1e-6, 0.01]", "m")
    path_spacing: float | None = number(0.0015, "[1e-4, 0.1]", "m", optional=True)
    adaptive: bool = True

    def __post_init__(self):
        check_fields(self)
        _require(self.inflate_pressure <= self.max_inflate_pressure,
                 f"schedule.inflate_pressure must not exceed max_inflate_pressure = {self.max_inflate_pressure:g} Pa, "
                 f"found {self.inflate_pressure:g}")
        _require(self.min_step <= self.step,
                 f"schedule.min_step must not exceed step = {self.step:g} Pa, found {self.min_step:g}")


@dataclass(frozen=True)
class ContactConfig:
    """Step-and-project contact.

    Attributes:
        test: "edge" (default): a free vertex is in contact when it, or a point
            of one of its edges, is closer than R to a centerline (the nearer free
            endpoint of such an edge is projected); "vertex": vertices only (the
            paper's literal test; on meshes coarser than the pipe the membrane
            can then slip between vertices through the pipe).
        edge_depth: with the edge test, an edge counts only where its interior goes deeper than
            this into a pipe, m. None (default): :data:`EDGE_DEPTH` (0.1 mm) on a membrane with
            strips, 0 without (:attr:`MachineScene.edge_depth`). Between two vertices on a pipe a
            chord of length L dips in by L^2 / (8R), 0.04 mm across the default 1.5 mm strips:
            there the test is the vertex test, which sticks a vertex only where it touches; long
            edges (a board that left its strip) are still caught before a pipe slips between
            their vertices. 0 is the edge test at any depth: on 2 mm strips it sticks about twice
            the vertices and takes 2.4 times as long, and puts the panel 0.045 mm higher; on a
            mesh without strips, whose cells are larger than the pipe, it is what holds the
            membrane on the boards.
        tolerance: widens the test to d < R + tolerance, m.
        max_rounds: projection and re-solve rounds per load step.
        projection: where a penetrating vertex sticks: "path" (default) where its
            path over the load step first reached the pipe (the material point
            that touched first, as no slip means), or "radial": its closest point
            on the pipe now (the paper's literal step-and-project; its error grows
            with the penetration depth, so results then depend on
            ``schedule.max_penetration``: at 1.5 mm it put the default scene's
            panel centre 0.45 mm below the converged 0.3 mm run; path projection
            at 1.5 mm, 0.34 mm).
        loose_tol: Newton tolerance of the intermediate states (before contact has
            settled and before the final pressure), N; a residual f moves the
            membrane by about f / (E h) ~ 3e-8 m at 1e-4 N, far below what
            changes a contact decision.
        reuse_factor: carry the Cholesky factor across the loop's Newton solves
            (chord steps while they contract the residual, a new factorisation
            otherwise; :class:`~flexmold_jax.solve.FactorReuse`). The default scene
            deflates in about 60 % of the time, to the same contacts and within
            4e-8 m (``docs/machine.md``). False: every Newton step factors anew.
        exact_pins: with ``reuse_factor``, hold the DOFs pinned since the carried factor
            was made fixed exactly in its chord steps (``FactorReuse.pin_exactly``): far
            fewer factorisations (TP4's verification: 60 instead of 150).
        chord_contraction: with ``reuse_factor``, keep the carried factor while a chord step
            cuts the residual to at most this share of what it was (``FactorReuse.contraction``);
            a step that does less factors anew. TP4's verification deflation: 0.1: 145
            factorisations, 160 s; 0.25: 64, 105 s; 0.5 (the default): 29, 86 s; the
            membranes agree to 4e-8 m (``docs/machine.md``).
    """

    test: Literal["edge", "vertex"] = "edge"
    projection: Literal["path", "radial"] = "path"
    edge_depth: float | None = number(None, "[0, 0.01]", "m")
    tolerance: float = number(0.0, "[0, 0.01]", "m")
    max_rounds: int = number(60, "[1, 10000]", integer=True)
    loose_tol: float = number(1e-4, "(0, 1]", "N")
    reuse_factor: bool = True
    exact_pins: bool = True
    chord_contraction: float = number(0.5, "(0, 1)")

    def __post_init__(self):
        check_fields(self)


@dataclass(frozen=True)
class MachineScene:
    """A complete machine set-up (loadable from TOML with :func:`flexmold_jax.config.load_scene`).

    Attributes:
        supports: the support boards (typically four). Empty: the machine without its boards, as a
            design config's ``[machine]`` table gives it (the design makes them); running the
            machine (:func:`~flexmold_jax.machine.deflate`) needs them.
        pressure: target pressure, Pa (< 0: suction).
        gravity: m/s^2 (0 switches gravity off).
        panel_half_size: (x, z) half-extent of the panel region, m, for error
            metrics and the panel weight.
        panel_weight: optional weight of a cast panel on its region, N/m^2 (paper: 70).
        box_depth: depth of the vacuum box below the clamp plane, m.
        max_support_height: highest a centerline may stand above the clamp plane, m.
        bending: include bending (False: membrane-only ablation).
        tol: Newton tolerance on the free-gradient inf-norm, N.
    """

    supports: tuple[Support, ...] = ()
    membrane: MembraneConfig = field(default_factory=MembraneConfig)
    material: MaterialConfig = field(default_factory=MaterialConfig)
    schedule: Schedule = field(default_factory=Schedule)
    contact: ContactConfig = field(default_factory=ContactConfig)
    pressure: float = number(-1000.0, "[-1e5, 0)", "Pa")
    gravity: float = number(9.81, "[0, 100]", "m/s^2")
    panel_half_size: tuple[float, float] = number((0.1025, 0.1025), "(0, 2.5]", "m")
    panel_weight: float = number(0.0, "[0, 1e5]", "N/m^2")
    box_depth: float = number(0.3, "(0, 5]", "m")
    max_support_height: float = number(0.15, "[-5, 5]", "m")
    bending: bool = True
    tol: float = number(1e-9, "(0, 1]", "N")

    def __post_init__(self):
        check_fields(self)
        m = self.membrane
        if m.band_edge is not None and not m.band_lines and self.supports:
            object.__setattr__(self, "membrane", m.with_bands(self.supports))
        _require(self.max_support_height > -self.box_depth,
                 f"max_support_height must lie above -box_depth = {-self.box_depth:g} m, found {self.max_support_height:g}")
        w, d = self.membrane.width / 2, self.membrane.depth / 2
        for i, s in enumerate(self.supports):
            P = s.array
            R = s.radius + self.material.h / 2
            _require(bool(np.all(np.abs(P[:, 0]) <= w - R) and np.all(np.abs(P[:, 2]) <= d - R)),
                     f"support {i} leaves the box footprint |x| <= {w - R:.4f}, |z| <= {d - R:.4f} m")
            _require(bool(np.all(P[:, 1] <= self.max_support_height) and np.all(P[:, 1] >= -self.box_depth)),
                     f"support {i} must stay within -box_depth <= y <= max_support_height "
                     f"({-self.box_depth}, {self.max_support_height}) m, found y in [{P[:, 1].min():.4f}, {P[:, 1].max():.4f}]")
        _check_no_crossings([s.array for s in self.supports])

    @property
    def material_model(self) -> Material:
        return self.material.material()

    @property
    def board_radius(self) -> float:
        """The bullnose radius r of the first support, m; of the boards a design makes on a scene
        without supports, :data:`BOARD_RADIUS`."""
        return self.supports[0].radius if self.supports else BOARD_RADIUS

    def contact_radius(self, i: int = 0) -> float:
        """R = r + h/2 of support i, m (of :attr:`board_radius` on a scene without supports)."""
        return (self.supports[i].radius if self.supports else BOARD_RADIUS) + self.material.h / 2

    @property
    def penetration_limit(self) -> float:
        """How deep a load step may push a free vertex into a pipe, m: ``schedule.max_penetration``,
        or (None) the row gap band_edge^2 / (2R) of the refinement, R the smallest contact radius,
        at most :data:`MAX_PENETRATION` (and that without refinement)."""
        if self.schedule.max_penetration is not None:
            return self.schedule.max_penetration
        m = self.membrane
        if m.band_edge is None or not m.band_lines:
            return MAX_PENETRATION
        R = min(self.contact_radius(i) for i in range(len(self.supports)))
        return min(MAX_PENETRATION, m.band_edge ** 2 / (2 * R))

    @property
    def edge_depth(self) -> float:
        """How deep an edge's interior must go into a pipe to count in the edge test, m:
        ``contact.edge_depth``, or (None) :data:`EDGE_DEPTH` on a membrane with strips and 0 without."""
        if self.contact.edge_depth is not None:
            return self.contact.edge_depth
        m = self.membrane
        return EDGE_DEPTH if m.band_edge is not None and m.band_lines else 0.0

    @property
    def mesh(self) -> Mesh:
        """The membrane mesh (uniform or graded; boundary = clamp): :func:`membrane_mesh` of ``membrane``,
        so scenes that differ only in their supports share one mesh object (and the solver's caches)."""
        return membrane_mesh(self.membrane)

    @property
    def segments(self):
        """(S, 2, 3) centerline segments, (S,) support id, (S,) contact radius R, m."""
        segs, ids, radii = [], [], []
        for i, s in enumerate(self.supports):
            P = s.array
            segs.append(np.stack([P[:-1], P[1:]], 1))
            ids.append(np.full(P.shape[0] - 1, i))
            radii.append(np.full(P.shape[0] - 1, self.contact_radius(i)))
        return np.concatenate(segs), np.concatenate(ids), np.concatenate(radii)

    def panel_mask(self, x=None) -> np.ndarray:
        """(n,) bool: vertices whose rest x-z position lies in the panel region."""
        V = self.mesh.V_rest if x is None else x
        hx, hz = self.panel_half_size
        return (np.abs(V[:, 0]) <= hx) & (np.abs(V[:, 2]) <= hz)


def _check_no_crossings(curves):
    """Reject supports whose x-z projections cross (touching at a board's end is allowed)."""
    for a in range(len(curves)):
        for b in range(a + 1, len(curves)):
            if plan_crossings(curves[a], curves[b]):
                raise ValueError(f"supports {a} and {b} cross each other (in the x-z plane)")


@dataclass(frozen=True)
class SquareBoards:
    """Four gently curved boards around a square (:func:`square_supports`; a scene config's ``[square]``).

    Attributes:
        half: the square's half size: the centerlines lie on the planes x, z = +-half, m.
        height: the centerlines' height at the board ends, m.
        sag_radius: each centerline dips toward its middle like a section of a bowl of this
            radius, y = height + (s^2 - half^2) / (2 sag_radius), s along the board, m.
        corner_gap: the boards stop this short of the corners, m.
        samples: points per centerline.
        radius: the boards' bullnose radius, m.
    """

    half: float = number(0.13, "(0, 2.5]", "m")
    height: float = number(0.05, "[-5, 5]", "m")
    sag_radius: float = number(1.5, "(0, 1e12]", "m")
    corner_gap: float = number(0.0, "[0, 2.5]", "m")
    samples: int = number(25, "[2, 257]", integer=True)
    radius: float = number(BOARD_RADIUS, "(0, 0.1]", "m")

    def __post_init__(self):
        check_fields(self)
        _require(self.corner_gap < self.half, f"square.corner_gap must be below half = {self.half:g} m, "
                                              f"found {self.corner_gap:g}")

    def supports(self) -> tuple[Support, ...]:
        half = self.half
        s = np.linspace(-half + self.corner_gap, half - self.corner_gap, self.samples)
        y = self.height + (s**2 - half**2) / (2 * self.sag_radius)
        sides = [np.stack([np.full_like(s, half), y, s], 1), np.stack([s, y, np.full_like(s, half)], 1),
                 np.stack([np.full_like(s, -half), y, s], 1), np.stack([s, y, np.full_like(s, -half)], 1)]
        return tuple(Support(tuple(map(tuple, P.tolist())), self.radius) for P in sides)


def square_supports(**keywords) -> tuple[Support, ...]:
    """Four gently curved boards around a square: the supports of :class:`SquareBoards` (``keywords``: its fields).

    Each centerline dips toward its middle like a section of a bowl of radius
    ``sag_radius``; boards stop ``corner_gap`` short of the corners. The default 0 is the paper's
    four-piece frame: neighbouring boards meet at the corners (as the Weingarten
    supports of a design do), so the contact ring closes and the interior
    sub-problem applies. With a gap the membrane stays free across each corner and
    the panel region is coupled to the outside there.
    """
    return SquareBoards(**keywords).supports()


def default_scene(**overrides) -> MachineScene:
    """The default scene: four gently curved supports around a 205 x 205 mm panel region, p = -1000 Pa."""
    kw = dict(supports=square_supports(), membrane=MembraneConfig())
    kw.update(overrides)
    return MachineScene(**kw)
