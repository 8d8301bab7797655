"""Machine outputs and figures of a mold design (:class:`~flexmold_jax.design.DesignResult`).

:func:`write_design` writes into one folder, every file atomically (a
temporary file in the folder, then ``os.replace``; see :mod:`flexmold_jax.output`),
so an interrupted or failing write never leaves a partial file under a
result's name. Lengths are metres unless a key or column says ``_mm``.

Files
-----
``metrics.json`` (schema ``"flexmold_jax.design/1"``)::

    {
      "schema": "flexmold_jax.design/1",
      "optimized": {...},                 # Table-1 metrics of the optimised membrane
      "verification": {...} | null,       # re-simulation with the extracted curves (pose re-fitted)
      "verification_fixed_pose": {...} | null,  # re-simulation, the design's pose
      "initial": {...} | null,            # Weingarten start at p*
      "p_star_pa": float,                 # optimal pressure, Pa (< 0: suction)
      "steps": int,                       # accepted local-global steps (len(history) - 1)
      "h0_m": float, "h0_eq7_m": float,   # curve-centroid height used / given by Eq. 7
      "h0_search": [{"lift_m", "p_star_pa", "D", "mae_mm", "chosen"}],  # h0 = "search": heights tried
      "pose": {"R": 3x3, "t_m": 3},       # final panel pose, machine = R y + t
      "timings_s": {phase: seconds},
      "history": [{"step", "D_m2", "mae_mm", "boundary_mae_mm", "eta", "halvings",
                   "seconds", "pose"}],   # mae_mm of step 0 = initial["mae_mm"]
      "weingarten": {"lam", "mu", "p", "rms_distance_m"},
      "rounds": [{"optimized": {...}, "verification": {...},   # every design round
                  "trust_radius_m", "moved_m",                    # (None without a trust radius)
                  "boards_outside_bands"}],                       # boards off the mesh's fine bands
      "chosen_round": int                 # the round reported above (0-based)
    }

  Each metrics block is the dict of
  :func:`~flexmold_jax.design.metrics.table1_metrics`: ``mae_mm``,
  ``mape_pct``, ``max_mm``, ``rmax_pct``, ``rms_mm``, ``boundary_mae_mm``,
  ``n_points``, ``bbox_mm``, ``diagonal_mm`` and per axis ``x``/``y``/``z``
  (``mae_mm``, ``mape_pct``, ``max_mm``, ``rmax_pct``; y is up).

``membrane.vtu`` / ``membrane.ply``
  The optimised membrane. Point data: ``height`` (y, m),
  ``distance_to_target`` (m, each vertex to the triangulated posed target; far
  from the panel this is just the distance to the panel's edge) and, when the
  design was verified, ``pinned`` / ``contact_curve`` (-1: free) of the
  verification run (same mesh, so the contact set the machine makes).

``verification.vtu`` (verified designs only)
  The re-simulated membrane with ``height``, ``distance_to_target`` (design
  pose), ``pinned``, ``contact_curve`` and ``offset_from_optimized`` (m, (n, 3)).

``target.vtu`` / ``target.ply``
  The posed target points (machine frame) triangulated on their square
  parameter grid (``samples`` x ``samples`` points, index ``i * samples + j``;
  two triangles per grid cell, oriented with the normal up). Point data
  ``distance_to_membrane`` (m, to the optimised membrane) and, in the VTU,
  ``panel_xyz`` (the points in the panel frame, m). A point count that is no
  square is triangulated by a Delaunay triangulation of its x-z projection.

``curves.csv``
  Columns ``curve,index,x_m,y_m,z_m``: the four centerlines, machine frame,
  full double precision.

``curves.dxf`` (millimetres, ``$INSUNITS = 4``)
  One board per curve, each in its own 2-D frame: ``u`` = distance along the
  board's horizontal direction ``d`` (the x-z projection of the centerline's
  first-to-last chord, normalised) from the board origin ``o`` (the first
  centerline point dropped to y = 0), ``v`` = machine height y; so a
  centerline point p has (u, v) = ((p - o) . d, p_y) and lies, up to its small
  off-plane offset (``max_off_plane_m`` in machine.json), at o + u d + v e_y.
  Layers per board i:

  * ``BOARD_i``: the centerline (open LWPOLYLINE, one vertex per centerline
    point) -- the centre of the bullnose circle, i.e. the pipe centerline the
    membrane is simulated against;
  * ``BOARD_i_PROFILE``: the closed cut outline of the board: its top edge is
    the centerline offset by the bullnose radius r along the in-plane upward
    normal (the envelope of the bullnose circles, i.e. the apex of the rounded
    edge: the board is cut to this line and the edge then rounded with a
    radius-r bead cutter), then straight down at both ends to the base line
    ``v = min(v_centerline) - 50 mm``, and along it back.

  The four boards overlap in the drawing (each in its own frame); they are
  separated by layer.

``design.3dm`` (when rhino3dm is installed)
  The design as one Rhino file: a layer per board centerline (``BOARD_i``), the
  verified membrane coloured by its distance to the target, the target posed as
  that distance measures it, and the clamp frame (:mod:`flexmold_jax.output.rhino`).

``machine.json`` (schema ``"flexmold_jax.machine/1"``)
  ``p_star_pa``; ``sensor``: ``x_m``, ``z_m`` (centre of the panel region:
  mean x and z of the posed target), ``target_height_m`` (the optimised
  membrane's height there, :func:`~flexmold_jax.machine.deflate.height_at`;
  the laser sensor's set point) and ``verification_height_m``; ``h0_m``,
  ``h0_eq7_m``; ``bullnose_radius_m`` (board 0; per board in ``boards``),
  ``contact_radius_m`` (R = r + h/2); ``membrane``: ``width_m``, ``depth_m``;
  ``pose``; ``boards``: per curve ``curve``, ``layer``, ``origin_m`` (3),
  ``direction`` (unit, horizontal), ``up`` ([0, 1, 0]), ``normal`` (unit
  horizontal normal of the board plane), ``length_m`` (u extent of the
  centerline), ``u_range_m``, ``min_height_m`` / ``max_height_m`` (centerline
  y), ``max_off_plane_m``, ``bullnose_radius_m``, ``base_height_m`` (the DXF
  base line, m).

Figures (``figures=True``; matplotlib through its Agg canvas, pyvista off-screen)
  ``fig11_row.png``: as one row of the paper's Fig. 11, the closest-point
  projection of the target panel onto the membrane (the membrane's panel
  region) for the snapshots at steps 0 (initialisation), N/10, N/4, N/2 and N
  (rounded, unique; N: the last step of the round returned), coloured by the distance to the target with a common
  scale, mm; each with the pose of its step. Rendered with pyvista; if that
  fails, a matplotlib top-view tri-plot is drawn instead and a
  ``RuntimeWarning`` says so.
  ``objective.png``: D (m^2, log scale) against the step, the boundary MAE
  (mm) on a twin axis. ``distances_kde.png``: Gaussian KDEs of the target
  to membrane distances (mm) for initial, optimised and verification (the
  verification at the design's pose). ``curves.png``: top view (x-z) of the
  curves and the posed target outline, and the side elevation of each board
  (height against u).
"""
from __future__ import annotations

