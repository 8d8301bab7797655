"""Differential geometry of parametric surfaces from their partial derivatives.

All functions take ``d``, a dict (a, b) -> d^(a+b) S / du^a dv^b with arrays of
shape (..., 3), as returned by `BSplineSurface.derivatives`.

Conventions
-----------
* Unit normal ``n = S_u x S_v / |S_u x S_v|``.
* Second fundamental form ``L = S_uu . n``, ``M = S_uv . n``, ``N = S_vv . n``:
  a normal curvature is positive where the surface bends towards ``n``. With
  an upward normal (+y) a bowl (sagging, deflated membrane) has H > 0.
* ``H = (k1 + k2) / 2`` (1/m), ``K = k1 k2`` (1/m^2), ``k1 >= k2``.
* Principal directions are unit 3-vectors ``e1, e2`` with ``e1 x e2 = n``.
  At umbilics (k1 = k2) they fall back to ``S_u / |S_u|`` and ``n x e1``; the
  square root of the discriminant is guarded so values and gradients stay
  finite there (the gradient of ``k1 - k2`` at an exact umbilic is set to 0).

``normal``, ``fundamental_forms`` and ``mean_gaussian`` given NumPy arrays compute in NumPy and
return NumPy arrays: a quick check before anything is compiled (a panel's shape, checked in
milliseconds, :func:`flexmold_jax.design.weingarten.shape_problem`) costs no JAX dispatch. JAX
arrays and tracers give JAX arrays.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

__all__ = ["normal", "fundamental_forms", "mean_gaussian", "principal"]


def _xp(d):
    """The array module of the derivatives ``d``: NumPy when all of them are NumPy arrays, else JAX."""
    return np if all(isinstance(a, np.ndarray) for a in d.values()) else jnp


def _dot(a, b):
    return (a * b).sum(axis=-1)


def normal(d):
    """Unit normal (..., 3)."""
    xp = _xp(d)
    c = xp.cross(d[(1, 0)], d[(0, 1)])
    return c / xp.linalg.norm(c, axis=-1, keepdims=True)


def _forms(d):
    Su, Sv = d[(1, 0)], d[(0, 1)]
    n = normal(d)
    E, F, G = _dot(Su, Su), _dot(Su, Sv), _dot(Sv, Sv)
    L, M, N = _dot(d[(2, 0)], n), _dot(d[(1, 1)], n), _dot(d[(0, 2)], n)
    return n, E, F, G, L, M, N


def fundamental_forms(d):
    """First and second fundamental forms I, II, each (..., 2, 2)."""
    xp = _xp(d)
    _, E, F, G, L, M, N = _forms(d)
    I = xp.stack([xp.stack([E, F], -1), xp.stack([F, G], -1)], -2)
    II = xp.stack([xp.stack([L, M], -1), xp.stack([M, N], -1)], -2)
    return I, II


def _frame(d):
    """Shape operator [[a, b], [b, d]] in the orthonormal frame t1 = S_u/|S_u|, t2 = n x t1."""
    n, E, F, G, L, M, N = _forms(d)
    det = E * G - F * F
    a = L / E
    b = (M - F * L / E) / jnp.sqrt(det)
    dd = (L * F * F / E - 2.0 * M * F + N * E) / det
    t1 = d[(1, 0)] / jnp.sqrt(E)[..., None]
    return n, t1, a, b, dd


def mean_gaussian(d):
    """(H, K), each (...): mean curvature (1/m) and Gaussian curvature (1/m^2)."""
    _, E, F, G, L, M, N = _forms(d)
    det = E * G - F * F
    return (E * N - 2.0 * F * M + G * L) / (2.0 * det), (L * N - M * M) / det


def principal(d):
    """(k1, k2, e1, e2): principal curvatures (...) with k1 >= k2, unit directions (..., 3)."""
    n, t1, a, b, dd = _frame(d)
    t2 = jnp.cross(n, t1)
    h, c = 0.5 * (a + dd), 0.5 * (a - dd)
    r2 = c * c + b * b
    umbilic = r2 <= 1e-30 * (h * h + r2) + 1e-300
    r = jnp.where(umbilic, 0.0, jnp.sqrt(jnp.where(umbilic, 1.0, r2)))
    theta = 0.5 * jnp.arctan2(jnp.where(umbilic, 0.0, b), jnp.where(umbilic, 1.0, c))
    cs, sn = jnp.cos(theta)[..., None], jnp.sin(theta)[..., None]
    e1 = cs * t1 + sn * t2
    e2 = -sn * t1 + cs * t2
    return h + r, h - r, e1, e2
