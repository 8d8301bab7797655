"""Public energy functions on a :class:`~flexmold_jax.mesh.Mesh` (see :mod:`.shell`)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..material import Material
from ..mesh import Mesh, MeshCache
from .element_hessian import element_hessians_blocked
from .hessian import assemble, hessian_pattern
from .blocked import energy_and_gradient_blocked
from .shell import ShellParams, Topology, energy_parts_flat, terms_for

__all__ = ["energy_parts", "energy_gradient", "energy_hessian", "shell_params", "topology", "flat_positions",
           "hessian_values", "TOPOLOGY_CACHE"]

_parts = jax.jit(energy_parts_flat, static_argnames="terms")

TOPOLOGY_CACHE = MeshCache("device topology")
"""The :class:`Topology` of each mesh, built once (key ``"topology"``); ``TOPOLOGY_CACHE.clear()`` drops them."""


def topology(mesh: Mesh) -> Topology:
    """Device copy of the mesh connectivity (cached per mesh in :data:`TOPOLOGY_CACHE`)."""
    return TOPOLOGY_CACHE.get(mesh, "topology", lambda: Topology.of(mesh))


def shell_params(mesh: Mesh, material: Material, p=0.0, g=9.81, V_rest=None, load=None) -> ShellParams:
    """Bundle the parameters as a pytree (float64 leaves unless already traced).

    ``load``: optional (n,) extra downward vertex loads, N (None: no term)."""
    if not isinstance(material, Material):
        raise TypeError(f"material must be a flexmold_jax.Material, found {type(material).__name__}")
    f64 = lambda v: v if isinstance(v, jax.core.Tracer) else jnp.asarray(v, jnp.float64)
    mat = jax.tree_util.tree_map(f64, material)
    return ShellParams(mat, f64(p), f64(g), f64(mesh.V_rest if V_rest is None else V_rest),
                       None if load is None else f64(load))


def flat_positions(mesh: Mesh, V):
    """Positions V (n, 3) or (3n,), m, as a flat (3n,) float64 JAX array [x0, y0, z0, x1, ...].

    Concrete inputs are checked (shape, finiteness; ValueError); traced ones pass as they are."""
    if not isinstance(V, jax.core.Tracer):
        V = np.asarray(V, dtype=np.float64)
        if V.shape not in ((mesh.n_vertices, 3), (3 * mesh.n_vertices,)):
            raise ValueError(f"V must have shape ({mesh.n_vertices}, 3) or ({3 * mesh.n_vertices},), found {V.shape}")
        if not np.all(np.isfinite(V)):
            raise ValueError("V contains NaN or inf")
    return jnp.reshape(jnp.asarray(V, jnp.float64), -1)


def energy_parts(mesh: Mesh, material: Material, V, p=0.0, g=9.81, *, bending: bool = True) -> dict:
    """Energy parts at positions V, J.

    Args:
        mesh: the membrane mesh (rest shape ``mesh.V_rest``).
        material: :class:`Material`.
        V: (n, 3) or (3n,) positions, m.
        p: pressure, Pa (p < 0 suction).
        g: gravity, m/s^2 (along -y).
        bending: include midedge-average bending (False: membrane-only ablation).

    Returns:
        dict with keys ``stretch``, ``bend``, ``pressure``, ``gravity``, ``total``
        (0-d JAX arrays; absent terms are exactly 0 and never computed).
    """
    params = shell_params(mesh, material, p, g)
    return _parts(flat_positions(mesh, V), params, topology(mesh), terms_for(params.material, p, g, bending))


def energy_gradient(mesh: Mesh, material: Material, V, p=0.0, g=9.81, *, bending: bool = True):
    """Gradient of the total energy, (3n,) N (flattened [x0, y0, z0, x1, ...]); in blocks of faces
    (:mod:`.blocked`), so a new mesh compiles only small programs."""
    params = shell_params(mesh, material, p, g)
    return energy_and_gradient_blocked(flat_positions(mesh, V), params, topology(mesh),
                                       terms_for(params.material, p, g, bending))[1]


def hessian_values(x, params, topo, scatter, terms, project, nnz):
    """(nnz,) values of the full Hessian pattern (``scatter``, ``nnz`` from :func:`hessian_pattern`) at
    flat positions x (3n,), N/m; element Hessians projected to PSD first with ``project``."""
    return assemble(element_hessians_blocked(x, params, topo, terms, project=project), scatter, nnz)


def energy_hessian(mesh: Mesh, material: Material, V, p=0.0, g=9.81, *, bending: bool = True,
                   project: bool = False):
    """Exact Hessian of the total energy as scipy CSR (3n, 3n), N/m.

    Args:
        project: project each element Hessian to positive semi-definite first
            (what Newton may use far from equilibrium; not the exact Hessian).
    """
    params = shell_params(mesh, material, p, g)
    terms = terms_for(params.material, p, g, bending)
    pat = hessian_pattern(mesh, terms.bending)
    vals = hessian_values(flat_positions(mesh, V), params, topology(mesh), jnp.asarray(pat.scatter), terms,
                      project, pat.nnz)
    return pat.to_scipy(vals)