import csv
import importlib.util
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..machine.deflate import height_at
from ..design.metrics import distances, error_vectors
from .files import atomic_path, vtk_faces, write_json, write_membrane

__all__ = ["SCHEMA", "MACHINE_SCHEMA", "write_design", "board_frames", "target_faces", "fig11_steps",
           "membrane_point_data", "verification_pose", "verification_point_data", "ShownMembrane",
           "shown_membrane"]

SCHEMA = "flexmold_jax.design/1"
MACHINE_SCHEMA = "flexmold_jax.machine/1"
BASE_DEPTH_MM = 50.0  # the DXF base line lies this far below the lowest centerline point


# ----------------------------------------------------------------------------- geometry helpers

def target_faces(points_xz_or_k, posed=None) -> np.ndarray:
    """(f, 3) triangles of the target points on their square parameter grid.

    Args:
        points_xz_or_k: the number of points k (a square) or the posed (k, 3) points.
        posed: optional (k, 3) posed points; the triangles are oriented so that
            their mean normal points up (+y). Without it the grid order is kept.
    """
    if np.ndim(points_xz_or_k) == 0:
        k, P = int(points_xz_or_k), posed
    else:
        P = np.asarray(points_xz_or_k, dtype=float)
        k = P.shape[0]
    s = int(round(np.sqrt(k)))
    if s * s == k and s >= 2:
        i, j = np.meshgrid(np.arange(s - 1), np.arange(s - 1), indexing="ij")
        a = (i * s + j).ravel()
        b, c, d = a + s, a + s + 1, a + 1
        F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    else:
        if P is None:
            raise ValueError(f"{k} target points are no square grid; pass the points to triangulate them")
        from scipy.spatial import Delaunay
        F = Delaunay(np.asarray(P)[:, [0, 2]]).simplices
    if P is not None:
        T = np.asarray(P)[F]
        n = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
        if n[:, 1].sum() < 0:
            F = F[:, [0, 2, 1]]
    return F.astype(np.int32)


