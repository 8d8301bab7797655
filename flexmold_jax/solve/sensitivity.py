"""The sensitivity matrix of the equilibrium (paper Eq. 15).

``S = d x_free / d x_design = -H_ff^{-1} H_fd`` at a converged equilibrium, with
the exact Hessian. One factorisation of ``H_ff`` (cached from the solve's
stability check) serves all ``3 |design|`` right-hand sides. For a scalar
objective ``D(x)`` the gradient with respect to the design is
``dD/dx_d = dD/dx_d|_direct + S^T dD/dx_f``; ``jax.grad`` through
:func:`~flexmold_jax.solve_equilibrium` gives the same with one adjoint solve.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .solution import Solution

__all__ = ["sensitivity_matrix", "design_dofs"]


def design_dofs(pinned: np.ndarray, design=None) -> np.ndarray:
    """Flat DOF indices of the design vertices (default: every pinned vertex)."""
    idx = np.nonzero(pinned)[0] if design is None else np.asarray(design)
    if idx.dtype == bool:
        idx = np.nonzero(idx)[0]
    if not np.all(pinned[idx]):
        raise ValueError("design vertices must be pinned vertices of the solution")
    return (3 * idx[:, None] + np.arange(3)).ravel()


def sensitivity_matrix(solution: Solution, design=None) -> np.ndarray:
    """Dense S (n_free_dof, n_design_dof): how the free DOFs move per unit design motion.

    Args:
        solution: a converged :class:`Solution` (from :func:`~flexmold_jax.solve_equilibrium`).
        design: vertex indices or a bool mask of design vertices (pinned; default all pinned).

    Returns:
        S with rows in the order of the free flat DOFs (``~pinned`` repeated 3x)
        and columns in the order of :func:`design_dofs`.
    """
    if not solution.converged or solution.context is None:
        raise ValueError(f"need a converged solution with context, found {solution.status.name}")
    ctx = solution.context
    ctx.check_stability()
    d = design_dofs(ctx.pinned, design)
    B = ctx.full_hessian()[ctx.free_dofs][:, d].toarray()
    return np.asarray(ctx.solve(-jnp.asarray(B)))
