"""Where facade panels meet: seams, their gap and kink, and the consensus that designs neighbours together.

The paper designs each facade panel alone (Sec. 6.2) and notes that avoiding kinks would need
adjacent panels optimised together. Here a seam is an edge two panels' footprints share. Along it
the two verified membranes, each carried into facade coordinates by its own re-fitted pose
(:func:`to_facade`), are compared at points of the design surface:

* the **gap**: the distance between the two membranes' closest points to each sample of the edge;
* the **kink**: the angle between the two membranes' normals there. Normals are interpolated from
  area-weighted vertex normals (:func:`vertex_normals`), so a smooth membrane meshed with flat
  triangles shows no kink of its own facets.

The **consensus** (:func:`consensus_points`) is what the seam-aware design asks of both panels:
across a band a few millimetres either side of the edge, the midpoint of the two membranes. Each
panel's target gains these points (:func:`seam_target`), on its own side and beyond its edge into
the neighbour's footprint (the membrane is much larger than the panel), so the two are pulled to
the same position and slope. Their weight trades the kink against the panel's divergence from the
design surface. :func:`redesign` continues a panel's design from an earlier one
(:class:`DesignStart`) with such a target. The facade runs (:func:`flexmold_jax.facade.run_facade`)
alternate the two in passes, each panel an independent task.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..machine.scene import MachineScene
from ..ranges import check_fields, number
from .objective import closest_points
from .options import DesignOptions
from .pressure import Target
from .result import DesignResult
from .rounds import optimize_supports
from .search import pipes
from .weingarten import weingarten_fit

__all__ = ["Seam", "SeamOptions", "DesignStart", "footprint", "facade_seams", "vertex_normals", "surface_samples",
           "to_facade", "seam_metrics", "consensus_points", "seam_target", "redesign"]


@dataclass(frozen=True)
class SeamOptions:
    """How a facade designs its seams (``[seams]`` of a facade config).

    Attributes:
        passes: seam-aware passes after the panels are designed alone (0: each panel alone, as the paper).
        rounds: design rounds of each panel per pass, continuing from its previous pass.
        weight: weight of the seam points against the panel's own: each seam point weighs ``weight``
            times one of the panel's target points (the kink against the divergence from the design).
        band: half width of the band across each seam that the consensus covers, m.
        rows: sample rows across the band (odd: the middle one is the edge itself).
        samples: samples along each seam.
    """

    passes: int = number(2, "[0, 20]", integer=True)
    rounds: int = number(3, "[1, 50]", integer=True)
    weight: float = number(1.0, "[0, 1e6]")
    band: float = number(0.01, "[0, 0.05]", "m")
    rows: int = number(5, "[1, 21]", integer=True)
    samples: int = number(41, "[2, 401]", integer=True)

    def __post_init__(self):
        check_fields(self)
        if self.rows % 2 == 0:
            raise ValueError(f"rows must be odd (the middle row is the edge), found {self.rows}")


@dataclass(frozen=True)
class Seam:
    """An edge two facade panels share.

    Attributes:
        a, b: the two panels' names; ``b`` lies on the side of increasing ``across``.
        points: (rows, samples, 3) design-surface points, facade coordinates, m: row ``rows // 2`` on
            the edge, the rows before it inside ``a``'s footprint, those after inside ``b``'s.
        across: (rows,) signed offset of each row from the edge, m (negative toward ``a``).
    """

    a: str
    b: str
    points: np.ndarray
    across: np.ndarray

    @property
    def key(self) -> str:
        return f"{self.a}-{self.b}"

    @property
    def edge(self) -> np.ndarray:
        """(samples, 3) the design surface along the edge, facade coordinates, m."""
        return self.points[len(self.across) // 2]


def footprint(panel) -> tuple[float, float, float, float]:
    """(x_min, x_max, z_min, z_max) of a height-field panel in facade coordinates (its corners + offset), m."""
    c = np.asarray(panel.surface(np.array([0.0, 1.0, 0.0, 1.0]), np.array([0.0, 0.0, 1.0, 1.0]))).reshape(-1, 3)
    c = c + np.asarray(panel.offset)
    return float(c[:, 0].min()), float(c[:, 0].max()), float(c[:, 2].min()), float(c[:, 2].max())


def _surface_at(panel, x, z) -> np.ndarray:
    """(k, 3) the design surface of a height-field panel over facade plan points (x, z), facade coordinates.
    The panel's u runs with x and v against z over its footprint (the library's panels)."""
    x0, x1, z0, z1 = footprint(panel)
    u, v = (np.asarray(x) - x0) / (x1 - x0), (z1 - np.asarray(z)) / (z1 - z0)
    P = np.asarray(panel.surface(np.clip(u, 0.0, 1.0), np.clip(v, 0.0, 1.0))).reshape(-1, 3) + np.asarray(panel.offset)
    if not np.allclose(P[:, [0, 2]], np.column_stack([x, z]), atol=1e-7):
        raise ValueError(f"panel {panel.name}: its surface is not a height field with u along x and v against z")
    return P


def facade_seams(facade_panels, options: SeamOptions | None = None, tol: float = 1e-6) -> list[Seam]:
    """Every edge that two of ``facade_panels`` (with their ``offset``) share, sampled for the seams.

    Two footprints share an edge where one's x_max is the other's x_min (or the same in z) over the
    same extent, to ``tol`` m.
    """
    o = options or SeamOptions()
    fp = [footprint(p) for p in facade_panels]
    d = np.linspace(-o.band, o.band, o.rows) if o.rows > 1 else np.zeros(1)
    out = []
    for i, (pa, fa) in enumerate(zip(facade_panels, fp)):
        for pb, fb in zip(facade_panels[i + 1:], fp[i + 1:]):
            for axis in (0, 1):  # 0: the seam is a line of constant x; 1: of constant z
                lo, hi = (2, 3) if axis == 0 else (0, 1)
                if abs(fa[lo] - fb[lo]) > tol or abs(fa[hi] - fb[hi]) > tol:
                    continue
                end = 2 * axis + 1  # the footprint's upper bound across the seam; end - 1 its lower one
                for first, second, f1, f2 in ((pa, pb, fa, fb), (pb, pa, fb, fa)):
                    if abs(f1[end] - f2[end - 1]) < tol:
                        break
                else:
                    continue
                line = f1[end]
                s = np.linspace(fa[lo], fa[hi], o.samples)
                rows = []
                for dk in d:
                    owner = first if dk <= 0 else second
                    c = np.full_like(s, line + dk)
                    rows.append(_surface_at(owner, c, s) if axis == 0 else _surface_at(owner, s, c))
                out.append(Seam(first.name, second.name, np.stack(rows), d))
    return out


def vertex_normals(x, F) -> np.ndarray:
    """(n, 3) unit area-weighted vertex normals of the mesh (x (n, 3), F (m, 3))."""
    x, F = np.asarray(x, float).reshape(-1, 3), np.asarray(F)
    fn = np.cross(x[F[:, 1]] - x[F[:, 0]], x[F[:, 2]] - x[F[:, 0]])  # |fn| = 2 area
    n = np.zeros_like(x)
    for k in range(3):
        np.add.at(n, F[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def surface_samples(x, F, P, normals=None) -> tuple[np.ndarray, np.ndarray]:
    """The mesh's closest points to P (k, 3) and its unit normals there, interpolated from
    :func:`vertex_normals` (``normals``, if computed already): ((k, 3) m, (k, 3))."""
    x, F = np.asarray(x, float).reshape(-1, 3), np.asarray(F)
    n = vertex_normals(x, F) if normals is None else normals
    corr = closest_points(x, F, np.asarray(P, float).reshape(-1, 3))
    face, bary = F[np.asarray(corr.face)], np.asarray(corr.bary)
    q = np.einsum("ij,ijk->ik", bary, x[face])
    m = np.einsum("ij,ijk->ik", bary, n[face])
    return q, m / np.linalg.norm(m, axis=1, keepdims=True)


def to_facade(x, R, t, offset) -> np.ndarray:
    """Membrane positions x (n, 3), machine frame, in facade coordinates: R^T (x - t) + offset, m."""
    return (np.asarray(x, float).reshape(-1, 3) - np.asarray(t)) @ np.asarray(R) + np.asarray(offset)


def seam_metrics(seam: Seam, side_a, side_b) -> dict:
    """Gap (mm) and kink (degrees) along the edge, per sample (``gap_mm``, ``kink_deg``), mean and max,
    of two membranes' samples of ``seam``.

    ``side_a``, ``side_b``: (points, normals), each (rows * samples, 3), of :func:`surface_samples`
    at ``seam.points`` for the membranes of ``seam.a`` and ``seam.b``.
    """
    rows, k = seam.points.shape[:2]
    mid = slice((rows // 2) * k, (rows // 2 + 1) * k)
    qa, na = (np.asarray(v)[mid] for v in side_a)
    qb, nb = (np.asarray(v)[mid] for v in side_b)
    gap = 1e3 * np.linalg.norm(qa - qb, axis=1)
    kink = np.degrees(np.arccos(np.clip(np.abs(np.sum(na * nb, axis=1)), 0.0, 1.0)))
    return dict(panels=[seam.a, seam.b], gap_mean_mm=float(gap.mean()), gap_max_mm=float(gap.max()),
                kink_mean_deg=float(kink.mean()), kink_max_deg=float(kink.max()), gap_mm=gap.tolist(),
                kink_deg=kink.tolist())


def consensus_points(side_a, side_b) -> np.ndarray:
    """(rows * samples, 3) the midpoints of two membranes' samples of a seam, facade coordinates, m."""
    return 0.5 * (np.asarray(side_a[0]) + np.asarray(side_b[0]))


