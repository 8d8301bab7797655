"""Support centerlines from pinned membrane vertices (paper Sec. 5.4.3).

Every contact vertex was pinned at distance R from its centerline, along the
pipe normal ``n_v`` (from the centerline's closest point to the vertex). After
the design loop has moved the design vertices, each one implies a centerline
point ``c_v = x_v - R n_v``. The extracted curve is the original centerline
plus a smooth displacement field ``delta(s)`` (s: arc length along the original
polyline) fitted to ``c_v - gamma(s_v)`` by penalised least squares on the
polyline's nodes (a discrete smoothing spline: piecewise-linear interpolation
plus ``smoothing`` times the squared second differences). Writing the curve as
a displacement keeps the ends of a board well defined where no vertex touches
it, and a design that did not move returns the original curve exactly.
"""
from __future__ import annotations

import numpy as np

from ..geometry.polyline import closest_on_polyline

__all__ = ["arc_parameter", "extract_curve", "pipe_normals"]


def arc_parameter(polyline, points) -> tuple[np.ndarray, np.ndarray]:
    """Arc length s (k,) of the closest points on ``polyline`` (m, 3) to ``points`` (k, 3), and the foot points (k, 3)."""
    hit = closest_on_polyline(polyline, points)
    return hit.arc, hit.foot


def pipe_normals(polyline, points) -> np.ndarray:
    """Unit vectors (k, 3) from the closest centerline points to ``points`` (k, 3)."""
    _, foot = arc_parameter(polyline, points)
    d = np.asarray(points, dtype=float) - foot
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def extract_curve(polyline, s, centers, smoothing: float = 1e-3) -> np.ndarray:
    """The original ``polyline`` (m, 3) moved by a smooth displacement fitted to ``centers``.

    Args:
        polyline: (m, 3) original centerline, m.
        s: (k,) arc length of each design vertex's foot point on it, m.
        centers: (k, 3) centerline points implied by the design vertices, m.
        smoothing: weight of the squared second differences of the nodal
            displacements, relative to the mean data weight (dimensionless).

    Returns:
        (m, 3) new centerline nodes (same node count and parameterisation).
    """
    P = np.asarray(polyline, dtype=float)
    s = np.asarray(s, dtype=float)
    C = np.asarray(centers, dtype=float).reshape(-1, 3)
    if C.shape[0] == 0:
        return P.copy()
    s_nodes = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
    m = P.shape[0]
    j = np.clip(np.searchsorted(s_nodes, s, side="right") - 1, 0, m - 2)
    w = (s - s_nodes[j]) / (s_nodes[j + 1] - s_nodes[j])
    A = np.zeros((s.size, m))
    A[np.arange(s.size), j] = 1 - w
    A[np.arange(s.size), j + 1] = w
    base = A @ P  # the original curve at the data parameters
    D2 = np.diff(np.eye(m), 2, axis=0)
    M = A.T @ A + smoothing * max(s.size / m, 1.0) * (D2.T @ D2) + 1e-12 * np.eye(m)
    delta = np.linalg.solve(M, A.T @ (C - base))
    return P + delta
