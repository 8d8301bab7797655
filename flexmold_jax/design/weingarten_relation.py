"""The Weingarten relation of the membrane (paper Sec. 4.2, Eq. 5-6) as a function of a surface.

A membrane in equilibrium under pressure p with stresses from a quadratic law has
principal curvatures related by lambda (k1|k1| + k2|k2|) + mu (k1 + k2) + p = 0
(Eq. 6); the linear law of Rogers and Schief, 2 lambda K + mu H + p = 0, is the
alternative. :func:`relation_residual` evaluates either on a B-spline surface;
:func:`relation_features` gives the two curvature factors from surface derivatives,
which the fit (:mod:`.weingarten`) differentiates.
"""
from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from ..geometry import curvature
from ..geometry.bspline import BSplineSurface

__all__ = ["RELATIONS", "DERIVATIVES", "k_abs_k", "mean_gaussian", "relation_features", "relation_residual",
           "surface_features"]

RELATIONS = ("quadratic", "linear", "none")
DERIVATIVES = ((1, 0), (0, 1), (2, 0), (1, 1), (0, 2))  # the surface derivatives the curvature needs


@jax.jit
def k_abs_k(H, K):
    """k1|k1| + k2|k2| from mean and Gaussian curvature, without branching on k.

    With k1,2 = H +- sqrt(H^2 - K): sign(H) (4H^2 - 2K) where K >= 0 and
    4H sqrt(H^2 - K) where K < 0. Both pieces equal 4H|H| at K = 0 with equal
    first derivatives; the square root and the sign are guarded with the
    double-`where` pattern, so value and gradient are finite at umbilics (H^2 = K).

    Args:
      H: (...) mean curvature, 1/m; K: (...) Gaussian curvature, 1/m^2.
    Returns:
      (...) array, 1/m^2.
    """
    H, K = jnp.asarray(H, dtype=float), jnp.asarray(K, dtype=float)
    saddle = K < 0
    s = jnp.sqrt(jnp.where(saddle, H * H - K, 1.0))  # H^2 - K > 0 where K < 0
    sign = jnp.where(H == 0, 0.0, jnp.sign(jnp.where(H == 0, 1.0, H)))
    return jnp.where(saddle, 4.0 * H * s, sign * (4.0 * H * H - 2.0 * K))


def mean_gaussian(D):
    """(H, K) (...) from derivatives D (..., 5, 3) in the order of ``DERIVATIVES``."""
    return curvature.mean_gaussian({k: D[..., i, :] for i, k in enumerate(DERIVATIVES)})


def relation_features(D, relation):
    """(f1, f2) (..., 2), residual = lambda f1 + mu f2 + p: quadratic (kk, 2H), linear (2K, H).

    D: (..., 5, 3) surface derivatives in the order of ``DERIVATIVES``.
    """
    H, K = mean_gaussian(D)
    if relation == "linear":
        return jnp.stack([2.0 * K, H], -1)
    return jnp.stack([k_abs_k(H, K), 2.0 * H], -1)


def relation_residual(surface: BSplineSurface, lam, mu, p, u, v, relation: str = "quadratic"):
    """Weingarten residual divided by |p| at broadcastable parameters u, v: (...), dimensionless.

    quadratic: (lam (k1|k1| + k2|k2|) + mu (k1 + k2) + p) / |p|;
    linear: (2 lam K + mu H + p) / |p|. lam in m^2 and mu in m per unit |p|.
    """
    if relation not in RELATIONS[:2]:
        raise ValueError(f"relation: expected one of {RELATIONS[:2]}, found {relation!r}")
    f = surface_features(surface, u, v, relation)
    return (lam * f[..., 0] + mu * f[..., 1] + p) / abs(p)


@partial(jax.jit, static_argnames="relation")
def surface_features(surface, u, v, relation):
    """`relation_features` (..., 2) of a surface at broadcastable parameters (physical units)."""
    d = surface.derivatives(u, v, 2)
    return relation_features(jnp.stack([d[k] for k in DERIVATIVES], -2), relation)
