"""Sparse linear solves on the free-DOF block of the Hessian.

Matrices are symmetric, given as the upper triangle in COO form
``(Ai, Aj, Ax)`` with ``Ai <= Aj`` (int32 indices, float64 values):

* ``"cholmod"``: sparse Cholesky through sparsax (CHOLMOD as an XLA custom
  call; the symbolic analysis is cached per pattern, so a Newton loop pays only
  numeric refactorisation, and unchanged values are not refactored at all).
* ``"klu"``: sparse LU through sparsax (KLU), for indefinite or singular-ish systems.
* ``"scipy"``: ``scipy.sparse.linalg.splu``, the last-resort fallback.
* ``"cg"``: matrix-free Jacobi-preconditioned conjugate gradients in pure JAX
  (runs on GPUs; only for positive definite matrices).

:func:`solve_spd` tries Cholesky and reports :class:`NotPositiveDefinite`
instead of raising an opaque runtime error.
"""
from __future__ import annotations

import os
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import sparsax

__all__ = ["METHODS", "NotPositiveDefinite", "solve_spd", "solve_general", "solve_pinned", "unit_columns",
           "symmetric_matvec", "cg_solve", "full_from_upper", "cholmod_solve", "klu_solve", "BLAS_THREADS",
           "blas_threads_from_env", "set_blas_threads", "clear_factor_cache"]

METHODS = ("cholmod", "klu", "scipy", "cg")


def blas_threads_from_env(environ=None) -> int:
    """``FLEXMOLD_BLAS_THREADS`` as a thread count (default 1); ValueError naming the variable for
    anything but a whole number >= 1 (the ``flexmold`` command refuses such a value)."""
    text = (os.environ if environ is None else environ).get("FLEXMOLD_BLAS_THREADS", "1").strip()
    if not (text.isdigit() and int(text) >= 1):
        raise ValueError(f"FLEXMOLD_BLAS_THREADS must be a whole number >= 1, found {text!r}")
    return int(text)


try:
    BLAS_THREADS = blas_threads_from_env()
except ValueError:  # importing never fails on it: the library then keeps one thread
    BLAS_THREADS = 1
"""Threads of sparsax's bundled OpenBLAS set on import (``FLEXMOLD_BLAS_THREADS``, default 1; 1 where
the variable is not a whole number >= 1)."""


def set_blas_threads(n: int) -> int:
    """Limit the OpenBLAS bundled with sparsax (CHOLMOD's BLAS) to ``n`` threads, process-wide.

    Returns how many BLAS libraries of sparsax were found and set (0 where sparsax
    links no OpenBLAS of its own, e.g. a build against a system BLAS).
    """
    if n < 1:
        raise ValueError(f"BLAS threads must be at least 1, found {n}")
    from threadpoolctl import ThreadpoolController
    libs = [c for c in ThreadpoolController().lib_controllers
            if c.internal_api == "openblas" and "sparsax" in os.path.basename(os.path.dirname(c.filepath))]
    for c in libs:
        c.set_num_threads(n)
    return len(libs)


set_blas_threads(BLAS_THREADS)


def clear_factor_cache() -> None:
    """Free what sparsax keeps between solves: the symbolic analysis of every sparsity pattern seen
    and up to 8 numeric factors per pattern (a documented cache of sparsax's). A process that
    solves on many meshes, such as a resolution study, otherwise keeps them all (13 GB after
    twenty meshes of 5,000 to 27,000 vertices); the next solve of a pattern recomputes them."""
    sparsax.clear_cache()


class NotPositiveDefinite(ArithmeticError):
    """The matrix handed to a Cholesky (or CG) solve is not positive definite."""


cholmod_solve = jax.jit(sparsax.solve)
"""``cholmod_solve(Ai, Aj, Ax, b)``: A^-1 b by sparse Cholesky, A symmetric positive definite from its
upper-triangle COO; jitted and differentiable in b (no definiteness check: see :func:`solve_spd`)."""
klu_solve = jax.jit(sparsax.lu_solve)
"""``klu_solve(Ai, Aj, Ax, b)``: A^-1 b by sparse LU (KLU), A given as full COO (:func:`full_from_upper`);
jitted and differentiable in b."""


def full_from_upper(Ai, Aj, Ax):
    """Upper-triangle COO -> full symmetric COO (off-diagonal entries mirrored), numpy."""
    Ai, Aj, Ax = np.asarray(Ai), np.asarray(Aj), np.asarray(Ax)
    off = Ai != Aj
    return np.concatenate([Ai, Aj[off]]), np.concatenate([Aj, Ai[off]]), np.concatenate([Ax, Ax[off]])


def symmetric_matvec(Ai, Aj, Ax, x):
    """y = A x for symmetric A given by its upper triangle (jit-able)."""
    n = x.shape[0]
    off = jnp.where(Ai != Aj, Ax, 0.0)
    return (jax.ops.segment_sum(Ax * x[Aj], Ai, num_segments=n)
            + jax.ops.segment_sum(off * x[Ai], Aj, num_segments=n))


