"""Closest points of points on line segments and polylines.

:func:`segment_feet` is the one implementation of the point-segment projection. It is written
for an array module ``xp``: ``numpy`` for host-side callers (:func:`closest_on_segments`,
:func:`closest_on_polyline`), ``jax.numpy`` inside jitted or differentiated code (the contact
queries and their derivatives), so both compute the same expression.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["segment_feet", "closest_on_segments", "PolylinePoint", "closest_on_polyline"]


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