def board_frames(curves) -> list[dict]:
    """Per centerline (m, 3): its board frame and the (m, 2) board coordinates (u, v), m.

    u = (p - o) . d with d the unit x-z chord direction (first to last point) and
    o the first point at y = 0; v = p_y. Returns dicts with ``origin`` (3,),
    ``direction`` d (3,), ``normal`` (3,) = e_y x d (unit, horizontal),
    ``uv`` ((m, 2) m), ``off_plane`` ((m,) signed offsets (p - o) . normal from
    the board plane, m) and ``points`` (the centerline, (m, 3) m).
    """
    out = []
    for c in curves:
        P = np.asarray(c, dtype=np.float64).reshape(-1, 3)
        chord = P[-1] - P[0]
        d = np.array([chord[0], 0.0, chord[2]])
        if np.linalg.norm(d) < 1e-12:  # degenerate chord: principal x-z direction of the points
            Q = P[:, [0, 2]] - P[:, [0, 2]].mean(0)
            w = np.linalg.svd(Q, full_matrices=False)[2][0] if np.any(Q) else np.array([1.0, 0.0])
            d = np.array([w[0], 0.0, w[1]])
        d = d / np.linalg.norm(d)
        o = np.array([P[0, 0], 0.0, P[0, 2]])
        nrm = np.cross(np.array([0.0, 1.0, 0.0]), d)
        uv = np.stack([(P - o) @ d, P[:, 1]], 1)
        out.append(dict(origin=o, direction=d, normal=nrm, uv=uv, off_plane=(P - o) @ nrm, points=P))
    return out


def _offset_up(uv, r):
    """The polyline (m, 2) offset by r along its upward in-plane normal (mitred vertices)."""
    t = np.diff(uv, axis=0)
    t = t / np.linalg.norm(t, axis=1, keepdims=True)
    n = np.stack([-t[:, 1], t[:, 0]], 1)
    n = np.where((n[:, 1] < 0)[:, None], -n, n)  # upward side
    vn = np.zeros_like(uv)
    vn[:-1] += n
    vn[1:] += n
    vn /= np.linalg.norm(vn, axis=1, keepdims=True)
    seg = np.vstack([n[:1], n])  # an adjacent segment's normal at each vertex, for the mitre length
    cos = np.clip(np.einsum("ij,ij->i", vn, seg), 0.5, 1.0)  # limit the mitre at sharp kinks
    return uv + (r / cos)[:, None] * vn


def _posed(points, R, t):
    return np.asarray(points, dtype=float) @ np.asarray(R, dtype=float).T + np.asarray(t, dtype=float)


def _step_pose(design, k):
    """The pose (R, t) of snapshot k: its history entry's pose where recorded, else the final pose."""
    hist = design.history
    if len(hist) == len(design.snapshots) and isinstance(hist[k], dict) and hist[k].get("pose") is not None:
        pose = hist[k]["pose"]
        return np.asarray(pose["R"], float), np.asarray(pose["t"], float)
    return np.asarray(design.R, float), np.asarray(design.t, float)


