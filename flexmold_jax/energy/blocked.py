"""The total energy and its gradient in fixed blocks of faces: kernels compiled once for every mesh.

:func:`~flexmold_jax.energy.total_energy` is one XLA program per mesh: a new mesh (another
resolution, an interior sub-problem, a test case) compiles it again, with its gradient and its
implicit-differentiation tangents (1-2 s each on a 2-core machine). Here the per-face work runs
in blocks of :data:`BLOCK` faces, so the kernels are compiled for the block's shape only, once
per :class:`~flexmold_jax.energy.Terms`; a new mesh compiles only the small programs that cut
the faces into blocks (the last one padded, with weight 0) and sum the results.

The values equal ``total_energy`` and ``jax.grad(total_energy)`` up to the order of the sums
(round-off). Called eagerly, one kernel call per block; ``jax.jvp``, ``jax.vjp`` and ``jax.grad``
work through it (with respect to positions, material, pressure, gravity, rest positions and load
alike), as each piece is a jitted JAX function. Inside an outer ``jax.jit`` it works too, but is
then compiled with the outer program, per mesh. Warm and on its own it costs about twice the
fused program on 15k faces (the gathers, the element gradients written out and scattered; less
on small meshes, ``benchmarks/blocked_energy.py``); inside Newton, where the host copy of the
gradient and the factorisation dominate, the difference is within the noise.
"""
from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .bending import second_fundamental_form
from .gravity import gravity_energy, vertex_areas
from .shell import FaceRest, ShellParams, Terms, Topology, face_energy
from .stretching import first_fundamental_form

__all__ = ["BLOCK", "face_blocks", "energy_blocked", "energy_and_gradient_blocked", "rest_geometry_blocked"]

BLOCK = 1024  # faces per kernel call


def _face_rest(Vs, has_nb, bending: bool) -> FaceRest:
    """Rest data of a batch of faces from their (b, k, 3) rest element positions (as ``rest_geometry``)."""
    abar = jax.vmap(first_fundamental_form)(Vs[:, :3])
    bbar = jax.vmap(second_fundamental_form)(Vs, has_nb) if bending else jnp.zeros_like(abar)
    return FaceRest(abar, jnp.linalg.inv(abar), bbar, 0.5 * jnp.sqrt(jnp.linalg.det(abar)))


