"""Least-squares B-spline fitting, closest points, domain extension, triangulation.

Fitting solves, for the control points C (one column per coordinate),

    min_C  |A C - P|^2 + lam * E_fair(C),   lam = fairness * tr(A^T A) / tr(R),

where A holds basis products at the point parameters and E_fair = C^T R C is
the thin-plate energy  int (|S_uu|^2 + 2|S_uv|^2 + |S_vv|^2) du dv  over the
parameter domain (curves: int |C''|^2 du). ``fairness`` is thus dimensionless;
the same operator acts on x, y and z, so a rigid motion of the input (and of
the orientation hints) moves the fit rigidly. ``fairness = 0`` is plain least
squares (minimum-norm where points leave basis functions unconstrained).
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import ConvexHull, cKDTree

from .bspline import BSplineCurve, BSplineSurface, basis_matrices, clamped_knots, span_quadrature

__all__ = [
    "SurfaceFit",
    "CurveFit",
    "plane_parameters",
    "thin_plate_gram",
    "lsq_surface",
    "fit_surface",
    "fit_curve",
    "closest_points",
    "extend_surface",
    "triangulate",
]


class SurfaceFit(NamedTuple):
    """Result of `fit_surface`: surface, params (m, 2), RMS and max closest-point distance (m)."""

    surface: BSplineSurface
    params: np.ndarray
    rms: float
    max_error: float


class CurveFit(NamedTuple):
    """Result of `fit_curve`: curve, params (m,), RMS and max residual at params (m)."""

    curve: BSplineCurve
    params: np.ndarray
    rms: float
    max_error: float


def _points(points, dim=3, what="points") -> np.ndarray:
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != dim or len(p) == 0:
        raise ValueError(f"{what}: expected a non-empty array of shape (m, {dim}), found {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{what}: found non-finite coordinates")
    return p


def _gram(knots, degree, k):
    """int_0^1 B^(k)(u)^T B^(k)(u) du, (n, n), exact by Gauss-Legendre per knot span."""
    uq, wq = span_quadrature(knots, degree + 1)
    B = basis_matrices(knots, degree, uq, k)[k]
    return B.T @ (wq[:, None] * B)


def _solve(A, P, R, fairness):
    """Control points minimising |A C - P|^2 + lam C^T R C (see module docstring)."""
    AtA = A.T @ A
    if fairness > 0:
        AtA = AtA + fairness * np.trace(AtA) / np.trace(R) * R
    return np.linalg.lstsq(AtA, A.T @ P, rcond=None)[0]


def _design(knots, degree, uv):
    """Tensor-product design matrix (m, n_u * n_v) at parameters uv (m, 2)."""
    Bu = basis_matrices(knots[0], degree[0], uv[:, 0], 0)[0]
    Bv = basis_matrices(knots[1], degree[1], uv[:, 1], 0)[0]
    return (Bu[:, :, None] * Bv[:, None, :]).reshape(len(uv), -1)


def lsq_surface(points, params, knots, degree, fairness: float = 0.0) -> BSplineSurface:
    """Least-squares surface with fixed parameters (see module docstring).

    Args:
      points: (m, 3); params: (m, 2) in [0, 1]^2 (outside: extrapolation);
      knots: (knots_u, knots_v); degree: (p, q).
    """
    R = thin_plate_gram(knots, degree) if fairness > 0 else None
    C = _solve(_design(knots, degree, np.asarray(params, dtype=float)), np.asarray(points, dtype=float), R, fairness)
    n_ctrl = tuple(len(knots[i]) - degree[i] - 1 for i in range(2))
    return BSplineSurface(C.reshape(n_ctrl + (3,)), tuple(degree), tuple(knots))


def thin_plate_gram(knots, degree) -> np.ndarray:
    """Thin-plate energy Gram matrix R (n, n) of the tensor-product basis, n = n_u n_v.

    For control points C (n, d) of a surface on [0, 1]^2, ``sum_d C_d^T R C_d`` is
    ``int (S_uu^2 + 2 S_uv^2 + S_vv^2) du dv`` (exact quadrature).

    Args:
      knots: (knots_u, knots_v); degree: (p, q).
    """
    G = [[_gram(knots[i], degree[i], k) for k in range(3)] for i in range(2)]
    return np.kron(G[0][2], G[1][0]) + 2 * np.kron(G[0][1], G[1][1]) + np.kron(G[0][0], G[1][2])


def plane_parameters(points, normal_hint=(0.0, 1.0, 0.0), axis_hint=(1.0, 0.0, 0.0)):
    """Parameters in [0, 1]^2 by projection onto the best-fit plane.

    The plane normal (least-variance principal axis) is oriented along
    ``normal_hint``; in the plane, the minimum-area bounding rectangle of the
    projected points is mapped to [0, 1]^2, its u axis being the rectangle side
    closest to ``axis_hint`` and v = normal x u, so the fitted surface's
    S_u x S_v points along the normal.

    Args:
      points: (m, 3). Returns: (m, 2) parameters.
    """
    p = _points(points)
    q = p - p.mean(axis=0)
    nrm = np.linalg.eigh(q.T @ q)[1][:, 0]
    nrm = nrm if nrm @ np.asarray(normal_hint) >= 0 else -nrm
    a = np.asarray(axis_hint, dtype=float) - (np.asarray(axis_hint) @ nrm) * nrm
    if np.linalg.norm(a) < 1e-12:
        raise ValueError("axis_hint is parallel to the fitted plane normal")
    a /= np.linalg.norm(a)
    xy = np.stack([q @ a, q @ np.cross(nrm, a)], axis=1)
    try:
        hull = xy[ConvexHull(xy).vertices]
    except Exception as err:  # qhull: collinear or too few points
        raise ValueError(f"points: need a 2-D spread of points to parameterise, found {len(p)} degenerate points") from err
    edges = np.roll(hull, -1, axis=0) - hull
    ang = np.arctan2(edges[:, 1], edges[:, 0])
    ang = (ang + np.pi / 4) % (np.pi / 2) - np.pi / 4  # side closest to the u axis hint

    def rect(th):
        c, s = np.cos(th), np.sin(th)
        return xy @ np.array([[c, -s], [s, c]])

    areas = [np.prod(np.ptp(rect(th), axis=0)) for th in ang]
    r = rect(ang[int(np.argmin(areas))])
    return (r - r.min(axis=0)) / np.ptp(r, axis=0)


@partial(jax.jit, static_argnames="iterations")
def _gauss_newton(surface, points, uv, iterations=12):
    def step(_, uv):
        d = surface.derivatives(uv[:, 0], uv[:, 1], 1)
        r, Su, Sv = d[(0, 0)] - points, d[(1, 0)], d[(0, 1)]
        a, b, c = jnp.sum(Su * Su, -1), jnp.sum(Su * Sv, -1), jnp.sum(Sv * Sv, -1)
        gu, gv = jnp.sum(r * Su, -1), jnp.sum(r * Sv, -1)
        det = a * c - b * b
        du, dv = (c * gu - b * gv) / det, (a * gv - b * gu) / det
        return jnp.clip(uv - jnp.stack([du, dv], -1), 0.0, 1.0)

    uv = jax.lax.fori_loop(0, iterations, step, uv)
    return uv, jnp.linalg.norm(surface(uv[:, 0], uv[:, 1]) - points, axis=-1)


def closest_points(surface: BSplineSurface, points, uv0=None, iterations: int = 12):
    """Closest points on the surface (parameter domain clipped to [0, 1]^2).

    Args:
      points: (m, 3). uv0: optional (m, 2) start parameters; default the
        nearest node of a 33 x 33 parameter grid.
    Returns:
      (uv (m, 2), distance (m,)) as numpy arrays, metres.
    """
    p = _points(points)
    if uv0 is None:
        U, V = surface.grid(33)
        near = cKDTree(np.asarray(surface(U, V)).reshape(-1, 3)).query(p)[1]
        uv0 = np.stack([U.ravel()[near], V.ravel()[near]], axis=1)
    uv, dist = _gauss_newton(surface, jnp.asarray(p), jnp.asarray(uv0, dtype=float), iterations)
    return np.asarray(uv), np.asarray(dist)


def fit_surface(
    points,
    params=None,
    *,
    n_ctrl=(8, 8),
    degree=(4, 4),
    knots=None,
    fairness: float = 1e-6,
    corrections: int = 2,
    normal_hint=(0.0, 1.0, 0.0),
    axis_hint=(1.0, 0.0, 0.0),
) -> SurfaceFit:
    """Least-squares B-spline surface through points (see module docstring).

    Args:
      points: (m, 3) samples, metres.
      params: optional (m, 2) parameters in [0, 1]^2; default `plane_parameters`
        followed by ``corrections`` rounds of closest-point re-parameterisation
        (these converge slowly: pass ``params`` when they are known).
      n_ctrl, degree: control net size and degrees (clamped uniform knots unless
        ``knots = (knots_u, knots_v)`` is given).
      fairness: dimensionless thin-plate weight (0: plain least squares).
    Returns:
      `SurfaceFit`; errors are closest-point distances of the points (m).
    """
    p = _points(points)
    degree = tuple(int(d) for d in np.broadcast_to(degree, (2,)))
    n_ctrl = tuple(int(n) for n in np.broadcast_to(n_ctrl, (2,)))
    knots = knots or tuple(clamped_knots(n_ctrl[i], degree[i]) for i in range(2))
    given = params is not None
    uv = plane_parameters(p, normal_hint, axis_hint) if not given else np.asarray(params, dtype=float)
    if uv.shape != (len(p), 2):
        raise ValueError(f"params: expected shape ({len(p)}, 2), found {uv.shape}")
    surface = lsq_surface(p, uv, knots, degree, fairness)
    for _ in range(0 if given else corrections):
        uv = closest_points(surface, p, uv)[0]
        surface = lsq_surface(p, uv, knots, degree, fairness)
    uv, dist = closest_points(surface, p, uv)
    return SurfaceFit(surface, uv, float(np.sqrt(np.mean(dist**2))), float(dist.max()))


def fit_curve(polyline, *, n_ctrl: int = 8, degree: int = 3, fairness: float = 1e-6, fix_ends: bool = True) -> CurveFit:
    """Least-squares B-spline curve through a polyline with chord-length parameters.

    Args:
      polyline: (m, d) ordered points (d = 2 or 3).
      fix_ends: interpolate the first and last polyline points exactly.
      fairness: dimensionless weight of int |C''|^2 du.
    Returns:
      `CurveFit`; errors are residuals at the chord-length parameters (m).
    """
    p = np.asarray(polyline, dtype=float)
    p = _points(p, p.shape[-1] if p.ndim == 2 else 3, "polyline")
    chord = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]
    if len(p) < 2 or chord[-1] <= 0:
        raise ValueError(f"polyline: expected at least 2 distinct points, found {len(p)}")
    u = chord / chord[-1]
    knots = clamped_knots(n_ctrl, degree)
    A = basis_matrices(knots, degree, u, 0)[0]
    R = _gram(knots, degree, 2) if fairness > 0 else None
    if fix_ends:
        inner = slice(1, -1)
        rhs = p - np.outer(A[:, 0], p[0]) - np.outer(A[:, -1], p[-1])
        Ri = None if R is None else R[inner, inner]
        C = np.vstack([p[:1], _solve(A[:, inner], rhs, Ri, fairness), p[-1:]])
    else:
        C = _solve(A, p, R, fairness)
    res = np.linalg.norm(A @ C - p, axis=1)
    return CurveFit(BSplineCurve(C, degree, knots), u, float(np.sqrt(np.mean(res**2))), float(res.max()))


def _iso_lengths(surface, n=33):
    """Cumulative chord lengths along u (n, n) and v (n, n) on an n x n grid."""
    X = np.asarray(surface(*surface.grid(n)))
    seg = [np.linalg.norm(np.diff(X, axis=ax), axis=-1) for ax in (0, 1)]
    lu = np.cumsum(np.pad(seg[0], ((1, 0), (0, 0))), axis=0)
    lv = np.cumsum(np.pad(seg[1], ((0, 0), (1, 0))), axis=1)
    return lu, lv.T


def extend_surface(surface: BSplineSurface, margin: float):
    """Extend a surface beyond its boundary by continuing its end polynomial pieces.

    The result has the same degrees, number of control points and interior
    knots (affinely mapped) and is exact: on the original region it coincides
    with the input to rounding.

    Args:
      margin: approximate extension distance on every side, metres (converted to
        parameter units with the mean iso-line length in each direction).
    Returns:
      (extended surface on [0, 1]^2, (u0, u1, v0, v1)): the original panel is
      the parameter box [u0, u1] x [v0, v1] of the extended surface.
    """
    if margin < 0:
        raise ValueError(f"margin: expected >= 0, found {margin}")
    lu, lv = _iso_lengths(surface)
    ext = [margin / lu[-1].mean(), margin / lv[-1].mean()]
    new_knots, box = [], []
    for i in range(2):
        p, e = surface.degree[i], ext[i]
        t = np.asarray(surface.knots[i])
        inner = (t[p + 1 : -p - 1] + e) / (1 + 2 * e)
        new_knots.append(tuple(np.r_[np.zeros(p + 1), inner, np.ones(p + 1)]))
        box += [e / (1 + 2 * e), (1 + e) / (1 + 2 * e)]
    n = [max(4 * surface.n_ctrl[i], 2 * surface.degree[i] + 2) for i in range(2)]
    U, V = np.meshgrid(np.linspace(0, 1, n[0]), np.linspace(0, 1, n[1]), indexing="ij")
    uv = np.stack([U.ravel(), V.ravel()], 1)
    # new parameter s maps to old parameter (1 + 2e) s - e (outside [0, 1] = extrapolation)
    old = uv * (1 + 2 * np.array(ext)) - np.array(ext)
    pts = np.asarray(surface(old[:, 0], old[:, 1]))
    return lsq_surface(pts, uv, tuple(new_knots), surface.degree), tuple(box)


def triangulate(surface: BSplineSurface, edge_length: float):
    """Sample a surface into a triangle mesh with edges of about ``edge_length``.

    Parameter lines are spaced by mean arc length along each direction; each
    grid quad is split along its diagonal into two triangles oriented with the
    surface normal (S_u x S_v).

    Args:
      edge_length: target edge length, metres (> 0).
    Returns:
      (vertices (n, 3), faces (m, 3) int, uv (n, 2)) as numpy arrays.
    """
    if not edge_length > 0:
        raise ValueError(f"edge_length: expected > 0, found {edge_length}")
    params = []
    for cum in _iso_lengths(surface):
        s = cum.mean(axis=1)  # mean arc length along this direction, (33,)
        k = max(int(np.ceil(s[-1] / edge_length)), 1)
        params.append(np.interp(np.linspace(0, s[-1], k + 1), s, np.linspace(0, 1, len(s))))
    U, V = np.meshgrid(*params, indexing="ij")
    verts = np.asarray(surface(U, V)).reshape(-1, 3)
    nu, nv = U.shape
    idx = np.arange(nu * nv).reshape(nu, nv)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return verts, faces, np.stack([U.ravel(), V.ravel()], 1)
