"""Accuracy metrics of a membrane against a posed target panel (paper Table 1).

For each posed target point ``y_i`` (machine frame, m) the error vector is
``e_i = x_i - y_i``, with ``x_i`` the closest point of the membrane mesh (the
closest-point projection of the panel onto the mold midsurface, as in the
paper's Fig. 11). From the caption of Table 1:

* total MAE = mean_i |e_i| (Euclidean), axis MAE = mean_i |e_i,axis|;
* MAX = max_i |e_i|, axis MAX = max_i |e_i,axis|;
* MAPE and RMAX divide MAE and MAX by the panel's bounding-box dimension along
  the axis for the per-axis values and by the box's spatial diagonal for the
  totals.

Axes: y is up here. The paper's figures and table use z as the vertical, so
the paper's "z-MAE" (the largest component in Table 1) corresponds to our
``"y"`` entry, and its x/y to our horizontal x/z. The bounding box defaults to
the axis-aligned box of the posed target points in machine coordinates; pass
``bbox`` (e.g. the box in the panel's own frame) to divide by other
dimensions.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from ..geometry.polyline import closest_on_segments
from .objective import closest_points

__all__ = ["error_vectors", "distances", "boundary_points_mask", "table1_metrics"]

_AXES = ("x", "y", "z")


def error_vectors(x, F, target_points) -> np.ndarray:
    """Error vectors e_i = (closest membrane point) - y_i, (k, 3) m.

    Args:
        x: (n, 3) membrane positions, m.
        F: (m, 3) membrane faces.
        target_points: (k, 3) posed target points y_i, m.
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    F = np.asarray(F)
    P = np.asarray(target_points, dtype=np.float64)
    corr = closest_points(x, F, P)  # validates P: finite, (k, 3)
    xc = np.einsum("ij,ijk->ik", np.asarray(corr.bary), x[F[np.asarray(corr.face)]])
    return xc - P


def distances(x, F, target_points) -> np.ndarray:
    """Distances |e_i| (k,) m of the posed target points to the membrane mesh."""
    return np.linalg.norm(error_vectors(x, F, target_points), axis=1)


def boundary_points_mask(target_points, band: float, target_boundary=None) -> np.ndarray:
    """(k,) bool: the target points within ``band`` m of the panel boundary.

    The boundary is the (b, 3) point sample ``target_boundary`` when given (3-D
    distance to its nearest sample, so sample it finer than ``band``); otherwise
    the boundary of the convex hull of the points' x-z projection (the
    horizontal plane; fine for convex panel outlines). If the projection has
    no 2-D hull (collinear points), every point counts as boundary.
    """
    P = np.asarray(target_points, dtype=np.float64)
    if target_boundary is not None:
        Bd = np.asarray(target_boundary, dtype=np.float64)
        if Bd.ndim != 2 or Bd.shape[1] != 3 or Bd.shape[0] == 0 or not np.all(np.isfinite(Bd)):
            raise ValueError(f"target_boundary must be finite with shape (b, 3), found {Bd.shape}")
        return cKDTree(Bd).query(P)[0] < band
    Q = P[:, [0, 2]]
    try:
        hull = ConvexHull(Q)
    except (QhullError, ValueError):
        return np.ones(P.shape[0], dtype=bool)
    edges = hull.simplices
    return closest_on_segments(Q, Q[edges[:, 0]], Q[edges[:, 1]])[0] < band


def _pct(value, divisor):
    return float(100.0 * value / divisor) if divisor > 0 else None


def table1_metrics(x, F, target_points, *, bbox=None, boundary_band: float = 0.01,
                   target_boundary=None) -> dict:
    """Table-1 metrics of the membrane (x (n, 3) m, F (m, 3)) against posed target points (k, 3) m.

    Args:
        bbox: (3,) bounding-box dimensions of the panel, m (default: the
            axis-aligned box of ``target_points``).
        boundary_band: width of the boundary band, m (:func:`boundary_points_mask`).
        target_boundary: optional (b, 3) samples of the posed panel boundary, m.

    Returns:
        A JSON-able dict, lengths in mm and ratios in %: ``mae_mm``, ``mape_pct``,
        ``max_mm``, ``rmax_pct``, ``rms_mm`` (root mean square of |e_i|), ``x``,
        ``y``, ``z`` (each ``mae_mm``, ``mape_pct``, ``max_mm``, ``rmax_pct`` of
        that component), ``boundary_mae_mm`` (mean |e_i| over the boundary band,
        None when it holds no point), ``n_boundary_points``, ``n_points``,
        ``bbox_mm`` (3 values), ``diagonal_mm``. A percentage over a zero
        dimension is None.
    """
    P = np.asarray(target_points, dtype=np.float64)
    e = error_vectors(x, F, P)
    if bbox is None:
        box = P.max(axis=0) - P.min(axis=0)
    else:
        box = np.asarray(bbox, dtype=np.float64)
        if box.shape != (3,) or not np.all(np.isfinite(box)) or np.any(box < 0):
            raise ValueError(f"bbox must be three finite non-negative lengths, found {bbox!r}")
    if not (np.isfinite(boundary_band) and boundary_band >= 0):
        raise ValueError(f"boundary_band must be finite and >= 0, found {boundary_band}")
    diag = float(np.linalg.norm(box))
    d = np.linalg.norm(e, axis=1)
    mm = 1e3
    out = {"mae_mm": float(d.mean() * mm), "mape_pct": _pct(d.mean(), diag),
           "max_mm": float(d.max() * mm), "rmax_pct": _pct(d.max(), diag),
           "rms_mm": float(np.sqrt(np.mean(d**2)) * mm)}
    for a, name in enumerate(_AXES):
        ea = np.abs(e[:, a])
        out[name] = {"mae_mm": float(ea.mean() * mm), "mape_pct": _pct(ea.mean(), box[a]),
                     "max_mm": float(ea.max() * mm), "rmax_pct": _pct(ea.max(), box[a])}
    band = boundary_points_mask(P, boundary_band, target_boundary)
    out["boundary_mae_mm"] = float(d[band].mean() * mm) if band.any() else None
    out["n_boundary_points"] = int(band.sum())
    out["n_points"] = int(P.shape[0])
    out["bbox_mm"] = [float(v * mm) for v in box]
    out["diagonal_mm"] = diag * mm
    return out
