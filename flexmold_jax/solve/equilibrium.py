"""``solve_equilibrium``: the static equilibrium and its implicit derivatives (paper Eq. 14-15).

At a converged equilibrium the free gradient vanishes, ``g_f(x_f, x_p, theta) = 0``,
with ``x_p`` the pinned (design) positions and ``theta`` the parameters (p, g,
material, rest shape). The implicit function theorem gives the tangent

    H_ff dx_f = -(dg_f/dx_p dx_p + dg_f/dtheta dtheta),

solved with the *exact* Hessian ``H_ff`` at the solution (not the projected one
Newton may have used). It is implemented as a ``jax.custom_jvp`` whose linear
solve is a ``jax.lax.custom_linear_solve(..., symmetric=True)``, so JAX derives
reverse mode by transposition: ``jax.grad``, ``jax.vjp``, ``jax.jvp``,
``jax.jacfwd`` and ``jax.jacrev`` all work, each costing one back-substitution
per right-hand side with the factorisation computed once at the solution
(sparsax keeps the numeric factor for unchanged values).

``solve_equilibrium`` is a host-side driver (a Python Newton loop over jitted
kernels): call it, and differentiate it, outside ``jax.jit``. The free rows of
``V_init`` are only a starting guess: their derivative is zero. Contact sets and
pinned masks are discrete and held fixed under differentiation.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, replace
from functools import cached_property, partial

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
from jax.custom_derivatives import SymbolicZero

from ..energy.api import flat_positions, hessian_values, shell_params, topology
from ..energy.blocked import energy_and_gradient_blocked
from ..energy.shell import ShellParams, Terms, terms_for
from ..energy.hessian import hessian_pattern
from ..material import Material
from ..mesh import Mesh
from .linear import NotPositiveDefinite, cholmod_solve, full_from_upper, klu_solve, solve_spd, symmetric_matvec
from .newton import FactorReuse, NewtonOptions, newton_solve, newton_system, system_hessian
from .solution import EquilibriumError, Solution

__all__ = ["solve_equilibrium", "EquilibriumContext"]


@dataclass(frozen=True, eq=False)
class EquilibriumContext:
    """Static data of one equilibrium problem (mesh, terms, pinned set) and its kernels' inputs.

    What is derived from it at the solution is computed on first use and then kept on the
    context (``functools.cached_property``): :attr:`hessian` (the exact free Hessian),
    :attr:`stable` (whether it is positive definite) and :attr:`hessian_full` (its mirrored COO
    for LU). A context belongs to one solution, so these never go stale.
    """

    mesh: Mesh
    terms: Terms
    pinned: np.ndarray  # (n,) bool
    params: ShellParams  # concrete parameters of the solve
    x: np.ndarray  # (3n,) concrete solution

    @property
    def pin_dofs(self) -> np.ndarray:
        return np.nonzero(np.repeat(self.pinned, 3))[0]

    @property
    def free_dofs(self) -> np.ndarray:
        return np.nonzero(~np.repeat(self.pinned, 3))[0]

    @cached_property
    def hessian(self) -> tuple:
        """Exact free-free Hessian at the solution: (Ai, Aj, Ax) upper-triangle COO (device arrays).

        The system (pattern and scatter map) is the one the Newton solve of this pinned set
        built with ``system="free"`` (cached per mesh), so it is not rebuilt here."""
        sys, src, dst, Ai, Aj = self._free_system()
        if sys.free.size != self.free_dofs.size:
            raise ValueError("a free vertex that is in no element has no stiffness: pin it")
        Ax = system_hessian(jnp.asarray(self.x), self.params, topology(self.mesh), src, dst, self.terms,
                            False, sys.sel.size)
        return Ai, Aj, Ax

    def free_hessian(self):
        """:attr:`hessian`: (Ai, Aj, Ax) of the exact free-free Hessian at the solution."""
        return self.hessian

    def full_hessian(self) -> sp.csr_matrix:
        """Exact Hessian of every DOF (3n, 3n) at the solution, scipy CSR, N/m (not cached)."""
        pat = hessian_pattern(self.mesh, self.terms.bending)
        return pat.to_scipy(hessian_values(jnp.asarray(self.x), self.params, topology(self.mesh),
                                           jnp.asarray(pat.scatter), self.terms, False, pat.nnz))

    def _free_system(self):
        """(FreeSystem, src, dst, Ai, Aj) of this pinned set, as Newton's ``system="free"`` (cached per mesh)."""
        pat = hessian_pattern(self.mesh, self.terms.bending)
        return newton_system(self.mesh, pat, self.terms.bending, np.repeat(self.pinned, 3), "free")

    @cached_property
    def stable(self) -> bool:
        """Whether the exact free Hessian is positive definite (factored once; the factor stays in
        sparsax's cache for the derivative solves)."""
        Ai, Aj, Ax = self.hessian
        try:
            solve_spd(Ai, Aj, Ax, jnp.ones(int(self.free_dofs.size)))
            return True
        except NotPositiveDefinite:
            return False

    def check_stability(self) -> bool:
        """:attr:`stable`: factor the exact free Hessian once (the factor stays cached for derivatives)."""
        return self.stable

    @cached_property
    def hessian_full(self) -> tuple:
        """The exact free Hessian as mirrored (full) COO for KLU, built on the host once."""
        return full_from_upper(*self.hessian)

    def carry(self, reuse: FactorReuse) -> bool:
        """Make the exact free Hessian at this solution the carried factor of ``reuse`` (when it
        is positive definite; its factor is then cached already, or made once here), so that the
        chord steps of a nearby solve on this pinned set (``solve_equilibrium(..., reuse=reuse)``)
        start from it. Returns whether it was carried."""
        if not self.check_stability():
            return False
        sys = self._free_system()[0]
        reuse.carry(self.hessian[2], sys, np.zeros(sys.free.size, bool))
        return True

    def solve(self, b):
        """H_ff^{-1} b with the exact Hessian: Cholesky if stable, else LU (traceable in b)."""
        Ai, Aj, Ax = self.hessian
        if self.stable:
            return cholmod_solve(Ai, Aj, Ax, b)
        return klu_solve(*self.hessian_full, b)

    def matvec(self, v):
        """H_ff v with the exact Hessian (traceable in v)."""
        Ai, Aj, Ax = self.hessian
        return symmetric_matvec(Ai, Aj, Ax, v)


