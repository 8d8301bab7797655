"""B-spline basis functions, curves and tensor-product surfaces in JAX.

Conventions
-----------
* Parameter domain is [0, 1] (curves) and [0, 1]^2 (surfaces). Knot vectors
  are stored as tuples of floats (static pytree metadata), so a change of knots
  or degree retraces a jitted function, a change of control points does not.
* Evaluation outside the domain continues the first/last polynomial piece
  (the knot span index is clipped), which is what `fitting.extend_surface`
  uses for domain extension.
* Basis functions: the ``degree + 1`` non-zero Cox-de Boor functions of the
  knot span found by ``searchsorted``, evaluated from per-span Taylor
  coefficients; everything is jit-, vmap- and grad-friendly (w.r.t. control
  points and parameters).
* Surface normal = normalised ``S_u x S_v``; curvature signs follow
  `flexmold_jax.geometry.curvature` (positive when the surface bends towards
  the normal).

Lengths are in the units of the control points (metres in this package).
"""
from __future__ import annotations

import dataclasses
from functools import lru_cache, partial
from math import factorial

import jax
import jax.numpy as jnp
import numpy as np
from scipy.interpolate import BSpline

from . import curvature as _curv

__all__ = [
    "clamped_knots",
    "basis_matrices",
    "basis_functions",
    "span_quadrature",
    "BSplineCurve",
    "BSplineSurface",
]


def clamped_knots(n_ctrl: int, degree: int) -> tuple[float, ...]:
    """Clamped uniform knot vector on [0, 1] with ``n_ctrl + degree + 1`` entries."""
    if degree < 1 or n_ctrl < degree + 1:
        raise ValueError(
            f"need degree >= 1 and n_ctrl >= degree + 1, found degree={degree}, n_ctrl={n_ctrl}"
        )
    inner = np.linspace(0.0, 1.0, n_ctrl - degree + 1)
    return tuple(float(k) for k in np.r_[np.zeros(degree), inner, np.ones(degree)])


def _check_knots(knots, degree: int, n_ctrl: int, what: str) -> tuple[float, ...]:
    t = np.asarray(knots, dtype=float)
    if t.ndim != 1 or len(t) != n_ctrl + degree + 1:
        raise ValueError(
            f"{what}: expected {n_ctrl + degree + 1} knots (n_ctrl + degree + 1 with "
            f"n_ctrl={n_ctrl}, degree={degree}), found shape {t.shape}"
        )
    if np.any(np.diff(t) < 0):
        raise ValueError(f"{what}: knots must be non-decreasing, found {t.tolist()}")
    if t[degree] != 0.0 or t[n_ctrl] != 1.0:
        raise ValueError(
            f"{what}: parameter domain [knots[degree], knots[n_ctrl]] must be [0, 1], "
            f"found [{t[degree]}, {t[n_ctrl]}]"
        )
    return tuple(float(k) for k in t)


def basis_matrices(knots, degree: int, params, nderiv: int = 2) -> list[np.ndarray]:
    """Dense basis matrices at fixed parameters (numpy/scipy, for least squares).

    Args:
      knots: knot vector, length ``n + degree + 1``.
      degree: polynomial degree.
      params: (m,) parameters; outside the domain the end pieces are extrapolated.
      nderiv: highest derivative order.
    Returns:
      list of ``nderiv + 1`` arrays of shape (m, n); entry k holds
      ``d^k N_j / du^k (params[i])`` at [i, j].
    """
    t = np.asarray(knots, dtype=float)
    n = len(t) - degree - 1
    spline = BSpline(t, np.eye(n), degree, extrapolate=True)
    x = np.asarray(params, dtype=float).ravel()
    return [spline(x, nu=k) for k in range(nderiv + 1)]