def face_blocks(m: int, block: int):
    """The faces of each block: [(rows (block,) int32, weights (block,) float64)], numpy. The last
    block is padded with face 0 at weight 0 (a finite stand-in that counts for nothing)."""
    rows = np.zeros(-(-m // block) * block, np.int32)
    rows[:m] = np.arange(m)
    w = (np.arange(rows.size) < m).astype(np.float64)
    return [(rows[i:i + block], w[i:i + block]) for i in range(0, rows.size, block)]


def _cut(x_flat, V_rest, topo: Topology, rest, bending: bool, block: int):
    """Per block, the fields of :func:`_gather` (one small gather program per mesh, not per block)."""
    return [_gather(x_flat, V_rest, topo, rest, r, w, bending) for r, w in face_blocks(topo.F.shape[0], block)]


@partial(jax.jit, static_argnames="bending")
def _gather(x_flat, V_rest, topo: Topology, rest, r, w, bending: bool):
    """Faces ``r`` (b,): element positions (b, k, 3), has_nb (b, 3), weights ``w`` (b,), then the
    rest element positions (``rest`` None) or the four FaceRest leaves (a small program per mesh)."""
    e = (topo.stencil if bending else topo.F)[r]
    return [x_flat.reshape(-1, 3)[e], topo.has_nb[r], w] + ([V_rest[e]] if rest is None else [a[r] for a in rest])


@partial(jax.jit, static_argnames=("terms", "grad"))
def _kernel(fields, material, p, terms: Terms, grad: bool):
    """(weighted energy sum, J, and with ``grad`` the weighted element gradients (b, k, 3), N)."""
    xe, has_nb, w = fields[:3]
    rest = _face_rest(fields[3], has_nb, terms.bending) if len(fields) == 4 else FaceRest(*fields[3:])
    params = ShellParams(material, p, 0.0, jnp.zeros((0, 3)))  # what face_energy reads: material, p
    f = lambda xs, nb, r: face_energy(xs, nb, r, params, terms)  # noqa: E731
    if not grad:
        return jnp.dot(w, jax.vmap(f)(xe, has_nb, rest))
    e, ge = jax.vmap(jax.value_and_grad(f))(xe, has_nb, rest)
    return jnp.dot(w, e), ge * w[:, None, None]


@partial(jax.jit, static_argnames=("terms", "grad"))
def _finish(x_flat, params: ShellParams, topo: Topology, rest, parts, terms: Terms, grad: bool):
    """Sum the blocks' energies (and scatter their gradients), adding gravity and the load."""
    X = x_flat.reshape(-1, 3)
    n = X.shape[0]

    def vertical(X):  # gravity and the extra load: linear in the heights
        e = jnp.zeros((), X.dtype)
        if terms.gravity:
            dA = rest.dA if rest is not None else _face_rest(params.V_rest[topo.F], None, False).dA
            mat = params.material
            e = e + gravity_energy(X[:, 1], vertex_areas(dA, topo.F, n), mat.rho, mat.h, params.g)
        if params.load is not None:
            e = e + jnp.dot(params.load, X[:, 1])
        return e

    if not grad:
        return sum(parts) + vertical(X)
    idx = topo.stencil if terms.bending else topo.F
    G = jnp.concatenate([g for _, g in parts])[:idx.shape[0]]
    Ev, gv = jax.value_and_grad(vertical)(X)
    g = jax.ops.segment_sum(G.reshape(-1, 3), idx.reshape(-1), num_segments=n) + gv
    return sum(e for e, _ in parts) + Ev, g.reshape(-1)


def _blocked(x_flat, params, topo, terms, rest, grad, block):
    kterms = Terms(terms.bending, terms.pressure, False)  # gravity is added by _finish: one kernel fewer
    parts = [_kernel(f, params.material, params.p, kterms, grad)
             for f in _cut(x_flat, params.V_rest, topo, rest, terms.bending, block)]
    return _finish(x_flat, params, topo, rest, parts, terms, grad)


def energy_blocked(x_flat, params: ShellParams, topo: Topology, terms: Terms, rest: FaceRest | None = None,
                   block: int = BLOCK):
    """:func:`~flexmold_jax.energy.total_energy` (same arguments), J, in blocks of ``block`` faces."""
    return _blocked(x_flat, params, topo, terms, rest, False, block)


def energy_and_gradient_blocked(x_flat, params: ShellParams, topo: Topology, terms: Terms,
                                rest: FaceRest | None = None, block: int = BLOCK):
    """(total energy, J; its gradient (3n,), N) in blocks of ``block`` faces.

    Args:
        x_flat: (3n,) positions, m.
        rest: optionally the precomputed rest data of ``params.V_rest`` (:func:`rest_geometry_blocked`);
            None computes it inside the kernels, so that the rest shape may be differentiated.
    """
    return _blocked(x_flat, params, topo, terms, rest, True, block)


@partial(jax.jit, static_argnames="bending")
def _rest_kernel(Vs, has_nb, bending):
    return _face_rest(Vs, has_nb, bending)


@partial(jax.jit, static_argnames="m")
def _join(blocks, m):
    return FaceRest(*[jnp.concatenate(a)[:m] for a in zip(*blocks)])


def rest_geometry_blocked(topo: Topology, V_rest, block: int = BLOCK) -> FaceRest:
    """:func:`~flexmold_jax.energy.shell.rest_geometry` (same values) in blocks of ``block`` faces."""
    blocks = _cut(V_rest.reshape(-1), V_rest, topo, None, True, block)
    return _join([_rest_kernel(f[3], f[1], True) for f in blocks], topo.F.shape[0])