def seam_target(base: Target, points, weight: float) -> Target:
    """``base`` (a panel's target) with the seam points ``points`` (j, 3) (panel frame) appended, each
    weighing ``weight`` times the mean of ``base``'s weights; the panel's metrics stay on its own points."""
    P = np.asarray(points, float).reshape(-1, 3)
    k = base.points.shape[0]
    w = np.full(P.shape[0], weight * float(np.mean(base.weights)))
    return Target(np.vstack([base.points, P]), base.R, base.t, np.concatenate([base.weights, w]), n_panel=k)


@dataclass(frozen=True)
class DesignStart:
    """What a design continues from: the boards, p*, the pose and the mesh it ran on.

    Attributes:
        curves: four (m, 3) centerlines, machine frame, m.
        p: pressure, Pa.
        R, t: the pose (machine = R y + t), the verification's re-fitted one.
        band_lines: the mesh's refinement lines (``MembraneConfig.band_lines``), so the mesh is the same.
        panel_half_size: the scene's panel region, m.
    """

    curves: tuple
    p: float
    R: np.ndarray
    t: np.ndarray
    band_lines: tuple
    panel_half_size: tuple

    @classmethod
    def from_design(cls, design: DesignResult) -> "DesignStart":
        R, t = design.verification_pose if design.verification_pose is not None else (design.R, design.t)
        return cls(tuple(np.asarray(c, float) for c in design.curves), float(design.p_star), np.asarray(R, float),
                   np.asarray(t, float), design.scene.membrane.band_lines, tuple(design.scene.panel_half_size))

    def as_dict(self) -> dict:
        """JSON-able (lists of floats)."""
        return dict(curves=[np.asarray(c).tolist() for c in self.curves], p=self.p, R=self.R.tolist(),
                    t=self.t.tolist(), band_lines=[list(map(list, b)) for b in self.band_lines],
                    panel_half_size=list(self.panel_half_size))

    @classmethod
    def from_dict(cls, d: dict) -> "DesignStart":
        return cls(tuple(np.asarray(c, float) for c in d["curves"]), float(d["p"]), np.asarray(d["R"], float),
                   np.asarray(d["t"], float), tuple(tuple(map(tuple, b)) for b in d["band_lines"]),
                   tuple(d["panel_half_size"]))

    def scene(self, scene: MachineScene) -> MachineScene:
        """``scene`` (its material, schedule, contact, membrane size) with this start's boards, mesh and pressure."""
        sc = dataclasses.replace(scene, membrane=dataclasses.replace(scene.membrane, band_lines=self.band_lines),
                                 panel_half_size=self.panel_half_size, pressure=self.p)
        return dataclasses.replace(sc, supports=pipes(self.curves, scene.board_radius))


