"""Exact sparse Hessian assembled from per-element Hessians.

Each element (a face with its bending stencil) contributes a dense
(3k, 3k) block, k = 6 with bending, 3 without. The sparsity pattern (the union
of the element stencils) and the map from every element entry to its slot in
the pattern are computed once per mesh with numpy (:class:`HessianPattern`);
assembly is then one ``segment_sum``.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp

from ..mesh import Mesh, MeshCache
from .shell import ShellParams, Terms, Topology, element_positions, face_energy, rest_geometry

__all__ = ["HessianPattern", "hessian_pattern", "element_hessians", "assemble", "project_psd", "PATTERN_CACHE"]


@dataclass(frozen=True, eq=False)
class HessianPattern:
    """COO pattern of the (3n, 3n) Hessian, sorted by (row, col), both triangles.

    Attributes:
        n_dof: 3n.
        rows, cols: (nnz,) int32.
        scatter: (m * (3k)^2,) int32 slot in the pattern of each element entry
            (element-major, row-major within the element block).
    """

    n_dof: int
    rows: np.ndarray
    cols: np.ndarray
    scatter: np.ndarray

    @property
    def nnz(self) -> int:
        return self.rows.size

    def to_scipy(self, vals) -> sp.csr_matrix:
        """(nnz,) values -> scipy CSR matrix (3n, 3n)."""
        return sp.csr_matrix((np.asarray(vals), (self.rows, self.cols)), shape=(self.n_dof, self.n_dof))


PATTERN_CACHE = MeshCache("Hessian patterns")
"""The :class:`HessianPattern` of each mesh, per bending flag (key ``("hessian_pattern", bending)``);
``PATTERN_CACHE.clear()`` drops them."""


def hessian_pattern(mesh: Mesh, bending: bool = True) -> HessianPattern:
    """The pattern for ``mesh`` (built once per mesh and bending flag, cached in :data:`PATTERN_CACHE`)."""
    return PATTERN_CACHE.get(mesh, ("hessian_pattern", bool(bending)), lambda: _build_pattern(mesh, bending))


def _build_pattern(mesh: Mesh, bending: bool) -> HessianPattern:
    idx = mesh.stencil if bending else mesh.F
    dofs = (3 * idx[:, :, None] + np.arange(3)).reshape(idx.shape[0], -1).astype(np.int64)  # (m, 3k)
    n_dof = 3 * mesh.n_vertices
    keys = (dofs[:, :, None] * n_dof + dofs[:, None, :]).ravel()
    uniq, inverse = np.unique(keys, return_inverse=True)
    return HessianPattern(n_dof, (uniq // n_dof).astype(np.int32),
                          (uniq % n_dof).astype(np.int32), inverse.astype(np.int32))


def project_psd(H):
    """Clamp negative eigenvalues of a symmetric (d, d) block to zero."""
    w, Q = jnp.linalg.eigh(H)
    return (Q * jnp.maximum(w, 0.0)) @ Q.T


@partial(jax.jit, static_argnames=("terms", "project", "batch_size"))
def element_hessians(x_flat, params: ShellParams, topo: Topology, terms: Terms,
                     project: bool = False, batch_size: int = 256):
    """Per-element Hessians (m, 3k, 3k), J/m^2, optionally projected to PSD.

    Gravity is linear and adds nothing. Evaluated with ``lax.map`` over batches
    of vmapped elements, which bounds the peak memory.
    """
    rest = rest_geometry(topo, params.V_rest)
    xe = element_positions(x_flat, topo, terms)  # (m, k, 3)
    m, k = xe.shape[0], xe.shape[1]

    def one(args):
        xs, nb, r = args
        H = jax.hessian(lambda y: face_energy(y.reshape(k, 3), nb, r, params, terms))(xs.reshape(-1))
        return project_psd(H) if project else H

    return jax.lax.map(one, (xe, topo.has_nb, rest), batch_size=min(batch_size, m))


@partial(jax.jit, static_argnames="nnz")
def assemble(H_elem, scatter, nnz: int):
    """Sum (m, d, d) element blocks into the (nnz,) values of a pattern."""
    return jax.ops.segment_sum(H_elem.reshape(-1), scatter, num_segments=nnz)