def _free_residual(x_free, x_pin, params, topo, free, pin, terms):
    """Free part of the energy gradient at the positions assembled from (x_free, x_pin), N (the
    gradient in blocks of faces: its tangents compile once for every mesh)."""
    return energy_and_gradient_blocked(_assemble(x_free, x_pin, free, pin), params, topo, terms)[1][free]


@jax.jit
def _assemble(x_free, x_pin, free, pin):
    n3 = free.shape[0] + pin.shape[0]
    return (jnp.zeros(n3, x_free.dtype).at[free].set(x_free, unique_indices=True)
            .at[pin].set(x_pin, unique_indices=True))


def _is_tracer(v) -> bool:
    return isinstance(v, jax.core.Tracer)


def _concrete(tree):
    """Concrete numpy/JAX values of a pytree that may hold (eager) autodiff tracers."""
    try:
        return jax.tree_util.tree_map(lambda v: jnp.asarray(np.asarray(jax.lax.stop_gradient(v))), tree)
    except (jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError) as err:
        raise TypeError("solve_equilibrium is a host-side driver: call it (and differentiate it) outside "
                        "jax.jit / vmap; jax.grad, jax.jvp, jacfwd and jacrev work directly.") from err


def solve_equilibrium(mesh: Mesh, material: Material, V_init, pinned, p=0.0, g=9.81, *,
                      bending: bool = True, V_rest=None, load=None, check_stability: bool = False,
                      reuse: FactorReuse | None = None, **options) -> Solution:
    """Static equilibrium of the shell with pinned vertices (Dirichlet, no slip), differentiable.

    Args:
        mesh: membrane mesh.
        material: :class:`~flexmold_jax.Material` (its fields may be differentiated).
        V_init: (n, 3) start positions, m; the pinned rows are the prescribed
            (design) positions and may be differentiated; the free rows are a
            starting guess only.
        pinned: (n,) bool mask of pinned vertices (or an index array).
        p: pressure, Pa (p < 0: suction toward -y for +y faces).
        g: gravity, m/s^2 (acting along -y).
        bending: include bending (False: membrane-only ablation).
        V_rest: (n, 3) rest positions, m (default ``mesh.V_rest``; may be differentiated).
        load: optional (n,) extra downward vertex loads, N (e.g. a cast panel's weight).
        check_stability: factor the exact Hessian at the solution and report
            ``Solution.stable`` (always done when derivatives are taken).
        reuse: a :class:`~flexmold_jax.solve.FactorReuse` shared by a sequence of nearby
            solves on one pinned set (chord steps with its carried factor; the stopping
            test, and so the equilibrium, is unchanged; derivatives are unaffected).
        **options: :class:`~flexmold_jax.solve.NewtonOptions` fields (tol, max_iter,
            ramp, linear_solver, hessian, progress, throw, ...).

    Returns:
        :class:`~flexmold_jax.solve.Solution` with ``.x`` (n, 3): a numpy array, or
        a JAX value carrying derivatives when any input is being differentiated.
        A non-converged solve is never silent: its status names the failure, a
        ``RuntimeWarning`` is issued, ``throw=True`` raises, and taking a
        derivative of it raises :class:`~flexmold_jax.solve.EquilibriumError`.
    """
    opts = NewtonOptions(**options)
    n = mesh.n_vertices
    pinned = _pinned_mask(pinned, n)
    V_rest = mesh.V_rest if V_rest is None else V_rest
    x0 = flat_positions(mesh, V_init)
    params = shell_params(mesh, material, p, g, V_rest, load)
    terms = terms_for(params.material, p, g, bending)
    traced = any(_is_tracer(v) for v in jax.tree_util.tree_leaves((x0, params)))
    pin = np.nonzero(np.repeat(pinned, 3))[0]
    x0_c = _concrete(x0)
    holder = {}

    def forward(x_pin, prm):
        x_start = x0_c.at[pin].set(x_pin)
        sol = newton_solve(mesh, prm, terms, x_start, pinned, opts, reuse)
        ctx = EquilibriumContext(mesh, terms, pinned, prm, np.asarray(sol.x).reshape(-1))
        if sol.converged and (check_stability or traced):
            sol = replace(sol, stable=ctx.check_stability())
        holder["solution"] = replace(sol, context=ctx)
        return holder["solution"]

    if not traced:
        sol = forward(x0_c[pin], params)
    else:
        x = _differentiable_equilibrium(forward)(x0[pin], params)
        sol = replace(holder["solution"], x=x.reshape(n, 3))
    if not sol.converged:
        if opts.throw:
            raise EquilibriumError(sol)
        warnings.warn(f"solve_equilibrium: {sol.status.name}: {sol.status.message}", RuntimeWarning,
                      stacklevel=2)
    return sol