def fig11_steps(n_steps: int) -> list[int]:
    """Snapshot indices 0, N/10, N/4, N/2, N (rounded, unique, ascending) for N accepted steps."""
    N = int(n_steps)
    return sorted({int(round(N * f)) for f in (0.0, 0.1, 0.25, 0.5, 1.0)})


# ----------------------------------------------------------------------------- machine outputs

def _f(v):
    return None if v is None else float(np.asarray(v))


def _history(design) -> list[dict]:
    init = (design.metrics or {}).get("initial") or {}
    rows = []
    for h in design.history:
        step = int(h.get("step", len(rows)))
        mae = h.get("mae_mm", init.get("mae_mm") if step == 0 else None)
        row = dict(step=step, D_m2=_f(h.get("D")), mae_mm=_f(mae), boundary_mae_mm=_f(h.get("boundary_mae_mm")),
                   eta=_f(h.get("eta")), halvings=None if h.get("halvings") is None else int(h["halvings"]),
                   seconds=_f(h.get("seconds")))
        if h.get("pose") is not None:
            row["pose"] = {"R": np.asarray(h["pose"]["R"], float), "t_m": np.asarray(h["pose"]["t"], float)}
        rows.append(row)
    return rows


def _metrics_json(design) -> dict:
    m = design.metrics or {}
    fit = design.fit
    return {
        "schema": SCHEMA,
        "optimized": m.get("optimized"),
        "verification": m.get("verification"),
        "verification_fixed_pose": m.get("verification_fixed_pose"),
        "initial": m.get("initial"),
        "p_star_pa": float(design.p_star),
        "steps": max(len(design.history) - 1, 0),
        "h0_m": float(design.h0),
        "h0_eq7_m": float(design.h0_eq7),
        "h0_search": list(getattr(design, "h0_search", ())),
        "pose": {"R": np.asarray(design.R, float), "t_m": np.asarray(design.t, float)},
        "timings_s": {str(k): float(v) for k, v in (design.timings or {}).items()},
        "history": _history(design),
        "weingarten": {"lam": _f(fit.lam), "mu": _f(fit.mu), "p": _f(fit.p),
                       "rms_distance_m": _f(fit.rms_distance)},
        "rounds": list(getattr(design, "rounds", ()) or ()),
        "chosen_round": int(getattr(design, "chosen_round", 0)),
    }


def _write_csv(path, curves) -> Path:
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["curve", "index", "x_m", "y_m", "z_m"])
            for i, c in enumerate(curves):
                for j, p in enumerate(np.asarray(c, dtype=np.float64).reshape(-1, 3)):
                    w.writerow([i, j, *(repr(float(v)) for v in p)])
    return Path(path)


def _radius(scene, i) -> float:
    sup = scene.supports
    return float(sup[i].radius if i < len(sup) else sup[0].radius)


def _write_dxf(path, frames, scene) -> Path:
    import ezdxf
    from ezdxf import units

    doc = ezdxf.new("R2010", setup=False)
    doc.units = units.MM
    doc.header["$INSUNITS"] = 4
    doc.header["$MEASUREMENT"] = 1  # metric
    msp = doc.modelspace()
    for i, fr in enumerate(frames):
        uv = fr["uv"] * 1e3
        r = _radius(scene, i) * 1e3
        center, profile = f"BOARD_{i}", f"BOARD_{i}_PROFILE"
        doc.layers.add(center, color=1 + i)
        doc.layers.add(profile, color=7)
        msp.add_lwpolyline([tuple(p) for p in uv], format="xy", close=False, dxfattribs={"layer": center})
        top = _offset_up(uv, r)
        base = float(uv[:, 1].min() - BASE_DEPTH_MM)
        outline = np.vstack([top, [[top[-1, 0], base], [top[0, 0], base]]])
        msp.add_lwpolyline([tuple(p) for p in outline], format="xy", close=True, dxfattribs={"layer": profile})
    with atomic_path(path) as tmp:
        doc.saveas(tmp)
    return Path(path)


