"""The discrete shell energy: totals and parts as pure functions of positions.

``E(x) = sum_f [E_stretch + E_bend + E_pressure](x_f) + E_gravity(x)`` over the
faces f (per-face kernels in :mod:`.stretching`, :mod:`.bending`,
:mod:`.pressure`; gravity in :mod:`.gravity`). Positions are flattened as
``[x0, y0, z0, x1, ...]``.

Terms a scene does not have are switched off by the static :class:`Terms`
(chosen from concrete parameter values by :func:`terms_for`): they are neither
traced nor compiled. Rest quantities (abar, bbar, areas) are computed from
``params.V_rest`` inside the functions, so derivatives with respect to the rest
shape come for free; curved rest shapes work.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..material import Material
from ..mesh import Mesh
from .bending import bend_face_energy, second_fundamental_form
from .gravity import gravity_energy, vertex_areas
from .pressure import pressure_face_energy
from .stretching import first_fundamental_form, stretch_face_energy

__all__ = ["Terms", "ShellParams", "Topology", "FaceRest", "terms_for", "rest_geometry",
           "face_energy", "element_positions", "energy_parts_flat", "total_energy"]


class Terms(NamedTuple):
    """Which energy terms are present (static: changing it recompiles)."""

    bending: bool = True
    pressure: bool = True
    gravity: bool = True

    @property
    def stencil_size(self) -> int:
        """Vertices per element: 6 with bending (face + opposite vertices), else 3."""
        return 6 if self.bending else 3


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class ShellParams:
    """Everything the energy depends on besides positions (a differentiable pytree).

    Attributes:
        material: :class:`Material`.
        p: pressure, Pa (p < 0 is suction, pulling the +y faces toward -y).
        g: gravitational acceleration, m/s^2, acting along -y.
        V_rest: (n, 3) rest positions, m.
        load: optional (n,) extra vertical load per vertex, N, acting along -y
            (e.g. the weight of a cast panel); None for none (not traced).
    """

    material: Material
    p: jax.Array
    g: jax.Array
    V_rest: jax.Array
    load: jax.Array | None = None


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Topology:
    """Connectivity as device arrays: F (m, 3), stencil (m, 6), has_nb (m, 3)."""

    F: jax.Array
    stencil: jax.Array
    has_nb: jax.Array

    @classmethod
    def of(cls, mesh: Mesh) -> "Topology":
        return cls(jnp.asarray(mesh.F), jnp.asarray(mesh.stencil), jnp.asarray(mesh.has_neighbor))


class FaceRest(NamedTuple):
    """Per-face rest data: abar, abar_inv (m, 2, 2), bbar (m, 2, 2), dA (m,)."""

    abar: jax.Array
    abar_inv: jax.Array
    bbar: jax.Array
    dA: jax.Array


def _traced_or_nonzero(v) -> bool:
    return isinstance(v, jax.core.Tracer) or bool(np.any(np.asarray(v) != 0))


def terms_for(material: Material, p, g, bending: bool = True) -> Terms:
    """The terms a scene has: pressure unless p == 0, gravity unless g * rho == 0.

    Traced values (being differentiated) always count as present.
    """
    grav = _traced_or_nonzero(g) and _traced_or_nonzero(material.rho)
    return Terms(bending=bool(bending), pressure=_traced_or_nonzero(p), gravity=grav)


def rest_geometry(topo: Topology, V_rest) -> FaceRest:
    """Rest fundamental forms and areas of every face from (n, 3) rest positions."""
    abar = jax.vmap(first_fundamental_form)(V_rest[topo.F])
    dA = 0.5 * jnp.sqrt(jnp.linalg.det(abar))
    bbar = jax.vmap(second_fundamental_form)(V_rest[topo.stencil], topo.has_nb)
    return FaceRest(abar, jnp.linalg.inv(abar), bbar, dA)


def face_energy(xs, has_nb, rest: FaceRest, params: ShellParams, terms: Terms):
    """Energy of one element, J: stretching (+ bending) (+ pressure) of a face.

    Args:
        xs: (k, 3) element positions, m (k = ``terms.stencil_size``).
        has_nb: (3,) interior-edge flags.
        rest: one face's :class:`FaceRest` (unbatched).
    """
    mat = params.material
    alpha, beta = mat.lame_alpha, mat.lame_beta
    e = stretch_face_energy(xs[:3], rest.abar, rest.abar_inv, rest.dA, alpha, beta, mat.h)
    if terms.bending:
        e = e + bend_face_energy(xs, has_nb, rest.abar_inv, rest.bbar, rest.dA, alpha, beta, mat.h)
    if terms.pressure:
        e = e + pressure_face_energy(xs[:3], params.p)
    return e


def element_positions(x_flat, topo: Topology, terms: Terms):
    """(3n,) flat positions -> (m, k, 3) element stencil positions."""
    idx = topo.stencil if terms.bending else topo.F
    return x_flat.reshape(-1, 3)[idx]


def energy_parts_flat(x_flat, params: ShellParams, topo: Topology, terms: Terms) -> dict:
    """Energy parts at flat positions x (3n,), J: stretch, bend, pressure, gravity, total."""
    X = x_flat.reshape(-1, 3)
    rest = rest_geometry(topo, params.V_rest)
    mat = params.material
    alpha, beta = mat.lame_alpha, mat.lame_beta
    zero = jnp.zeros((), X.dtype)
    parts = {"stretch": jnp.sum(jax.vmap(stretch_face_energy, (0, 0, 0, 0, None, None, None))(
        X[topo.F], rest.abar, rest.abar_inv, rest.dA, alpha, beta, mat.h))}
    parts["bend"] = jnp.sum(jax.vmap(bend_face_energy, (0, 0, 0, 0, 0, None, None, None))(
        X[topo.stencil], topo.has_nb, rest.abar_inv, rest.bbar, rest.dA, alpha, beta, mat.h)) \
        if terms.bending else zero
    parts["pressure"] = jnp.sum(jax.vmap(pressure_face_energy, (0, None))(X[topo.F], params.p)) \
        if terms.pressure else zero
    parts["gravity"] = gravity_energy(X[:, 1], vertex_areas(rest.dA, topo.F, X.shape[0]),
                                      mat.rho, mat.h, params.g) if terms.gravity else zero
    if params.load is not None:
        parts["gravity"] = parts["gravity"] + jnp.dot(params.load, X[:, 1])
    parts["total"] = parts["stretch"] + parts["bend"] + parts["pressure"] + parts["gravity"]
    return parts


def total_energy(x_flat, params: ShellParams, topo: Topology, terms: Terms, rest: FaceRest | None = None):
    """Total energy at flat positions x (3n,), J (one fused sum over elements).

    ``rest``: optionally the precomputed :func:`rest_geometry` of ``params.V_rest``
    (about half the cost of an energy evaluation; a solver that does not
    differentiate with respect to the rest shape computes it once).
    """
    X = x_flat.reshape(-1, 3)
    rest = rest_geometry(topo, params.V_rest) if rest is None else rest
    xe = element_positions(x_flat, topo, terms)
    e = jnp.sum(jax.vmap(face_energy, (0, 0, 0, None, None))(xe, topo.has_nb, rest, params, terms))
    if terms.gravity:
        mat = params.material
        e = e + gravity_energy(X[:, 1], vertex_areas(rest.dA, topo.F, X.shape[0]), mat.rho, mat.h, params.g)
    if params.load is not None:
        e = e + jnp.dot(params.load, X[:, 1])
    return e
