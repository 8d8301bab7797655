"""StVK stretching energy of one triangle (LibShell's ``StVKMaterial`` stretching term).

For a face with corners x0, x1, x2 the first fundamental form in the edge basis
e1 = x1 - x0, e2 = x2 - x0 is the Gram matrix ``a = [[e1.e1, e1.e2], [e2.e1, e2.e2]]``.
With rest form ``abar`` and rest area ``dA = sqrt(det abar) / 2`` the energy is

    E_s = (h / 4) dA W(abar^-1 (a - abar)),   W(S) = (alpha / 2) tr(S)^2 + beta tr(S S),

the 1/4 because the Green strain is half of ``abar^-1 (a - abar)``.
"""
from __future__ import annotations

import jax.numpy as jnp

__all__ = ["first_fundamental_form", "stvk_density", "stretch_face_energy"]


def first_fundamental_form(x):
    """(3, 3) corner positions, m -> (2, 2) Gram matrix of the edge vectors, m^2."""
    e = jnp.stack([x[1] - x[0], x[2] - x[0]])  # (2, 3)
    return e @ e.T


def stvk_density(S, alpha, beta):
    """StVK density of a 2x2 strain-like matrix: (alpha/2) tr(S)^2 + beta tr(S S), Pa."""
    return 0.5 * alpha * jnp.trace(S) ** 2 + beta * jnp.trace(S @ S)


def stretch_face_energy(x, abar, abar_inv, dA, alpha, beta, h):
    """Stretching energy of one face, J.

    Args:
        x: (3, 3) corner positions, m.
        abar: (2, 2) rest first fundamental form, m^2.
        abar_inv: (2, 2) its inverse, 1/m^2.
        dA: rest area, m^2.
        alpha, beta: Lame parameters, Pa.
        h: thickness, m.
    """
    a = first_fundamental_form(x)
    return 0.25 * h * dA * stvk_density(abar_inv @ (a - abar), alpha, beta)