def _machine_json(design, frames, F) -> dict:
    scene = design.scene
    posed = np.asarray(design.target.posed, dtype=float)
    sx, sz = float(posed[:, 0].mean()), float(posed[:, 2].mean())
    h = float(height_at(np.asarray(design.membrane), F, [[sx, sz]])[0])
    hv = None
    if design.verification is not None:
        hv = float(height_at(np.asarray(design.verification.x), F, [[sx, sz]])[0])
    boards = []
    for i, fr in enumerate(frames):
        u, v = fr["uv"][:, 0], fr["uv"][:, 1]
        boards.append(dict(curve=i, layer=f"BOARD_{i}", origin_m=fr["origin"], direction=fr["direction"],
                           up=[0.0, 1.0, 0.0], normal=fr["normal"], length_m=float(u.max() - u.min()),
                           u_range_m=[float(u.min()), float(u.max())], min_height_m=float(v.min()),
                           max_height_m=float(v.max()), max_off_plane_m=float(np.abs(fr["off_plane"]).max()),
                           bullnose_radius_m=_radius(scene, i),
                           base_height_m=float(v.min() - BASE_DEPTH_MM * 1e-3), n_points=int(len(u))))
    return {
        "schema": MACHINE_SCHEMA,
        "p_star_pa": float(design.p_star),
        "sensor": {"x_m": sx, "z_m": sz, "target_height_m": h, "verification_height_m": hv},
        "h0_m": float(design.h0),
        "h0_eq7_m": float(design.h0_eq7),
        "bullnose_radius_m": _radius(scene, 0),
        "contact_radius_m": float(scene.contact_radius(0)),
        "membrane": {"width_m": float(scene.membrane.width), "depth_m": float(scene.membrane.depth)},
        "pose": {"R": np.asarray(design.R, float), "t_m": np.asarray(design.t, float)},
        "boards": boards,
    }


# ----------------------------------------------------------------------------- figures

def _save(fig, path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=130, bbox_inches="tight", format="png")
    return Path(path)


def _last_step(design) -> int:
    """Snapshot index of the returned design: the last step of its round (later, discarded
    rounds are not part of the path to it); the last snapshot where rounds are not recorded."""
    hist, r = design.history, getattr(design, "chosen_round", None)
    if r is None or len(hist) != len(design.snapshots):
        return len(design.snapshots) - 1
    return max(k for k, h in enumerate(hist) if isinstance(h, dict) and h.get("round", 0) <= r)


def _fig11_data(design, F):
    N = _last_step(design)
    rows = []
    for k in fig11_steps(N):
        R, t = _step_pose(design, k)
        P = _posed(design.target.points, R, t)
        e = error_vectors(np.asarray(design.snapshots[k]), F, P)
        d = np.linalg.norm(e, axis=1) * 1e3
        rows.append((k, P + e, d))
    return rows, N


def _step_label(k: int, N: int) -> str:
    if k == 0:
        return "init"
    if k == N:
        return "N"
    return next(lab for f, lab in ((0.1, "N/10"), (0.25, "N/4"), (0.5, "N/2")) if int(round(N * f)) == k)


def _fig11_pyvista(path, rows, N, TF):
    import pyvista as pv

    vmax = max(float(max(d.max() for _, _, d in rows)), 1e-6)
    allp = np.vstack([x for _, x, _ in rows])
    c = allp.mean(0)
    span = float(np.linalg.norm(np.ptp(allp, axis=0))) or 1.0
    faces = vtk_faces(TF)
    n = len(rows)
    pl = pv.Plotter(off_screen=True, shape=(1, n), window_size=(420 * n, 460), border=False)
    try:
        for col, (k, X, d) in enumerate(rows):
            pl.subplot(0, col)
            surf = pv.PolyData(X, faces)
            surf.point_data["distance (mm)"] = d
            pl.add_mesh(surf, scalars="distance (mm)", clim=[0.0, vmax], cmap="viridis", smooth_shading=True,
                        show_scalar_bar=(col == n - 1),
                        scalar_bar_args=dict(title="mm", vertical=True, position_x=0.84,
                                             position_y=0.1, height=0.75, width=0.07, fmt="%.2f"))
            pl.add_text(f"step {k}/{N} ({_step_label(k, N)})\nMAE {d.mean():.3f} mm", font_size=10)
            pl.camera.focal_point = tuple(c)
            pl.camera.position = tuple(c + span * np.array([0.6, 1.5, 1.15]))
            pl.camera.up = (0.0, 1.0, 0.0)
        with atomic_path(path) as tmp:
            pl.screenshot(str(tmp))
    finally:
        pl.close()
    return Path(path)


