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

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..geometry.polyline import segment_feet

__all__ = ["segment_distances", "Projection", "project_to_pipes", "first_touch"]


@jax.jit
def _closest_on_segments(X, A, B):
    """X (n, 3), segments A, B (S, 3) -> distance (n,), closest point (n, 3), segment (n,).

    The two nearest segments of each point are picked on squared distances expanded into
    matrix products ((n, S) arrays, no (n, S, 3) feet), then their feet and distances are
    computed exactly (:func:`~flexmold_jax.geometry.polyline.segment_feet`)."""
    AB = B - A
    L2 = jnp.sum(AB * AB, axis=1)
    dot = X @ AB.T - jnp.sum(A * AB, axis=1)[None]  # (X - A) . AB
    t = jnp.clip(dot / L2, 0.0, 1.0)
    XA2 = jnp.sum(X * X, axis=1)[:, None] - 2.0 * X @ A.T + jnp.sum(A * A, axis=1)[None]
    d2 = XA2 - 2.0 * t * dot + t * t * L2[None]  # |X - foot|^2, to round-off of |X|^2
    s = jnp.argmin(d2, axis=1)
    s2 = jnp.argmin(jnp.where(jnp.arange(d2.shape[1])[None] == s[:, None], jnp.inf, d2), axis=1)

    def foot(k):  # the exact foot and squared distance on segment k (n,) of each point
        _, C, dd = jax.vmap(lambda x, a, b: segment_feet(x[None], a[None], b[None], jnp))(X, A[k], B[k])
        return C[:, 0, 0], dd[:, 0, 0]

    (c, d2a), (c2, d2b) = foot(s), foot(s2)
    # of the two, the exactly nearer one (ties to the lower index, as an exact argmin): boards that
    # meet at a corner have the same foot there, and the expansion's round-off must not pick one
    swap = (d2b < d2a) | ((d2b == d2a) & (s2 < s))
    s, s2 = jnp.where(swap, s2, s), jnp.where(swap, s, s2)
    c, c2 = jnp.where(swap[:, None], c2, c), jnp.where(swap[:, None], c, c2)
    d2a, d2b = jnp.where(swap, d2b, d2a), jnp.where(swap, d2a, d2b)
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
    chunk = 1024
    for i in range(0, idx.size, chunk):
        part = idx[i:i + chunk]
        size = 1 << max(int(np.ceil(np.log2(part.size))), 6)
        Xp = np.zeros((size, 3))
        Xp[:part.size] = X[part]
        out = _closest_on_segments(jnp.asarray(Xp), A, B)
        d[part], c[part], s[part] = (np.asarray(o)[:part.size] for o in out)
    return d, c, s


@partial(jax.jit, static_argnames="iterations")
def _bisect_touch(X_from, X_to, A, B, R, iterations):
    """The bisection of :func:`first_touch` in one program: (k,) path parameter just inside a pipe."""
    def body(_, lohi):
        lo, hi = lohi
        mid = 0.5 * (lo + hi)
        d, _, s = _closest_on_segments(X_from + mid[:, None] * (X_to - X_from), A, B)
        inside = d < R[s]
        return jnp.where(inside, lo, mid), jnp.where(inside, mid, hi)
    n = X_from.shape[0]
    return jax.lax.fori_loop(0, iterations, body, (jnp.zeros(n), jnp.ones(n)))[1]


def first_touch(X_from, X_to, segments, seg_radius, iterations: int = 40):
    """Where each path X_from -> X_to (k, 3) first reaches a pipe.

    Paths start outside (d >= R) and end inside; the crossing parameter is found
    by bisection on the exact distance (to ~1e-12 of the path length; all paths at
    once, in one program), and the crossing point is put on the pipe surface along
    its closest-point direction.
    Returns ((k, 3) points at distance R, m; (k,) segment id of each).
    """
    X_from, X_to = (np.asarray(a, dtype=np.float64).reshape(-1, 3) for a in (X_from, X_to))
    k = X_from.shape[0]
    size = 1 << max(int(np.ceil(np.log2(max(k, 1)))), 4)  # padded: a few compiled shapes only
    pad = lambda X: np.concatenate([X, np.repeat(X[-1:], size - k, axis=0)])  # noqa: E731
    hi = np.asarray(_bisect_touch(jnp.asarray(pad(X_from)), jnp.asarray(pad(X_to)), jnp.asarray(segments[:, 0]),
                                  jnp.asarray(segments[:, 1]), jnp.asarray(seg_radius), iterations))[:k]
    P = X_from + hi[:, None] * (X_to - X_from)
    reach = float(seg_radius.max()) + float(np.max(np.linalg.norm(X_to - X_from, axis=1), initial=0.0))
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
    if m < 2:
        return out
    R = float(seg_radius.max())
    ends, _, _ = segment_distances(np.concatenate([X_from[k], X_to[k]]), segments, within=R + float(move[k].max()))
    # a sample at f along the path lies within f |move| of its start and (1 - f) |move| of its end: only
    # those that can be inside a pipe by that bound are measured (the others cannot reach it)
    f = np.arange(1, m) / m
    lower = np.maximum(ends[:k.size][None] - f[:, None] * move[k][None],
                       ends[k.size:][None] - (1 - f)[:, None] * move[k][None])  # (m - 1, k)
    j, i = np.nonzero(lower < R)
    if j.size:
        d, _, s = segment_distances(X_from[k[i]] + f[j, None] * (X_to[k[i]] - X_from[k[i]]), segments, within=R)
        np.maximum.at(out, k[i], seg_radius[s] - d)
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


def project_to_pipes(X, free, segments, seg_radius, tolerance: float = 0.0, edges=None, X_prev=None,
                     edge_depth: float = 0.0) -> Projection:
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
        edge_depth: with ``edges``, a sample counts only where it is deeper than this inside
            a pipe, m; its depth is reported less this. A chord between two vertices on a pipe
            dips in by its length squared over 8R: a threshold above that leaves the fine
            strips along the boards to the vertex test and catches coarse edges.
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
        near = (np.minimum(d[edges[:, 0]], d[edges[:, 1]]) < seg_radius.max() + tolerance + length) \
            & (free[edges[:, 0]] | free[edges[:, 1]])
        edges, length = edges[near], length[near]
        a, b = edges[:, 0], edges[:, 1]
        first, second = np.where(d[a] <= d[b], a, b), np.where(d[a] <= d[b], b, a)
        pick = np.where(free[first], first, second)  # the free endpoint nearer the pipe
        # the sample at t lies within t |e| of a and (1 - t) |e| of b: only those that can be inside a
        # pipe by that bound are measured (all three samples of every near edge, in one query)
        t = np.array([0.25, 0.5, 0.75])
        lower = np.maximum(d[a][None] - t[:, None] * length[None], d[b][None] - (1 - t)[:, None] * length[None])
        j, i = np.nonzero(lower < seg_radius.max() + tolerance - edge_depth)
        de, _, se = segment_distances((1 - t[j, None]) * X[a[i]] + t[j, None] * X[b[i]], segments, within=reach)
        inside = de < seg_radius[se] + tolerance - edge_depth
        hit[pick[i][inside]] = True
        np.maximum.at(depth, pick[i][inside], (seg_radius[se] - de - edge_depth)[inside])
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