def _pinned_mask(pinned, n) -> np.ndarray:
    pinned = np.asarray(pinned)
    if pinned.dtype != bool:
        if pinned.ndim != 1 or (pinned.size and (pinned.min() < 0 or pinned.max() >= n)):
            raise ValueError(f"pinned must be a bool mask of shape ({n},) or indices in [0, {n - 1}]")
        mask = np.zeros(n, bool)
        mask[pinned.astype(np.int64)] = True
        pinned = mask
    if pinned.shape != (n,):
        raise ValueError(f"pinned must be a bool mask of shape ({n},), found {pinned.shape}")
    return pinned


def _differentiable_equilibrium(forward):
    """custom_jvp wrapper: (x_pin (3k,), params) -> x (3n,) with implicit tangents."""

    @jax.custom_jvp
    def equilibrium(x_pin, params):
        sol = forward(*_concrete((x_pin, params)))
        return jnp.asarray(sol.x).reshape(-1)

    @partial(equilibrium.defjvp, symbolic_zeros=True)
    def _jvp(primals, tangents):
        x_pin, params = _concrete(primals)
        sol = forward(x_pin, params)
        if not sol.converged:
            raise EquilibriumError(sol)  # a derivative of an unconverged state would be meaningless
        ctx = sol.context
        x = jnp.asarray(ctx.x)
        free, pin = jnp.asarray(ctx.free_dofs), jnp.asarray(ctx.pin_dofs)
        flat, treedef = jax.tree_util.tree_flatten((x_pin, params))
        tflat = jax.tree_util.tree_leaves(tangents, is_leaf=lambda t: isinstance(t, SymbolicZero))
        active = [i for i, t in enumerate(tflat) if not isinstance(t, SymbolicZero)]
        if not active:
            return x, jnp.zeros_like(x)
        topo = topology(ctx.mesh)

        def residual(*vals):
            leaves = list(flat)
            for i, v in zip(active, vals):
                leaves[i] = v
            xp, prm = jax.tree_util.tree_unflatten(treedef, leaves)
            return _free_residual(x[free], xp, prm, topo, free, pin, ctx.terms)

        _, dg = jax.jvp(residual, [flat[i] for i in active], [tflat[i] for i in active])
        dx_free = jax.lax.custom_linear_solve(ctx.matvec, -dg, lambda _, b: ctx.solve(b), symmetric=True)
        dx_pin = tflat[0] if 0 in active else jnp.zeros(pin.shape[0])
        dx = (jnp.zeros_like(x).at[free].set(dx_free, unique_indices=True)
              .at[pin].set(dx_pin, unique_indices=True))
        return x, dx

    return equilibrium