def redesign(panel, scene: MachineScene, start: DesignStart, options: DesignOptions | None = None, *,
             points=None, weight: float = 0.0, rounds: int | None = None, checkpoint=None, resume: bool = False,
             machine=None) -> DesignResult:
    """Continue a design of ``panel`` from ``start`` on the machine ``scene``, with extra target points.

    The rounds of :func:`~flexmold_jax.design.optimize_supports` from ``start``'s boards, pressure and
    pose (no height search), for the panel's target plus ``points`` (j, 3) (panel frame, m; e.g. a
    seam's consensus) at ``weight`` (:func:`seam_target`). ``rounds`` overrides ``options.rounds``.
    The result's metrics and target are the panel's own points'; its ``fit`` is the panel's Weingarten
    fit (as :func:`~flexmold_jax.design.design_mold`'s), its ``init`` None.
    """
    opts = options or DesignOptions()
    opts = dataclasses.replace(opts, h0="eq7", rounds=opts.rounds if rounds is None else int(rounds))
    base = Target.from_panel(panel, start.R, start.t, samples=opts.target_samples)
    target = base if points is None or len(points) == 0 else seam_target(base, points, weight)
    design = optimize_supports(start.scene(scene), target, opts, checkpoint=checkpoint, resume=resume,
                               machine=machine)
    return dataclasses.replace(design, target=Target(base.points, design.target.R, design.target.t, base.weights),
                               fit=weingarten_fit(panel, opts.weingarten))