@partial(jax.jit, static_argnames=("maxiter",))
def cg_solve(Ai, Aj, Ax, b, tol=1e-12, maxiter=20000):
    """Jacobi-preconditioned CG; returns (x, relative residual |b - A x| / |b|)."""
    n = b.shape[0]
    diag = jax.ops.segment_sum(jnp.where(Ai == Aj, Ax, 0.0), Ai, num_segments=n)
    inv_d = jnp.where(diag > 0, 1.0 / jnp.where(diag > 0, diag, 1.0), 1.0)
    A = lambda v: symmetric_matvec(Ai, Aj, Ax, v)
    x, _ = jax.scipy.sparse.linalg.cg(A, b, tol=tol, maxiter=maxiter, M=lambda v: inv_d * v)
    rel = jnp.linalg.norm(b - A(x)) / jnp.maximum(jnp.linalg.norm(b), 1e-300)
    return x, rel


def solve_spd(Ai, Aj, Ax, b, method: str = "cholmod"):
    """Solve A x = b for symmetric positive definite A (upper-triangle COO).

    Args:
        Ai, Aj: (nnz,) int32 upper-triangle indices; Ax: (nnz,) float64 values.
        b: (n,) or (n, k) right-hand side(s).
        method: "cholmod" (default), "cg", or "klu"/"scipy" (which do not check
            definiteness).

    Raises:
        NotPositiveDefinite: Cholesky broke down, or CG did not converge.
    """
    if method == "cholmod":
        try:
            x = cholmod_solve(Ai, Aj, Ax, b)
            x.block_until_ready()
        except Exception as err:  # XLA runtime error from the custom call
            if "positive definite" in str(err):
                raise NotPositiveDefinite(str(err).splitlines()[0]) from None
            raise
        return x
    if method == "cg":
        if jnp.ndim(b) != 1:
            return jnp.stack([solve_spd(Ai, Aj, Ax, bi, "cg") for bi in jnp.moveaxis(b, -1, 0)], -1)
        x, rel = cg_solve(Ai, Aj, Ax, b)
        if not bool(rel < 1e-8) or not bool(jnp.all(jnp.isfinite(x))):
            raise NotPositiveDefinite(f"CG did not converge (relative residual {float(rel):.2e})")
        return x
    return solve_general(Ai, Aj, Ax, b, method)


def solve_general(Ai, Aj, Ax, b, method: str = "klu"):
    """Solve A x = b for symmetric, possibly indefinite A by LU ("klu" or "scipy")."""
    if method == "klu":
        try:
            x = klu_solve(*full_from_upper(Ai, Aj, Ax), b)
            x.block_until_ready()
            return x
        except Exception as err:
            if "singular" not in str(err).lower():
                raise
            method = "scipy"  # KLU refused: let SuperLU have a go
    if method == "scipy":
        r, c, v = (np.asarray(a) for a in full_from_upper(Ai, Aj, Ax))
        n = int(np.asarray(b).shape[0])
        A = sp.csc_matrix((v, (r, c)), shape=(n, n))
        return jnp.asarray(spla.splu(A).solve(np.array(b, dtype=np.float64)))
    raise ValueError(f"unknown linear solver {method!r}; choose one of {METHODS}")


def unit_columns(n: int, rows) -> np.ndarray:
    """(n, k) E: the unit columns of the k DOFs ``rows`` (E[rows[j], j] = 1)."""
    E = np.zeros((n, len(rows)))
    E[rows, np.arange(len(rows))] = 1.0
    return E


def solve_pinned(solve, b, rows, Y=None):
    """Solve A x = b with the DOFs ``rows`` held at zero, from solves with A alone.

    x solves the system of A restricted to the other DOFs (its right-hand side b there) and
    x[rows] = 0: with z = A^-1 b and Y = A^-1 E (E the unit columns of ``rows``),
    x = z - Y (Y[rows])^-1 z[rows] (the capacitance form: A x = b + E mu, mu chosen so that
    x[rows] = 0; b[rows] is therefore irrelevant). Costs one solve per row in ``rows`` (or none
    with Y given) and one for b, where a new factorisation of the restricted system costs one
    factorisation.

    Args:
        solve: B (n,) or (n, k) -> A^-1 B, numpy (e.g. a carried Cholesky factor).
        b: (n,) right-hand side.
        rows: (k,) int, the DOFs held at zero.
        Y: (n, k) A^-1 E if already known.
    """
    rows = np.asarray(rows)
    Y = solve(unit_columns(b.shape[0], rows)) if Y is None else Y
    z = solve(b)
    x = z - Y @ np.linalg.solve(Y[rows], z[rows])
    x[rows] = 0.0  # (round-off)
    return x
