"""Gravity with lumped masses: ``E_g = sum_i m_i g y_i``, ``m_i = rho h A_i / 3``.

``A_i`` is the sum of the *rest* areas of the faces around vertex i, so the
energy is linear in the positions (no Hessian).
"""
from __future__ import annotations

import jax.numpy as jnp

__all__ = ["vertex_areas", "gravity_energy"]


def vertex_areas(face_areas, F, n):
    """(m,) face areas, m^2 -> (n,) one third of the incident area per vertex, m^2."""
    return jnp.zeros(n, face_areas.dtype).at[F.ravel()].add(jnp.repeat(face_areas / 3.0, 3))


def gravity_energy(y, vertex_area, rho, h, g):
    """(n,) heights y, m, lumped areas, m^2, density kg/m^3, thickness m, g m/s^2 -> J."""
    return rho * h * g * jnp.dot(vertex_area, y)