def span_quadrature(knots, n_gauss: int):
    """Gauss-Legendre nodes and weights, ``n_gauss`` per non-empty knot span of [0, 1]: (q,), (q,)."""
    x, w = np.polynomial.legendre.leggauss(n_gauss)
    t = np.unique(np.asarray(knots, dtype=float))
    t = t[(t >= 0.0) & (t <= 1.0)]
    a, b = t[:-1, None], t[1:, None]
    return (0.5 * (a + b) + 0.5 * (b - a) * x).ravel(), (0.5 * (b - a) * w).ravel()


@lru_cache(maxsize=None)
def _taylor_table(knots: tuple, degree: int) -> np.ndarray:
    """Per-span Taylor coefficients of the basis and its derivatives.

    Returns (degree + 1, n - degree, degree + 1, degree + 1) array ``c`` with
    ``d^d/du^d N_{s-p+j}(u) = sum_m c[d, s-p, j, m] (u - t_s)^m`` on span s.
    """
    t, p = np.asarray(knots), degree
    spans = np.arange(p, len(t) - p - 1)
    rows, cols = np.arange(len(spans))[:, None], spans[:, None] - p + np.arange(p + 1)
    B = basis_matrices(t, p, t[spans], p)  # right-sided derivatives at the span starts
    taylor = np.stack([B[m][rows, cols] / factorial(m) for m in range(p + 1)], -1)  # (S, j, m)
    c = np.zeros((p + 1,) + taylor.shape)
    for d in range(p + 1):
        for m in range(p + 1 - d):
            c[d, ..., m] = taylor[..., m + d] * (factorial(m + d) // factorial(m))
    return c


def basis_functions(knots, degree: int, u, nderiv: int = 0):
    """Non-zero B-spline basis functions and derivatives (JAX).

    The knot span is found with ``searchsorted``; on it the ``degree + 1``
    non-zero Cox-de Boor basis functions are evaluated from their Taylor
    coefficients at the span start (precomputed once per knot vector from
    `basis_matrices`), which keeps jit compilation cheap.

    Args:
      knots: static knot vector (tuple/array), length ``n + degree + 1``.
      degree: static degree p.
      u: (...) parameters.
      nderiv: static highest derivative order.
    Returns:
      ``(span, ders)``: span (...) int, ders (nderiv + 1, ..., p + 1) with
      ``ders[k, ..., j] = d^k/du^k N_{span - p + j}(u)``.
    """
    p = degree
    t = tuple(float(k) for k in np.asarray(knots).ravel())
    n = len(t) - p - 1
    u = jnp.asarray(u, dtype=float)
    span = jnp.clip(jnp.searchsorted(np.asarray(t), u, side="right", method="compare_all") - 1, p, n - 1)
    x = u - jnp.asarray(t)[span]
    powers = jnp.stack([x**m for m in range(p + 1)], -1)  # (..., p+1)
    table = _taylor_table(t, p)[: nderiv + 1]
    ders = jnp.einsum("d...jm,...m->d...j", jnp.asarray(table)[:, span - p], powers)
    if nderiv > p:
        ders = jnp.concatenate([ders, jnp.zeros((nderiv - p,) + ders.shape[1:])])
    return span, ders


def _local(degree, span):
    """Indices (..., degree+1) of the control points acting on ``span``."""
    return span[..., None] - degree + jnp.arange(degree + 1)


@partial(
    jax.tree_util.register_dataclass,
    data_fields=["control_points"],
    meta_fields=["degree", "knots"],
)
@dataclasses.dataclass(frozen=True)
class BSplineCurve:
    """Non-rational B-spline curve on [0, 1].

    Attributes:
      control_points: (n, d) control points (d = 2 or 3), metres.
      degree: polynomial degree (static).
      knots: knot vector, length n + degree + 1; default clamped uniform.
    """

    control_points: jax.Array
    degree: int = 3
    knots: tuple[float, ...] | None = None

    def __post_init__(self):
        cp = self.control_points
        if isinstance(cp, (np.ndarray, list, tuple)):
            cp = jnp.asarray(cp, dtype=float)
            object.__setattr__(self, "control_points", cp)
        shape = getattr(cp, "shape", None)
        if shape is None:  # placeholder leaf during a pytree transformation
            return
        if len(shape) < 2:
            raise ValueError(f"control_points: expected shape (n, d), found {shape}")
        n = shape[-2]
        knots = clamped_knots(n, self.degree) if self.knots is None else self.knots
        object.__setattr__(self, "knots", _check_knots(knots, self.degree, n, "BSplineCurve"))

    @property
    def n_ctrl(self) -> int:
        return len(self.knots) - self.degree - 1

    def derivatives(self, u, nderiv: int = 2) -> jax.Array:
        """Point and derivatives: (nderiv + 1, ..., d); entry k is d^k C / du^k."""
        return _curve_derivatives(self, u, nderiv)

    def __call__(self, u) -> jax.Array:
        """Points (..., d) at parameters u (...)."""
        return self.derivatives(u, 0)[0]

    def tangent(self, u) -> jax.Array:
        """Unit tangent (..., d)."""
        d1 = self.derivatives(u, 1)[1]
        return d1 / jnp.linalg.norm(d1, axis=-1, keepdims=True)

    def arc_length(self, u0=0.0, u1=1.0, n_gauss: int = 16) -> jax.Array:
        """Arc length between parameters u0 <= u1 (Gauss-Legendre per knot span), metres."""
        x, w = np.polynomial.legendre.leggauss(n_gauss)
        t = np.unique(np.asarray(self.knots))
        a = jnp.clip(u0, t[:-1], t[1:])[:, None]  # (spans, 1)
        b = jnp.clip(u1, t[:-1], t[1:])[:, None]
        uq = 0.5 * (a + b) + 0.5 * (b - a) * x
        speed = jnp.linalg.norm(self.derivatives(uq, 1)[1], axis=-1)
        return jnp.sum(0.5 * (b - a) * w * speed)


@partial(
    jax.tree_util.register_dataclass,
    data_fields=["control_points"],
    meta_fields=["degree", "knots"],
)
@dataclasses.dataclass(frozen=True)
class BSplineSurface:
    """Non-rational tensor-product B-spline surface on [0, 1]^2.

    Attributes:
      control_points: (n_u, n_v, 3) control net, metres.
      degree: (p, q) degrees in u and v (static).
      knots: (knots_u, knots_v); default clamped uniform.

    The unit normal is ``S_u x S_v / |S_u x S_v|``; the package's panels are
    parameterised so that it points up (+y).
    """

    control_points: jax.Array
    degree: tuple[int, int] = (3, 3)
    knots: tuple[tuple[float, ...], tuple[float, ...]] | None = None

    def __post_init__(self):
        cp = self.control_points
        if isinstance(cp, (np.ndarray, list, tuple)):
            cp = jnp.asarray(cp, dtype=float)
            object.__setattr__(self, "control_points", cp)
        deg = tuple(int(d) for d in np.broadcast_to(self.degree, (2,)))
        object.__setattr__(self, "degree", deg)
        shape = getattr(cp, "shape", None)
        if shape is None:  # placeholder leaf during a pytree transformation
            return
        if len(shape) < 3 or shape[-1] != 3:
            raise ValueError(f"control_points: expected shape (n_u, n_v, 3), found {shape}")
        n = shape[-3:-1]
        knots = self.knots or tuple(clamped_knots(n[i], deg[i]) for i in range(2))
        object.__setattr__(
            self,
            "knots",
            tuple(_check_knots(knots[i], deg[i], n[i], f"BSplineSurface knots[{i}]") for i in range(2)),
        )

    @property
    def n_ctrl(self) -> tuple[int, int]:
        return tuple(len(k) - d - 1 for k, d in zip(self.knots, self.degree))

    def derivatives(self, u, v, nderiv: int = 2) -> dict:
        """Partial derivatives up to total order ``nderiv``.

        Args:
          u, v: broadcastable parameter arrays.
        Returns:
          dict mapping (a, b) -> d^(a+b) S / du^a dv^b of shape (..., 3).
        """
        return _surface_apply(self, u, v, _identity, nderiv)

    def __call__(self, u, v) -> jax.Array:
        """Points (..., 3) at broadcastable parameters u, v."""
        return _surface_apply(self, u, v, _point, 0)

    def normal(self, u, v) -> jax.Array:
        """Unit normal (..., 3), normalised S_u x S_v."""
        return _surface_apply(self, u, v, _curv.normal, 1)

    def fundamental_forms(self, u, v):
        """First and second fundamental forms, each (..., 2, 2): [[E, F], [F, G]], [[L, M], [M, N]]."""
        return _surface_apply(self, u, v, _curv.fundamental_forms, 2)

    def curvature(self, u, v):
        """(H, K): mean and Gaussian curvature (...), 1/m and 1/m^2; H > 0 bends towards the normal."""
        return _surface_apply(self, u, v, _curv.mean_gaussian, 2)

    def principal(self, u, v):
        """(k1, k2, e1, e2): principal curvatures k1 >= k2 (...) and unit directions (..., 3)."""
        return _surface_apply(self, u, v, _curv.principal, 2)

    def grid_derivatives(self, u, v, nderiv: int = 2) -> dict:
        """Partial derivatives on the grid u x v in NumPy (scipy's basis, nothing compiled).

        Args:
          u: (m_u,) and v: (m_v,) parameters.
        Returns:
          dict mapping (a, b) -> d^(a+b) S / du^a dv^b as NumPy arrays (m_u, m_v, 3); equal to
          :meth:`derivatives` on ``np.meshgrid(u, v, indexing="ij")`` to rounding.
        """
        Bu, Bv = (basis_matrices(k, p, x, nderiv) for k, p, x in zip(self.knots, self.degree, (u, v)))
        C = np.asarray(self.control_points)
        return {(a, b): np.einsum("ui,vj,ijk->uvk", Bu[a], Bv[b], C)
                for a in range(nderiv + 1) for b in range(nderiv + 1 - a)}

    def grid(self, n_u: int, n_v: int | None = None):
        """Uniform parameter grid including the boundary: (U, V), each (n_u, n_v)."""
        n_v = n_u if n_v is None else n_v
        return np.meshgrid(np.linspace(0, 1, n_u), np.linspace(0, 1, n_v), indexing="ij")


# --- jitted evaluation kernels (methods above call these; nested jit inlines) --------


@partial(jax.jit, static_argnames="nderiv")
def _curve_derivatives(curve, u, nderiv):
    span, ders = basis_functions(curve.knots, curve.degree, u, nderiv)
    P = curve.control_points[_local(curve.degree, span)]  # (..., p+1, d)
    return jnp.einsum("k...j,...jd->k...d", ders, P)


def _identity(d):
    return d


def _point(d):
    return d[(0, 0)]


@partial(jax.jit, static_argnames=("fn", "nderiv"))
def _surface_apply(surface, u, v, fn, nderiv):
    """fn(derivative dict) for the surface at broadcast (u, v)."""
    u, v = jnp.broadcast_arrays(jnp.asarray(u, dtype=float), jnp.asarray(v, dtype=float))
    (p, q), (su, Nu), (sv, Nv) = surface.degree, *(
        basis_functions(k, deg, x, nderiv) for k, deg, x in zip(surface.knots, surface.degree, (u, v))
    )
    iu, iv = _local(p, su), _local(q, sv)
    P = surface.control_points[iu[..., :, None], iv[..., None, :]]  # (..., p+1, q+1, 3)
    d = {
        (a, b): jnp.einsum("...i,...j,...ijk->...k", Nu[a], Nv[b], P)
        for a in range(nderiv + 1)
        for b in range(nderiv + 1 - a)
    }
    return fn(d)
