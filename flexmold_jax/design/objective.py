"""The proximity objective D between target panel and membrane (paper Eq. 1, 8, 13).

Discretised as in Eq. 13: for target points ``y_i`` (with weights ``w_i``, e.g.
their areas) under the pose ``(R, t)``,

    D = sum_i w_i ((R y_i + t - x_i) . n_i)^2          (point to plane)
    D = sum_i w_i |R y_i + t - x_i|^2                   (point to point, Eq. 8)

where ``x_i`` is the closest point of the membrane to ``R y_i + t``, written in
barycentric coordinates of a membrane face, and ``n_i`` the unit normal of that
face. The correspondences (face id and barycentric coordinates) are found by
:func:`closest_points` outside the derivative and held fixed inside it; ``D`` is
then differentiable with respect to membrane positions (the closest point
moves with its face, the normal turns with it), the pose and the target points.
"""
from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree

__all__ = ["Correspondence", "MembraneIndex", "closest_points", "plane_distances", "point_to_plane", "point_to_point",
           "closest_point_on_triangles"]


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Correspondence:
    """Fixed closest-point correspondences: ``face`` (k,) int, ``bary`` (k, 3)."""

    face: jax.Array
    bary: jax.Array


def closest_point_on_triangles(P, A, B, C):
    """Closest points to (k, 3) points P on triangles (A, B, C) (each (k, 3)): barycentrics (k, 3).

    Ericson, Real-Time Collision Detection, 5.1.5 (vectorised numpy).
    """
    ab, ac, ap = B - A, C - A, P - A
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp, cp = P - B, P - C
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v, w = vb / denom, vc / denom  # interior
        bary = np.stack([1 - v - w, v, w], 1)
        cases = [  # (condition, barycentrics), applied in reverse priority order below
            ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), lambda: _edge(1, 2, (d4 - d3) / ((d4 - d3) + (d5 - d6)))),
            ((vb <= 0) & (d2 >= 0) & (d6 <= 0), lambda: _edge(0, 2, d2 / (d2 - d6))),
            ((d6 >= 0) & (d5 <= d6), lambda: _vertex(2)),
            ((vc <= 0) & (d1 >= 0) & (d3 <= 0), lambda: _edge(0, 1, d1 / (d1 - d3))),
            ((d3 >= 0) & (d4 <= d3), lambda: _vertex(1)),
            ((d1 <= 0) & (d2 <= 0), lambda: _vertex(0)),
        ]
        for cond, make in cases:
            if cond.any():
                bary = np.where(cond[:, None], make(), bary)
    return np.nan_to_num(bary, nan=1 / 3)


def _vertex(i):
    b = np.zeros(3)
    b[i] = 1.0
    return b


def _edge(i, j, s):
    b = np.zeros((np.size(s), 3))
    b[:, i], b[:, j] = 1 - s, s
    return b


class MembraneIndex:
    """Closest-point queries on one membrane state (x (n, 3), F (m, 3)): the k-d tree of its face
    centroids, built once and queried as often as needed (ICP queries the same membrane under
    every pose it tries). Read-only after construction."""

    def __init__(self, x, F):
        self.x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
        self.F = np.asarray(F)
        self.tree = cKDTree(self.x[self.F].mean(axis=1))

    def closest(self, points, candidates: int = 12) -> Correspondence:
        """Closest points on the membrane to (k, 3) points.

        Candidate faces are the ``candidates`` faces with nearest centroids; the exact
        point-triangle projection picks the best of them.
        """
        x, F, P = self.x, self.F, np.asarray(points, dtype=np.float64)
        if P.ndim != 2 or P.shape[1] != 3 or not np.all(np.isfinite(P)):
            raise ValueError(f"points must be finite with shape (k, 3), found {P.shape}")
        k = min(candidates, F.shape[0])
        _, cand = self.tree.query(P, k=k)
        cand = cand.reshape(P.shape[0], k)
        best_d, best_f, best_b = np.full(P.shape[0], np.inf), np.zeros(P.shape[0], np.int64), np.zeros((P.shape[0], 3))
        for c in range(k):
            f = cand[:, c]
            tri = x[F[f]]
            b = closest_point_on_triangles(P, tri[:, 0], tri[:, 1], tri[:, 2])
            d = np.linalg.norm(np.einsum("ij,ijk->ik", b, tri) - P, axis=1)
            better = d < best_d
            best_d[better], best_f[better], best_b[better] = d[better], f[better], b[better]
        return Correspondence(jnp.asarray(best_f), jnp.asarray(best_b))


def closest_points(x, F, points, candidates: int = 12) -> Correspondence:
    """Closest points on the triangle mesh (x (n, 3), F (m, 3)) to (k, 3) points
    (:meth:`MembraneIndex.closest` of a new index; build a :class:`MembraneIndex` to query one
    membrane several times)."""
    return MembraneIndex(x, F).closest(points, candidates)


def _closest_and_normal(x, F, corr: Correspondence):
    tri = jnp.reshape(x, (-1, 3))[jnp.asarray(F)[corr.face]]  # (k, 3, 3)
    xc = jnp.einsum("ij,ijk->ik", corr.bary, tri)
    n = jnp.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return xc, n / jnp.linalg.norm(n, axis=1, keepdims=True)


def _posed(points, R, t):
    return points @ jnp.asarray(R).T + jnp.asarray(t)


def plane_distances(x, F, corr: Correspondence, points, R=None, t=None):
    """Signed distances (k,) m of the posed target points to the planes of their corresponding
    membrane faces, ``(R y_i + t - x_i) . n_i`` (arguments as :func:`point_to_plane`)."""
    R = jnp.eye(3) if R is None else R
    t = jnp.zeros(3) if t is None else t
    xc, n = _closest_and_normal(x, F, corr)
    return jnp.sum((_posed(points, R, t) - xc) * n, axis=1)


def point_to_plane(x, F, corr: Correspondence, points, R=None, t=None, weights=None):
    """Point-to-plane D (Eq. 13), m^2 (times the weights' unit): sum_i w_i r_i^2 of
    :func:`plane_distances` r.

    Args:
        x: (n, 3) or (3n,) membrane positions, m.
        F: (m, 3) membrane faces.
        corr: fixed :class:`Correspondence` of the posed points.
        points: (k, 3) target points y_i, m.
        R, t: pose, (3, 3) rotation and (3,) translation, m (default identity).
        weights: (k,) w_i (default 1).
    """
    r = plane_distances(x, F, corr, points, R, t)
    w = jnp.ones(r.shape[0]) if weights is None else weights
    return jnp.sum(w * r**2)


def point_to_point(x, F, corr: Correspondence, points, R=None, t=None, weights=None):
    """Point-to-point D (Eq. 8), arguments as :func:`point_to_plane`."""
    R = jnp.eye(3) if R is None else R
    t = jnp.zeros(3) if t is None else t
    xc, _ = _closest_and_normal(x, F, corr)
    w = jnp.ones(xc.shape[0]) if weights is None else weights
    return jnp.sum(w * jnp.sum((_posed(points, R, t) - xc) ** 2, axis=1))
