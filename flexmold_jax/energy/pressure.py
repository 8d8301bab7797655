"""Pressure load as a conservative potential (paper Eq. 10).

``E_p = -p V(x)`` with the signed volume ``V = 1/6 sum_f x_i . (x_j x x_k)`` of
the cone from the origin over the oriented surface. At an interior vertex the
force ``-dE_p/dx_i = p/3 sum_f A_f n_f`` is exactly the paper's Eq. 10. With
faces oriented +y, p > 0 pushes the sheet up and p < 0 (suction) pulls it down.
For an open sheet V depends on the origin; that changes only the forces on
boundary vertices, which the machine clamps.
"""
from __future__ import annotations

import jax.numpy as jnp

__all__ = ["signed_volume", "pressure_face_energy"]


def pressure_face_energy(x, p):
    """(3, 3) corner positions, m, and pressure p, Pa -> -p x0.(x1 x x2)/6, J."""
    return -p * jnp.dot(x[0], jnp.cross(x[1], x[2])) / 6.0


def signed_volume(V, F):
    """Signed volume enclosed by (n, 3) positions V over (m, 3) faces F, m^3."""
    x = V[F]
    return jnp.sum(x[:, 0] * jnp.cross(x[:, 1], x[:, 2])) / 6.0
