"""Step-and-project no-slip contact with pipe surfaces (paper Eq. 3, 12; Sec. 5.3.2).

The membrane may not come closer than R = r + h/2 to a support centerline.
After each load step, every free vertex with distance d < R (+ tolerance) is
put on the pipe surface and becomes pinned (Dirichlet: it sticks, no slip) from
then on: where its path over the load step first touched the pipe
(``contact.projection = "path"``, the default), or at its radial projection
(``"radial"``, the paper's literal step-and-project). Distances are exact
point-segment distances to the centerline polylines, vectorised in JAX
(:func:`~flexmold_jax.geometry.polyline.segment_feet`).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..geometry.polyline import segment_feet

__all__ = ["segment_distances", "Projection", "project_to_pipes", "first_touch"]


@jax.jit
def _closest_on_segments(X, A, B):
    """X (n, 3), segments A, B (S, 3) -> distance (n,), closest point (n, 3), segment (n,)."""
    _, C, d2 = segment_feet(X, A, B, jnp)  # (n, S, 3), (n, S)
    s = jnp.argmin(d2, axis=1)
    s2 = jnp.argmin(jnp.where(jnp.arange(d2.shape[1])[None] == s[:, None], jnp.inf, d2), axis=1)
    c = jnp.take_along_axis(C, s[:, None, None], axis=1)[:, 0]
    c2 = jnp.take_along_axis(C, s2[:, None, None], axis=1)[:, 0]
    d2a = jnp.take_along_axis(d2, s[:, None], axis=1)[:, 0]
    d2b = jnp.take_along_axis(d2, s2[:, None], axis=1)[:, 0]
    # a point above a kink is equidistant from both segments: take the mean
    # foot point, so mirror-symmetric inputs give mirror-symmetric projections.
    # Only for nearby feet (a kink): the mean of the feet on two boards across the
    # panel is a point in the middle, near the membrane, which is no foot at all
    gap2 = jnp.sum((c - c2) ** 2, axis=1)
    tie = (d2b - d2a <= 1e-9 * d2a) & (gap2 > 0) & (gap2 < d2a)
    c = jnp.where(tie[:, None], 0.5 * (c + c2), c)
    return jnp.sqrt(jnp.sum((X - c) ** 2, axis=1)), c, s


def segment_distances(X, segments, within: float | None = None):
    """Distances of points X (n, 3) to segments (S, 2, 3): (d (n,), closest (n, 3), segment id (n,)).

    With ``within`` (m), only points whose distance to the segments' bounding box
    is below it are measured exactly; the others get d = inf (closest point and
    segment id 0). Queries are padded to power-of-two sizes, so the jitted kernel
    compiles for a handful of shapes only.
    """
    X = np.asarray(X, dtype=np.float64).reshape(-1, 3)
    n = X.shape[0]
    d, c, s = np.full(n, np.inf), np.zeros((n, 3)), np.zeros(n, dtype=np.int64)
    idx = np.arange(n)
    if within is not None:
        lo, hi = segments.reshape(-1, 3).min(0) - within, segments.reshape(-1, 3).max(0) + within
        idx = np.nonzero(np.all((X >= lo) & (X <= hi), axis=1))[0]
    if idx.size == 0:
        return d, c, s
    A, B = jnp.asarray(segments[:, 0]), jnp.asarray(segments[:, 1])
    chunk = 2048
    for i in range(0, idx.size, chunk):
        part = idx[i:i + chunk]
        size = 1 << max(int(np.ceil(np.log2(part.size))), 6)
        Xp = np.zeros((size, 3))
        Xp[:part.size] = X[part]
        out = _closest_on_segments(jnp.asarray(Xp), A, B)
        d[part], c[part], s[part] = (np.asarray(o)[:part.size] for o in out)
    return d, c, s


def first_touch(X_from, X_to, segments, seg_radius, iterations: int = 40):
    """Where each path X_from -> X_to (k, 3) first reaches a pipe.

    Paths start outside (d >= R) and end inside; the crossing parameter is found
    by bisection on the exact distance (to ~1e-12 of the path length), and the
    crossing point is put on the pipe surface along its closest-point direction.
    Returns ((k, 3) points at distance R, m; (k,) segment id of each).
    """
    lo, hi = np.zeros(len(X_from)), np.ones(len(X_from))
    reach = float(seg_radius.max()) + float(np.max(np.linalg.norm(X_to - X_from, axis=1), initial=0.0))
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        d, _, s = segment_distances(X_from + mid[:, None] * (X_to - X_from), segments, within=reach)
        inside = d < seg_radius[s]
        hi, lo = np.where(inside, mid, hi), np.where(inside, lo, mid)
    P = X_from + hi[:, None] * (X_to - X_from)
    d, c, s = segment_distances(P, segments, within=reach)
    return c + seg_radius[s][:, None] * (P - c) / np.maximum(d, 1e-300)[:, None], s


def path_depth(X_from, X_to, free, segments, seg_radius, spacing: float):
    """How deep the straight path X_from -> X_to (n, 3) of each free vertex went into a pipe.

    The paths are sampled every ``spacing`` m or closer, their end points excluded (those are
    :func:`project_to_pipes`'s test). A path that enters a pipe and leaves it again within one
    load step is a membrane passing through a board, which a test of the end points cannot see.
    Returns (n,) the largest R - d over the samples, m (-inf where nothing was sampled).
    """
    X_from, X_to = (np.asarray(a, dtype=np.float64).reshape(-1, 3) for a in (X_from, X_to))
    out = np.full(X_to.shape[0], -np.inf)
    move = np.linalg.norm(X_to - X_from, axis=1)
    k = np.nonzero(np.asarray(free) & (move > spacing))[0]
    if k.size == 0:
        return out
    m = int(np.ceil(move[k].max() / spacing))
    for j in range(1, m):
        d, _, s = segment_distances(X_from[k] + (j / m) * (X_to[k] - X_from[k]), segments,
                                    within=float(seg_radius.max()))
        out[k] = np.maximum(out[k], seg_radius[s] - d)
    return out


class Projection(NamedTuple):
    """What :func:`project_to_pipes` finds (all (n,) per vertex).

    Attributes:
        hit: bool, free vertices in contact.
        projected: (n, 3) where the hits stick (the other rows: the input positions), m.
        segment: int, the segment each hit sticks to (nearest segment elsewhere).
        depth: R - d, m (<= 0: no penetration; -inf for vertices that are not free).
        touched: bool, hits stuck at their path's first touch (with ``X_prev``), not radially.
    """

    hit: np.ndarray
    projected: np.ndarray
    segment: np.ndarray
    depth: np.ndarray
    touched: np.ndarray


def project_to_pipes(X, free, segments, seg_radius, tolerance: float = 0.0, edges=None, X_prev=None) -> Projection:
    """Find penetrating free vertices and their projections onto the pipe surfaces.

    Args:
        X: (n, 3) positions, m.
        free: (n,) bool, vertices that may come into contact.
        segments: (S, 2, 3) centerline segments; seg_radius: (S,) contact radius R per segment, m.
        tolerance: contact when d < R + tolerance, m.
        edges: optional (E, 2) mesh edges for the *edge* contact test: an edge
            whose interior passes inside a pipe (sampled at 1/4, 1/2, 3/4) makes
            its free endpoint nearer the pipe a contact too. On meshes coarser
            than the pipe this closes the contact line that the vertex test misses.
        X_prev: optional (n, 3) positions at the start of the load step. A vertex
            that was outside its pipe there and is inside now sticks where its
            path first touched the pipe (:func:`first_touch`: no slip from the
            moment of contact), instead of at its radial projection, whose error
            grows with the penetration depth.

    Returns:
        a :class:`Projection`. A hit is projected onto the pipe of its nearest
        segment; near a kink of a polyline a neighbouring segment can then be nearer
        by a few 1e-8 m (the polyline's angle squared times R), far below the 1e-6 m
        tolerance.
    """
    reach = float(seg_radius.max()) + tolerance
    if edges is not None:  # an edge endpoint can be a full edge length away from the pipe
        reach += float(np.max(np.linalg.norm(X[edges[:, 0]] - X[edges[:, 1]], axis=1), initial=0.0))
    d, c, s = segment_distances(X, segments, within=reach)
    R = seg_radius[s]
    depth = R - d
    hit = free & (d < R + tolerance)
    if edges is not None:
        # a sample inside a pipe lies within half its edge of an endpoint, so only edges with
        # an endpoint nearer than R + tolerance + their length can hold one (most are far)
        length = np.linalg.norm(X[edges[:, 0]] - X[edges[:, 1]], axis=1)
        edges = edges[np.minimum(d[edges[:, 0]], d[edges[:, 1]]) < seg_radius.max() + tolerance + length]
        a, b = edges[:, 0], edges[:, 1]
        first, second = np.where(d[a] <= d[b], a, b), np.where(d[a] <= d[b], b, a)
        pick = np.where(free[first], first, second)  # the free endpoint nearer the pipe
        for t in (0.25, 0.5, 0.75):
            de, _, se = segment_distances((1 - t) * X[a] + t * X[b], segments, within=reach)
            inside = (de < seg_radius[se] + tolerance) & free[pick]
            hit[pick[inside]] = True
            np.maximum.at(depth, pick[inside], (seg_radius[se] - de)[inside])
    direction = (X - c) / np.maximum(d, 1e-300)[:, None]
    projected = np.where(hit[:, None], c + R[:, None] * direction, X)
    touched = np.zeros(hit.shape, bool)
    if X_prev is not None:
        X_prev = np.asarray(X_prev, dtype=np.float64).reshape(-1, 3)
        inside = np.nonzero(hit & (d < R))[0]
        d0, _, s0 = segment_distances(X_prev[inside], segments, within=reach)
        crossed = inside[d0 >= seg_radius[s0]]
        if crossed.size:
            projected[crossed], s[crossed] = first_touch(X_prev[crossed], X[crossed], segments, seg_radius)
            touched[crossed] = True
    return Projection(hit, projected, s, np.where(free, depth, -np.inf), touched)