def _fig11_matplotlib(path, rows, N, TF, note):
    from matplotlib.figure import Figure
    from matplotlib.tri import Triangulation

    vmax = max(float(max(d.max() for _, _, d in rows)), 1e-6)
    n = len(rows)
    fig = Figure(figsize=(3.2 * n + 0.8, 3.4))
    axes = fig.subplots(1, n, squeeze=False)[0]
    im = None
    for ax, (k, X, d) in zip(axes, rows):
        tri = Triangulation(X[:, 0] * 1e3, X[:, 2] * 1e3, TF)
        im = ax.tripcolor(tri, d, shading="gouraud", vmin=0.0, vmax=vmax, cmap="viridis")
        ax.set_aspect("equal")
        ax.set_title(f"step {k}/{N} ({_step_label(k, N)}), MAE {d.mean():.3f} mm", fontsize=9)
        ax.set_xlabel("x (mm)")
    axes[0].set_ylabel("z (mm)")
    fig.colorbar(im, ax=list(axes), label="distance (mm)")
    fig.suptitle(f"top view (matplotlib fallback: {note})", fontsize=8)
    return _save(fig, path)


def _objective_fig(path, design):
    from matplotlib.figure import Figure

    hist = _history(design)
    steps = np.array([h["step"] for h in hist])
    D = np.array([np.nan if h["D_m2"] is None else h["D_m2"] for h in hist], dtype=float)
    fig = Figure(figsize=(6, 3.6))
    ax = fig.subplots()
    ax.plot(steps, np.maximum(D, 1e-300), "o-", color="k", ms=3, label="D")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("D (m$^2$)")
    ax2 = ax.twinx()
    b = np.array([np.nan if h["boundary_mae_mm"] is None else h["boundary_mae_mm"] for h in hist], dtype=float)
    m = np.array([np.nan if h["mae_mm"] is None else h["mae_mm"] for h in hist], dtype=float)
    ax2.plot(steps, b, "s-", color="tab:blue", ms=3, label="boundary MAE")
    ax2.plot(steps, m, "--", color="tab:orange", lw=1, label="MAE")
    ax2.set_ylabel("MAE (mm)")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="upper right")
    ax.set_title(f"objective, p* = {design.p_star:.0f} Pa", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def _kde_fig(path, design, F):
    from matplotlib.figure import Figure
    from scipy.stats import gaussian_kde

    sets = []
    R0, t0 = _step_pose(design, 0)
    sets.append(("initial", distances(np.asarray(design.snapshots[0]), F, _posed(design.target.points, R0, t0))))
    posed = np.asarray(design.target.posed, float)
    sets.append(("optimized", distances(np.asarray(design.membrane), F, posed)))
    if design.verification is not None:
        vpose = getattr(design, "verification_pose", None)
        label = "verification" if vpose is not None else "verification (design pose)"
        vposed = posed if vpose is None else _posed(design.target.points, *vpose)
        sets.append((label, distances(np.asarray(design.verification.x), F, vposed)))
    fig = Figure(figsize=(6, 3.6))
    ax = fig.subplots()
    hi = max(float(d.max()) for _, d in sets) * 1e3
    grid = np.linspace(0.0, max(hi * 1.15, 1e-3), 400)
    colors = ("tab:red", "tab:blue", "tab:green")
    for (name, d), col in zip(sets, colors):
        d = d * 1e3
        if d.size >= 2 and np.ptp(d) > 1e-12:
            try:
                y = gaussian_kde(d)(grid)
                ax.fill_between(grid, y, alpha=0.3, color=col)
                ax.plot(grid, y, color=col, label=f"{name}: MAE {d.mean():.3f} mm, max {d.max():.3f} mm")
            except np.linalg.LinAlgError:
                ax.axvline(d.mean(), color=col, label=f"{name}: {d.mean():.3f} mm")
        else:
            ax.axvline(d.mean(), color=col, label=f"{name}: {d.mean():.3f} mm")
    ax.set_xlabel("distance to target (mm)")
    ax.set_ylabel("density (1/mm)")
    ax.set_xlim(0, grid[-1])
    ax.legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


def _curves_fig(path, design, frames, TF):
    from matplotlib.figure import Figure

    posed = np.asarray(design.target.posed, float)
    fig = Figure(figsize=(11, 4.6))
    ax, ax2 = fig.subplots(1, 2, gridspec_kw=dict(width_ratios=(1, 1.3)))
    # target outline: boundary edges of its triangulation (edges used by one triangle)
    E = np.sort(np.concatenate([TF[:, [0, 1]], TF[:, [1, 2]], TF[:, [2, 0]]]), axis=1)
    uniq, cnt = np.unique(E, axis=0, return_counts=True)
    for a, b in uniq[cnt == 1]:
        ax.plot(posed[[a, b], 0] * 1e3, posed[[a, b], 2] * 1e3, color="0.4", lw=1)
    for i, fr in enumerate(frames):
        P = fr["points"]
        ax.plot(P[:, 0] * 1e3, P[:, 2] * 1e3, "-", lw=2, label=f"curve {i}")
        ax.plot(P[0, 0] * 1e3, P[0, 2] * 1e3, "o", color="k", ms=3)
        ax2.plot(fr["uv"][:, 0] * 1e3, fr["uv"][:, 1] * 1e3, "-", lw=1.5, label=f"board {i}")
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("z (mm)")
    ax.set_title("top view: curves (dot: start) and posed target", fontsize=9)
    ax.legend(fontsize=7)
    ax2.set_xlabel("u along the board (mm)")
    ax2.set_ylabel("centerline height y (mm)")
    ax2.set_title(f"side elevation (h0 = {design.h0 * 1e3:.1f} mm)", fontsize=9)
    ax2.legend(fontsize=7)
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


# ----------------------------------------------------------------------------- membranes

def membrane_point_data(design) -> dict:
    """The point data of ``membrane.vtu``: ``height``, ``distance_to_target`` (m, to the posed target)
    and, for a verified design, the verification's ``pinned`` and ``contact_curve``."""
    x = np.asarray(design.membrane, dtype=np.float64)
    posed = np.asarray(design.target.posed, dtype=np.float64)
    data = {"height": x[:, 1], "distance_to_target": distances(posed, target_faces(posed), x)}
    ver = design.verification
    if ver is not None:
        data["pinned"] = np.asarray(ver.pinned, dtype=bool)
        data["contact_curve"] = np.asarray(ver.contact_curve).astype(np.int32)
    return data


def verification_pose(design) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) of the panel on the verified membrane: the verification's re-fitted pose where there is
    one (the pose of metrics.json's ``verification``), else the design's (machine = R y + t)."""
    vpose = getattr(design, "verification_pose", None) if design.verification is not None else None
    R, t = (design.R, design.t) if vpose is None else vpose
    return np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64)


def verification_point_data(design) -> dict | None:
    """The point data of ``verification.vtu`` (None for an unverified design): ``height``,
    ``distance_to_target`` (m, to the target at :func:`verification_pose`), ``pinned``,
    ``contact_curve`` and ``offset_from_optimized`` ((n, 3), m)."""
    ver = design.verification
    if ver is None:
        return None
    xv = np.asarray(ver.x, dtype=np.float64)
    vposed = _verified_target(design)
    return {"height": xv[:, 1], "distance_to_target": distances(vposed, target_faces(vposed), xv),
            "pinned": np.asarray(ver.pinned, dtype=bool), "contact_curve": np.asarray(ver.contact_curve).astype(np.int32),
            "offset_from_optimized": xv - np.asarray(design.membrane, dtype=np.float64)}


def _verified_target(design) -> np.ndarray:
    vpose = getattr(design, "verification_pose", None)
    return np.asarray(design.target.posed, dtype=np.float64) if vpose is None else _posed(design.target.points, *vpose)


class ShownMembrane(NamedTuple):
    """The membrane a design's results show and the target it is measured against.

    ``x`` (n, 3) m; ``point_data`` as :func:`verification_point_data` or :func:`membrane_point_data`;
    ``state`` "verified" / "optimized"; ``pose`` (R, t) of the target; ``target`` the (k, 3) posed
    target points, m, machine frame.
    """

    x: np.ndarray
    point_data: dict
    state: str
    pose: tuple
    target: np.ndarray


def shown_membrane(design) -> ShownMembrane:
    """The verified membrane (re-simulated from scratch with the extracted boards) with the target at
    :func:`verification_pose`, or, for an unverified design, the optimised one with the target at the
    design's pose."""
    if design.verification is not None:
        return ShownMembrane(np.asarray(design.verification.x, dtype=np.float64), verification_point_data(design),
                             "verified", verification_pose(design), _verified_target(design))
    pose = (np.asarray(design.R, dtype=np.float64), np.asarray(design.t, dtype=np.float64))
    return ShownMembrane(np.asarray(design.membrane, dtype=np.float64), membrane_point_data(design), "optimized",
                         pose, np.asarray(design.target.posed, dtype=np.float64))


# ----------------------------------------------------------------------------- entry point

def write_design(design, out_dir, *, figures: bool = True) -> dict[str, Path]:
    """Write the machine outputs (and figures) of ``design`` into ``out_dir``.

    See the module docstring for the files and their contents. Every file is
    written atomically; an error propagates and leaves the files written so
    far, never a partial one.

    Returns:
        name -> path of every file written (names as the file names without folder).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    F = np.asarray(design.scene.mesh.F).astype(np.int32)  # PLY stores 32-bit indices
    x = np.asarray(design.membrane, dtype=np.float64)
    posed = np.asarray(design.target.posed, dtype=np.float64)
    TF = target_faces(posed)
    ver = design.verification
    written: dict[str, Path] = {}

    def put(name, path):
        written[name] = Path(path)

    put("metrics.json", write_json(out / "metrics.json", _metrics_json(design)))

    # membranes and target
    data = membrane_point_data(design)
    for ext in ("vtu", "ply"):
        put(f"membrane.{ext}", write_membrane(out / f"membrane.{ext}", x, F, data))
    if ver is not None:
        put("verification.vtu", write_membrane(out / "verification.vtu", np.asarray(ver.x, dtype=np.float64), F,
                                               verification_point_data(design)))
    tdata = {"distance_to_membrane": distances(x, F, posed),
             "panel_xyz": np.asarray(design.target.points, dtype=np.float64)}
    for ext in ("vtu", "ply"):
        put(f"target.{ext}", write_membrane(out / f"target.{ext}", posed, TF, tdata))

    # curves and boards
    curves = [np.asarray(c, dtype=np.float64).reshape(-1, 3) for c in design.curves]
    frames = board_frames(curves)
    put("curves.csv", _write_csv(out / "curves.csv", curves))
    put("curves.dxf", _write_dxf(out / "curves.dxf", frames, design.scene))
    put("machine.json", write_json(out / "machine.json", _machine_json(design, frames, F)))
    if importlib.util.find_spec("rhino3dm") is not None:  # optional: the design as one Rhino file
        from .rhino import write_3dm
        put("design.3dm", write_3dm(design, out / "design.3dm"))

    if figures:
        rows, N = _fig11_data(design, F)
        try:
            p = _fig11_pyvista(out / "fig11_row.png", rows, N, TF)
        except Exception as exc:  # noqa: BLE001 - any rendering failure falls back to matplotlib
            note = f"pyvista failed: {type(exc).__name__}: {exc}"
            warnings.warn(f"fig11_row.png: {note}; drew a matplotlib tri-plot instead", RuntimeWarning, stacklevel=2)
            p = _fig11_matplotlib(out / "fig11_row.png", rows, N, TF, note)
        put("fig11_row.png", p)
        put("objective.png", _objective_fig(out / "objective.png", design))
        put("distances_kde.png", _kde_fig(out / "distances_kde.png", design, F))
        put("curves.png", _curves_fig(out / "curves.png", design, frames, TF))
    return written
