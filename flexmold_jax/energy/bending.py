"""Midedge-average bending energy of one triangle (LibShell's ``MidedgeAverageFormulation``).

For corner i of face f the opposite edge joins x_{i+1}, x_{i+2}; if the edge is
interior, its neighbouring face g = (x_{i+2}, x_{i+1}, o_i) (consistent
orientation) has the un-normalised normal n_g, and with ``q_i = x_{i+1} + x_{i+2} - 2 x_i``

    II_i = (q_i . n_g) / |n_f + n_g|,

i.e. q_i against the unit mid-edge normal of the *area-weighted* normal sum.
On a boundary edge II_i = 0 (no bending stiffness across a free boundary).
The second fundamental form in the edge basis is
``b = [[II_0 + II_1, II_0], [II_0, II_0 + II_2]]`` and the energy is

    E_b = (h^3 / 12) dA W(abar^-1 (b - bbar)).
"""
from __future__ import annotations

import jax.numpy as jnp

from .stretching import stvk_density

__all__ = ["second_fundamental_form", "bend_face_energy"]

_J = jnp.array([1, 2, 0])
_K = jnp.array([2, 0, 1])


def second_fundamental_form(xs, has_nb):
    """Midedge-average second fundamental form of a face, in its edge basis.

    Args:
        xs: (6, 3) stencil: corners x0, x1, x2 then opposite vertices o0, o1, o2, m.
            A missing opposite vertex may hold any finite position (it is masked).
        has_nb: (3,) bool, whether the edge opposite each corner is interior.

    Returns:
        (2, 2) matrix b, m (finite, NaN-free in value and derivatives for any
        non-degenerate face, also at flat states and boundary edges).
    """
    x, o = xs[:3], xs[3:]
    xj, xk = x[_J], x[_K]  # (3, 3): the two ends of the edge opposite each corner
    nf = jnp.cross(x[1] - x[0], x[2] - x[0])  # (3,)
    ng = jnp.cross(xj - xk, o - xk)  # (3, 3) neighbour normals
    ng = jnp.where(has_nb[:, None], ng, nf)  # double-where: a safe normal when masked
    q = xj + xk - 2 * x  # (3, 3)
    s = nf + ng
    II = jnp.where(has_nb, jnp.sum(q * ng, axis=1) / jnp.sqrt(jnp.sum(s * s, axis=1)), 0.0)
    return jnp.array([[II[0] + II[1], II[0]], [II[0], II[0] + II[2]]])


def bend_face_energy(xs, has_nb, abar_inv, bbar, dA, alpha, beta, h):
    """Bending energy of one face, J (arguments as in :func:`second_fundamental_form`,
    plus ``abar_inv`` (2, 2) 1/m^2, rest form ``bbar`` (2, 2) m, rest area ``dA`` m^2,
    Lame parameters Pa and thickness m)."""
    b = second_fundamental_form(xs, has_nb)
    return (h**3 / 12.0) * dA * stvk_density(abar_inv @ (b - bbar), alpha, beta)
