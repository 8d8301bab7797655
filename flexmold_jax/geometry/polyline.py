"""Closest points of points on line segments and polylines.

:func:`segment_feet` is the one implementation of the point-segment projection. It is written
for an array module ``xp``: ``numpy`` for host-side callers (:func:`closest_on_segments`,
:func:`closest_on_polyline`), ``jax.numpy`` inside jitted or differentiated code (the contact
queries and their derivatives), so both compute the same expression.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["segment_feet", "closest_on_segments", "PolylinePoint", "closest_on_polyline", "plan_crossings", "trim_at_crossings"]


def segment_feet(X, A, B, xp=np):
    """Every point's closest point on every segment.

    Args:
        X: (k, d) points; A, B: (S, d) segment ends (lengths > 0), m.
        xp: the array module (``numpy`` or ``jax.numpy``).

    Returns:
        (t (k, S) the foot's parameter along A -> B, clipped to [0, 1];
        feet (k, S, d) m; squared distances (k, S) m^2).
    """
    AB = B - A
    t = xp.clip(xp.einsum("ksd,sd->ks", X[:, None] - A[None], AB) / xp.sum(AB * AB, axis=1), 0.0, 1.0)
    C = A[None] + t[..., None] * AB[None]
    return t, C, xp.sum((X[:, None] - C) ** 2, axis=2)


def closest_on_segments(X, A, B):
    """Nearest of the segments A-B (S, d) to each point X (k, d), numpy.

    Returns (distance (k,) m, segment (k,) int, foot (k, d) m, t (k,) the foot's parameter
    along its segment in [0, 1]); ties go to the lowest segment index.
    """
    X, A, B = (np.asarray(a, dtype=np.float64) for a in (X, A, B))
    t, C, d2 = segment_feet(X, A, B)
    seg = np.argmin(d2, axis=1)
    rows = np.arange(X.shape[0])
    return np.sqrt(d2[rows, seg]), seg, C[rows, seg], t[rows, seg]


class PolylinePoint(NamedTuple):
    """Closest points on a polyline (all per query point).

    Attributes:
        distance: (k,) m.
        segment: (k,) int, segment i joins nodes i and i + 1.
        foot: (k, d) closest points, m.
        t: (k,) parameter of the foot along its segment, [0, 1].
        arc: (k,) arc length of the foot from the first node, m.
    """

    distance: np.ndarray
    segment: np.ndarray
    foot: np.ndarray
    t: np.ndarray
    arc: np.ndarray


def closest_on_polyline(polyline, points) -> PolylinePoint:
    """Closest points on ``polyline`` (m, d) to ``points`` (k, d) (or one point (d,)), numpy, m."""
    P = np.asarray(polyline, dtype=np.float64)
    X = np.atleast_2d(np.asarray(points, dtype=np.float64))
    d, seg, foot, t = closest_on_segments(X, P[:-1], P[1:])
    L = np.linalg.norm(np.diff(P, axis=0), axis=1)
    s0 = np.concatenate([[0.0], np.cumsum(L)])
    return PolylinePoint(d, seg, foot, t, s0[seg] + t * L[seg])


def plan_crossings(A, B, tol: float = 1e-6) -> list:
    """The crossings of the x-z projections of polylines A (a, 3) and B (b, 3) that are not within
    ``tol`` (m) of an end of either (touching at an end is not crossing), as (segment of A, its
    parameter t, segment of B, its parameter u), in the order of A's segments."""
    a, b = A[:, [0, 2]], B[:, [0, 2]]
    p, r = a[:-1, None], (a[1:] - a[:-1])[:, None]
    q, s = b[None, :-1], (b[1:] - b[:-1])[None]
    den = r[..., 0] * s[..., 1] - r[..., 1] * s[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((q - p)[..., 0] * s[..., 1] - (q - p)[..., 1] * s[..., 0]) / den
        u = ((q - p)[..., 0] * r[..., 1] - (q - p)[..., 1] * r[..., 0]) / den
    meet = (np.abs(den) > 1e-14) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    ends = np.stack([a[0], a[-1], b[0], b[-1]])
    out = []
    for i, j in np.argwhere(meet):
        X = a[i] + t[i, j] * (a[i + 1] - a[i])
        if np.min(np.linalg.norm(ends - X, axis=1)) > tol:
            out.append((int(i), float(t[i, j]), int(j), float(u[i, j])))
    return out


def _arc_share(P, seg: int, t: float) -> float:
    """Where parameter t of segment ``seg`` lies along polyline P (m, 3), as a share of its arc length."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
    return float((arc[seg] + t * (arc[seg + 1] - arc[seg])) / arc[-1])


def _near_end(P, seg: int, t: float, reach: float) -> bool:
    """Whether parameter t of segment ``seg`` lies within ``reach`` (a share of the arc length) of an end of P."""
    share = _arc_share(P, seg, t)
    return min(share, 1.0 - share) <= reach


def _cut(P, seg: int, t: float):
    """Polyline P (m, 3) cut at parameter t of segment ``seg``, keeping the longer side by arc length."""
    X = P[seg] + t * (P[seg + 1] - P[seg])
    if _arc_share(P, seg, t) < 0.5:  # the crossing is near the start: drop what lies before it
        rest = P[seg + 1:]
        return np.vstack([X, rest[np.linalg.norm(rest - X, axis=1) > 1e-9]])
    rest = P[:seg + 1]
    return np.vstack([rest[np.linalg.norm(rest - X, axis=1) > 1e-9], X])


def trim_at_crossings(curves, tol: float = 1e-6, reach: float = 0.25) -> list:
    """Support centerlines ((m_i, 3) each, m) with the plan crossings of boards at a shared corner
    resolved by the machine's rule for boards that meet there: both are cut where their x-z
    projections cross, and the ends beyond the crossing (the shorter sides) are removed, so that the
    two boards meet end to end, each at its own height. A crossing counts as a corner's when it lies
    within ``reach`` (a share of the arc length) of an end of both boards; others (boards crossing
    mid-span) are left for the scene to refuse. Boards that only touch at an end (within ``tol``,
    m) are left as they are; curves without crossings are returned unchanged."""
    out = [np.asarray(c, dtype=float) for c in curves]
    for a in range(len(out)):
        for b in range(a + 1, len(out)):
            for _ in range(4):  # each cut removes the crossing it was made at; a few suffice
                hits = [h for h in plan_crossings(out[a], out[b], tol)
                        if _near_end(out[a], h[0], h[1], reach) and _near_end(out[b], h[2], h[3], reach)]
                if not hits:
                    break
                i, t, j, u = hits[0]
                out[a], out[b] = _cut(out[a], i, t), _cut(out[b], j, u)
    return out
