"""Static equilibrium by Newton's method (paper Eq. 3, 12) on the free DOFs.

Pinned vertices are Dirichlet: they keep their ``V_init`` positions. Each
iteration assembles the exact sparse Hessian of the free block, solves with
sparse Cholesky (falling back to the PSD-projected Hessian, then to a diagonal
shift when the step is not a descent direction or Cholesky breaks down), and
backtracks along the step with an Armijo test. The pressure can be ramped:
``ramp="auto"`` applies the full load and bisects the load step only when a step
fails; an integer ramps in that many equal steps.
"""
from __future__ import annotations

import copy
import time
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import sparsax

from ..energy.api import topology
from ..energy.element_hessian import element_hessians_blocked
from ..energy.hessian import HessianPattern, hessian_pattern
from ..energy.blocked import energy_and_gradient_blocked, energy_blocked, rest_geometry_blocked
from ..energy.shell import ShellParams, Terms, total_energy
from ..mesh import Mesh, MeshCache
from .linear import NotPositiveDefinite, solve_general, solve_pinned, solve_spd, unit_columns
from .solution import Solution, Status

__all__ = ["newton_solve", "FreeSystem", "free_system", "NewtonOptions", "FactorReuse", "NewtonProblem",
           "newton_system", "system_hessian", "packed_scatter", "fused_value_and_grad", "FUSED_MIN_FACES",
           "SYSTEM_CACHE"]

FUSED_MIN_FACES = 10_000
"""Meshes with at least this many faces evaluate energy and gradient with the fused program under
``NewtonOptions(energy_program="auto")``; smaller ones with the blocked one."""


@dataclass(frozen=True)
class NewtonOptions:
    """Options of :func:`~flexmold_jax.solve_equilibrium` (all keyword arguments there).

    Attributes:
        tol: stop when max |free gradient| < tol, N.
        step_tol: stop (as stagnated) when the accepted step is below this, m.
        max_iter: Newton iterations per load step.
        ramp: "auto", "none" or an int number of equal pressure steps.
        max_bisections: load-step halvings allowed with ramp="auto".
        linear_solver: "cholmod", "cg", "klu" or "scipy".
        system: which matrix is factored. "free" (default): the free-DOF block
            alone, the smallest system (one symbolic analysis per pinned set,
            cached by sparsax per sparsity pattern). "dirichlet": every DOF of
            the mesh, pinned rows replaced by scaled identity rows, so that any
            pinned set of the mesh shares one pattern and one symbolic analysis
            (what the contact loop of :func:`~flexmold_jax.deflate` uses, where
            every contact event changes the pinned set).
        hessian: "exact" (projected only as a fallback) or "projected" (always).
        energy_program: how Newton evaluates energy and gradient together. "blocked": in blocks
            of faces (:func:`~flexmold_jax.energy.blocked.energy_and_gradient_blocked`), kernels
            compiled once for every mesh, so a new mesh compiles only small programs (~0.2 s),
            but about twice as slow warm. "fused": one program per mesh
            (:func:`fused_value_and_grad`), compiled per mesh (~1 s on 2 cores) and faster warm
            (on the 16168-face default machine mesh 6.6 against 15.1 ms per evaluation).
            "auto" (default): "fused" for meshes of at least :data:`FUSED_MIN_FACES` faces, where
            a deflation's ~900 evaluations repay the compilation many times, else "blocked"
            (tests and coarse demos solve a small mesh a few dozen times). The two agree to
            round-off (the order of the sums), not bit for bit. The energy-only evaluations of
            the line search are always blocked.
        armijo: sufficient-decrease constant.
        progress: show a tqdm bar over Newton iterations.
        throw: raise :class:`EquilibriumError` instead of returning a failed status.
    """

    tol: float = 1e-9
    step_tol: float = 1e-15
    max_iter: int = 60
    ramp: object = "auto"
    max_bisections: int = 8
    linear_solver: str = "cholmod"
    system: str = "free"
    hessian: str = "exact"
    energy_program: str = "auto"
    armijo: float = 1e-4
    progress: bool = False
    throw: bool = False

    def __post_init__(self):
        if not (self.tol > 0 and self.step_tol >= 0 and self.max_iter >= 1):
            raise ValueError(f"need tol > 0, step_tol >= 0, max_iter >= 1; found {self.tol}, "
                             f"{self.step_tol}, {self.max_iter}")
        if not (self.ramp in ("auto", "none") or (isinstance(self.ramp, int) and self.ramp >= 1)):
            raise ValueError(f"ramp must be 'auto', 'none' or a positive int, found {self.ramp!r}")
        if self.linear_solver not in ("cholmod", "cg", "klu", "scipy"):
            raise ValueError(f"unknown linear_solver {self.linear_solver!r}")
        if self.system not in ("free", "dirichlet"):
            raise ValueError(f"system must be 'free' or 'dirichlet', found {self.system!r}")
        if self.hessian not in ("exact", "projected"):
            raise ValueError(f"hessian must be 'exact' or 'projected', found {self.hessian!r}")
        if self.energy_program not in ("auto", "blocked", "fused"):
            raise ValueError(f"energy_program must be 'auto', 'blocked' or 'fused', found {self.energy_program!r}")

    def fused(self, mesh: Mesh) -> bool:
        """Whether energy and gradient on ``mesh`` use the fused program (see ``energy_program``)."""
        if self.energy_program == "auto":
            return mesh.n_faces >= FUSED_MIN_FACES
        return self.energy_program == "fused"


@dataclass(eq=False)
class FactorReuse:
    """A Cholesky factor carried from one Newton solve to the next (chord steps), for a sequence
    of nearby solves on one system, such as the contact loop's small load steps.

    Pass the same instance to successive :func:`newton_solve` calls. A step first tries the
    carried factor (a back-substitution: sparsax keeps the numeric factor of unchanged values).
    It is kept while such steps are accepted in full and shrink the residual by at least
    ``contraction``; otherwise the next step factors the current Hessian, which is then carried.
    The equilibrium is the same (the stopping test is unchanged); only the path differs.

    By default, DOFs pinned after the factor was made (contact events, ``system="dirichlet"``)
    are free in its chord steps and dropped from them, which turns the chord step after a
    contact event into a poor one, and a new factorisation follows. With ``pin_exactly`` they
    are held fixed exactly (:func:`~flexmold_jax.solve.linear.solve_pinned`): one more solve with
    the factor per such DOF, once per factor, while there are at most ``max_pinned`` of them
    (more cost about as much as a new factor). TP4's verification deflation then factors 60
    times instead of 150 (``benchmarks/deflation.py``). The path differs, and on the coarse
    unbanded test mesh a group of vertices then meets the boards one load step later, stuck
    elsewhere on the bullnose (6.5 mm); on the banded default mesh TP1's design came out the same
    to 5e-7 mm. Off by default; ``contact.exact_pins`` turns it on in a machine scene.
    """

    contraction: float = 0.25
    pin_exactly: bool = False
    max_pinned: int = 240
    values: object = None  # (nnz,) system values of the carried factor
    system: object = None  # the FreeSystem they belong to
    pinned: object = None  # (n_sys,) bool: the system rows pinned when it was factored
    fresh: bool = False  # set when the next step must factor anew
    _Y: object = None  # (n_sys, k) the factor's solves A^-1 E for k rows pinned since, by row
    _rows: object = None  # (k,) sorted

    def snapshot(self) -> "FactorReuse":
        """A copy of what is carried now (its arrays are shared: they are replaced, never changed in place)."""
        return copy.copy(self)

    def restore(self, snapshot: "FactorReuse") -> None:
        """Carry again what ``snapshot`` (from :meth:`snapshot`) carried."""
        self.__dict__.update(snapshot.__dict__)

    def carry(self, values, system, pinned):
        """Carry a new factor (of ``values``, made with the system rows ``pinned``)."""
        self.values, self.system, self.pinned, self.fresh = values, system, pinned, False
        self._Y, self._rows = None, np.zeros(0, np.int64)

    def pinned_columns(self, rows, solve):
        """(n_sys, k) A^-1 E_rows for the carried factor A (``solve(B) = A^-1 B``), each column
        solved once per factor; returns (columns, how many were solved now)."""
        missing = np.setdiff1d(rows, self._rows)
        if missing.size:
            Ym = solve(unit_columns(self.pinned.size, missing))
            Y = Ym if self._Y is None else np.concatenate([self._Y, Ym], axis=1)
            order = np.argsort(np.concatenate([self._rows, missing]))
            self._Y, self._rows = Y[:, order], np.concatenate([self._rows, missing])[order]
        Y = self._Y if self._rows.size == rows.size else self._Y[:, np.searchsorted(self._rows, rows)]
        return Y, missing.size


@dataclass(frozen=True, eq=False)
class FreeSystem:
    """The free-free upper triangle of a Hessian pattern.

    Attributes:
        free: (n_free,) free DOF indices into the flat (3n,) vector.
        sel: (nnz_f,) slots of the full pattern that form the free upper triangle.
        Ai, Aj: (nnz_f,) int32 row/col indices in free numbering, Ai <= Aj.
        diag: (n_free,) positions of the diagonal entries within ``sel``.
    """

    free: np.ndarray
    sel: np.ndarray
    Ai: np.ndarray
    Aj: np.ndarray
    diag: np.ndarray


def free_system(pattern: HessianPattern, pinned_dofs: np.ndarray) -> FreeSystem:
    """Restrict ``pattern`` to DOFs that are not pinned ((3n,) bool mask)."""
    free = np.nonzero(~pinned_dofs)[0]
    new = np.full(pattern.n_dof, -1, dtype=np.int64)
    new[free] = np.arange(free.size)
    r, c = new[pattern.rows], new[pattern.cols]
    keep = (r >= 0) & (c >= 0) & (r <= c)
    sel = np.nonzero(keep)[0].astype(np.int32)
    Ai, Aj = r[keep].astype(np.int32), c[keep].astype(np.int32)
    diag = np.nonzero(Ai == Aj)[0]
    if diag.size != free.size:
        raise AssertionError("every free DOF must have a diagonal entry")
    return FreeSystem(free, sel, Ai, Aj, diag[np.argsort(Ai[diag])])


@partial(jax.jit, static_argnums=3)
def fused_value_and_grad(x, params: ShellParams, topo, terms: Terms, rest):
    """(total energy, J; gradient (3n,), N) at flat positions x (3n,) in one program per mesh
    (the arguments of :func:`~flexmold_jax.energy.blocked.energy_and_gradient_blocked`)."""
    return jax.value_and_grad(total_energy)(x, params, topo, terms, rest)


def packed_scatter(pattern: HessianPattern, sel: np.ndarray, stencil_size: int):
    """Where the packed element Hessians land in a system (``sel``: its slots in ``pattern``).

    Returns (src, dst), (nnz_e,) int32 device arrays: the system's values are
    ``segment_sum(H.reshape(-1)[src], dst)`` with ``H`` the (m, d(d+1)/2) upper
    triangles of ``element_hessians_fast(..., packed=True)``, d = 3 * stencil_size.
    Each element pair (a, b) is taken once, from the triangle it maps to.
    """
    d = 3 * stencil_size
    iu = np.triu_indices(d)
    pidx = np.zeros((d, d), np.int64)
    pidx[iu] = np.arange(iu[0].size)
    pidx = np.maximum(pidx, pidx.T).ravel()
    inv = np.full(pattern.nnz, -1, np.int64)
    inv[sel] = np.arange(sel.size)
    slot = inv[pattern.scatter]
    ent = np.nonzero(slot >= 0)[0]
    e, ab = np.divmod(ent, d * d)
    return jnp.asarray((e * iu[0].size + pidx[ab]).astype(np.int32)), jnp.asarray(slot[ent].astype(np.int32))


def _packed_hessians(x, params, topo, terms, project, rest=None):
    """Element upper triangles (m, d(d+1)/2), as a list of blocks of faces (the last one padded;
    a kernel compiled once for every mesh)."""
    return element_hessians_blocked(x, params, topo, terms, project=project, rest=rest, packed=True, join=False)


@partial(jax.jit, static_argnames="nnz")
def _scatter_packed(He, src, dst, nnz):
    """System values from packed element blocks (a list, joined here; recompiled per system size:
    a small program). Rows past the last face (padding) are never read."""
    return jax.ops.segment_sum(jnp.concatenate(He).reshape(-1)[src], dst, num_segments=nnz)


def system_hessian(x, params, topo, src, dst, terms, project, nnz, rest=None):
    """(nnz,) values of a system upper triangle (``src``, ``dst`` from :func:`packed_scatter`)."""
    return _scatter_packed(_packed_hessians(x, params, topo, terms, project, rest), src, dst, nnz)


@partial(jax.jit, static_argnames="nnz")
def _system_values(He, src, dst, keep, diag, unit, nnz):
    """The values Newton factors, from packed element blocks ``He``. Rows of pinned DOFs (only with
    ``system="dirichlet"``) have their off-diagonals zeroed (``keep``) and their diagonal (``unit``
    (n_sys,) mask over the ``diag`` slots) set to the mean |free diagonal|; there the shapes are
    fixed per mesh, so a new pinned set recompiles nothing."""
    Ax = jnp.where(keep, _scatter_packed(He, src, dst, nnz), 0.0)
    d = jnp.abs(Ax[diag])
    n_free = jnp.sum(~unit)
    scale = jnp.where(n_free > 0, jnp.sum(jnp.where(unit, 0.0, d)) / jnp.maximum(n_free, 1), 1.0)
    return Ax.at[diag].set(jnp.where(unit, scale, Ax[diag])), scale


SYSTEM_CACHE = MeshCache("Newton systems")
"""Newton's linear systems of each mesh (key ``("newton_system", bending, mode)``: a dict from the
packed pinned mask to the system, the :data:`SYSTEMS_KEPT` most recent ones with ``mode="free"``);
``SYSTEM_CACHE.clear()`` drops them."""


def newton_system(mesh: Mesh, pattern: HessianPattern, bending: bool, pinned_dofs: np.ndarray, mode: str):
    """The upper-triangle system Newton factors (see ``NewtonOptions.system``), cached in :data:`SYSTEM_CACHE`.

    "dirichlet": every DOF that appears in the pattern (one system per mesh);
    "free": those that are not pinned either (the systems of the last few pinned sets are kept).
    Returns (FreeSystem, src, dst, Ai, Aj): ``src``, ``dst`` from :func:`packed_scatter`, the
    index arrays on the device.
    """
    systems = SYSTEM_CACHE.get(mesh, ("newton_system", bool(bending), mode), dict)
    tag = np.packbits(pinned_dofs).tobytes() if mode == "free" else b""
    if tag not in systems:
        drop = np.ones(pattern.n_dof, bool)  # DOFs in no element have no force and no row
        drop[pattern.rows[pattern.rows == pattern.cols]] = False
        sys = free_system(pattern, drop | pinned_dofs if mode == "free" else drop)
        if len(systems) >= SYSTEMS_KEPT:
            systems.pop(next(iter(systems)))  # the oldest
        systems[tag] = (sys, *packed_scatter(pattern, sys.sel, 6 if bending else 3), jnp.asarray(sys.Ai),
                        jnp.asarray(sys.Aj))
    return systems[tag]


SYSTEMS_KEPT = 4  # free systems cached per mesh (the most recent pinned sets)


class _IndefiniteStep(Exception):
    """Raised inside a load step when the exact Hessian is indefinite and the caller prefers to bisect."""


class NewtonProblem:
    """Jitted kernels bound to one mesh, terms and pinned set (host-side driver state of :func:`newton_solve`).

    Free-DOF vectors live on the host (numpy), and the element Hessians are
    compiled once for every mesh (in blocks of faces, ``element_hessians_blocked``):
    a new pinned set (a contact event) recompiles nothing with ``system="dirichlet"``,
    and only the small scatter program with "free".
    The rest geometry of ``V_rest`` (n, 3) is computed once: nothing is
    differentiated here.
    """

    def __init__(self, mesh: Mesh, terms: Terms, pinned_dofs: np.ndarray, opts: NewtonOptions, V_rest):
        self.topo = topology(mesh)
        self.value_and_grad = fused_value_and_grad if opts.fused(mesh) else energy_and_gradient_blocked
        self.rest = rest_geometry_blocked(self.topo, V_rest)
        self.terms = terms
        self.pattern = hessian_pattern(mesh, terms.bending)
        pinned_dofs = np.asarray(pinned_dofs, bool)
        self.sys, self.src, self.dst, self.Ai, self.Aj = newton_system(mesh, self.pattern, terms.bending, pinned_dofs,
                                                                     opts.system)
        # with system="dirichlet", pinned DOFs keep their rows in the (fixed) pattern
        # with the off-diagonal entries zeroed and a unit-scale diagonal, so a contact
        # event changes values only: no new symbolic analysis, no recompilation
        # (with "free" there are no pinned rows and these masks are trivial)
        free_sys = ~pinned_dofs[self.sys.free]
        self.free_pos = np.nonzero(free_sys)[0]
        self.free = self.sys.free[self.free_pos]  # free DOFs (a DOF in no element has no force)
        self.keep = jnp.asarray(free_sys[self.sys.Ai] & free_sys[self.sys.Aj])
        self.diag = jnp.asarray(self.sys.diag)
        self.pinned_sys = ~free_sys
        self.unit = jnp.asarray(self.pinned_sys)
        self.opts = opts
        self.bar = None
        self.skip_exact = False  # the last exact Hessian was indefinite: go straight to the projected one
        self.bisect_on_indefinite = False  # set by the driver while load bisections are still allowed
        self.t = dict(energy_grad=0.0, hessian=0.0, linear_solve=0.0, line_search=0.0)
        self.stats = dict(factorizations=0, projected=0, shifted=0, lu_fallbacks=0, reused=0, pinned_solves=0)
        self.reuse = None  # a FactorReuse, set by newton_solve
        self.reused = False  # the last step used the carried factor

    def value_grad(self, x, params):
        """(energy J, free gradient (n_free,) N, its inf-norm) at flat positions x (numpy)."""
        t0 = time.perf_counter()
        E, g = self.value_and_grad(x, params, self.topo, self.terms, self.rest)
        gf = np.asarray(g)[self.free]
        r = float(np.max(np.abs(gf))) if gf.size else 0.0
        self.t["energy_grad"] += time.perf_counter() - t0
        return float(E), gf, r

    def hessian(self, x, params, project):
        """(values (nnz_sys,) of the system matrix on the device, mean |free diagonal|): the free block
        exact (or projected), pinned rows identity-scaled."""
        t0 = time.perf_counter()
        He = _packed_hessians(x, params, self.topo, self.terms, project, self.rest)
        Ax, scale = _system_values(He, self.src, self.dst, self.keep, self.diag, self.unit, self.sys.sel.size)
        Ax.block_until_ready()
        self.t["hessian"] += time.perf_counter() - t0
        return Ax, float(scale)

    def _embed(self, b):
        out = np.zeros(self.sys.free.size)
        out[self.free_pos] = b
        return out

    def _solve(self, Ax, b, reused=False, held=None):
        """Solve with the system values ``Ax``. With CHOLMOD, ``stats`` counts what sparsax really did: a
        solve whose values were already factored (a chord step, unless the factor was evicted from
        sparsax's cache) counts under "reused", one that factored under "factorizations".
        ``held``: (FactorReuse, system rows): hold those rows at zero (:func:`solve_pinned`, with
        the carried factor's columns for them)."""
        t0, n0 = time.perf_counter(), sparsax.factorization_count()
        solve = lambda B: np.asarray(solve_spd(self.Ai, self.Aj, Ax, B, self.opts.linear_solver))  # noqa: E731
        try:
            if held is None:
                d = solve(self._embed(b))[self.free_pos]
            else:
                Y, solved = held[0].pinned_columns(held[1], solve)
                self.stats["pinned_solves"] += solved
                d = solve_pinned(solve, self._embed(b), held[1], Y)[self.free_pos]
        except NotPositiveDefinite:  # a failed Cholesky is a factorisation attempt
            self.stats["factorizations"] += 1
            raise
        finally:
            self.t["linear_solve"] += time.perf_counter() - t0
        factored = sparsax.factorization_count() > n0 if self.opts.linear_solver == "cholmod" else not reused
        self.stats["factorizations" if factored else "reused"] += 1
        return d

    def _chord(self, c: FactorReuse, gf):
        """A chord step with the carried factor, the DOFs pinned since it was made held fixed
        (``FactorReuse.pin_exactly``); None where they are too many."""
        new = np.nonzero(self.pinned_sys & ~c.pinned)[0] if c.pin_exactly else np.zeros(0, np.int64)
        if new.size > c.max_pinned:
            return None
        return self._solve(c.values, -gf, reused=True, held=(c, new) if new.size else None)

    def newton_step(self, x, params, gf):
        """A descent direction d (free DOFs) for the current iterate."""
        descent = lambda d: bool(np.all(np.isfinite(d))) and float(d @ gf) < 0
        c = self.reuse
        self.reused = c is not None and c.system is self.sys and not c.fresh
        if self.reused:  # a chord step with the carried (positive definite) factor
            d = self._chord(c, gf)
            if d is not None and descent(d):
                return d
            self.reused = False
        project = self.opts.hessian == "projected" or self.skip_exact
        Ax, scale = self.hessian(x, params, project)
        try:
            d = self._solve(Ax, -gf)
            if descent(d):
                self.stats["projected"] += project and self.opts.hessian != "projected"
                if c is not None:
                    c.carry(Ax, self.sys, self.pinned_sys)
                return d
        except NotPositiveDefinite:
            pass
        if not project:  # exact Hessian indefinite: bisect the load, or use the PSD-projected one
            if self.bisect_on_indefinite:
                raise _IndefiniteStep
            self.skip_exact = True
            self.stats["projected"] += 1
            Ax, scale = self.hessian(x, params, True)
        for tau in (0.0, 1e-10, 1e-8, 1e-6, 1e-4, 1e-2, 1.0):
            A = Ax.at[self.diag].add(jnp.where(self.unit, 0.0, tau * scale))
            self.stats["shifted"] += tau > 0
            try:
                d = self._solve(A, -gf)
            except NotPositiveDefinite:
                continue
            if descent(d):
                return d
        self.stats["lu_fallbacks"] += 1
        d = np.asarray(solve_general(self.Ai, self.Aj, Ax, self._embed(-gf), "klu"))[self.free_pos]
        return d if descent(d) else -gf

    def energy(self, x, params):
        """Energy only, J (the line search's rejected trials need no gradient)."""
        t0 = time.perf_counter()
        E = float(energy_blocked(x, params, self.topo, self.terms, self.rest))
        self.t["energy_grad"] += time.perf_counter() - t0
        return E

    def line_search(self, x, params, E, gf, d):
        """Backtracking Armijo; returns (x_new, alpha, (E, free gradient, residual) at x_new) or
        (None, 0, None) on failure. The full step is tried with energy and gradient together (it
        is usually accepted, and its gradient is the next iteration's); shorter trials evaluate
        the energy alone, and the gradient once a trial is accepted."""
        t0, t_eg = time.perf_counter(), self.t["energy_grad"]
        slope = float(gf @ d)
        alpha = 1.0
        try:
            for _ in range(40):
                x_new = x.copy()
                x_new[self.free] += alpha * d
                at_new = self.value_grad(x_new, params) if alpha == 1.0 else None
                E_new = self.energy(x_new, params) if at_new is None else at_new[0]
                if np.isfinite(E_new) and (E_new <= E + self.opts.armijo * alpha * slope
                                           or abs(slope) < 1e-13 * max(abs(E), 1e-300)):
                    # (the second test: near round-off the energy decrease is
                    # unresolvable, and the full Newton step is the right one)
                    return x_new, alpha, self.value_grad(x_new, params) if at_new is None else at_new
                alpha *= 0.5
            return None, 0.0, None
        finally:  # (the energy and gradient evaluations count under energy_grad)
            self.t["line_search"] += time.perf_counter() - t0 - (self.t["energy_grad"] - t_eg)


def _load_schedule(ramp):
    if ramp == "none" or ramp == "auto":
        return [1.0]
    return list(np.linspace(1.0 / ramp, 1.0, ramp))


def newton_solve(mesh: Mesh, params: ShellParams, terms: Terms, x0, pinned: np.ndarray,
                 opts: NewtonOptions, reuse: FactorReuse | None = None) -> Solution:
    """Newton on concrete inputs (the host-side driver behind :func:`solve_equilibrium`).

    Args:
        params: concrete :class:`ShellParams` (full load).
        x0: (3n,) start positions, m; pinned entries are the prescribed positions.
        pinned: (n,) bool mask.
        reuse: optional :class:`FactorReuse` shared by a sequence of solves.
    """
    t_start = time.perf_counter()
    n = mesh.n_vertices
    x = np.array(x0, dtype=np.float64).reshape(-1)
    prob = NewtonProblem(mesh, terms, np.repeat(pinned, 3), opts, params.V_rest)
    prob.reuse = reuse
    fractions = _load_schedule(opts.ramp)
    done, history, loads, iters, bisections = 0.0, [], [], 0, 0
    status = Status.CONVERGED
    E = r = float("nan")
    prob.bar = _progress(opts.progress)
    while fractions:
        lam = fractions[0]
        stage = ShellParams(params.material, params.p * lam, params.g, params.V_rest, params.load)
        # with ramp="auto", an indefinite exact Hessian first halves the load step (as
        # a ramp keeps the path stable); only when bisections run out does Newton
        # switch to the PSD-projected Hessian
        prob.bisect_on_indefinite = opts.ramp == "auto" and bisections < opts.max_bisections // 2
        x_stage, stage_status, E_s, r_s, k = _newton(prob, x, stage, history)
        iters += k
        if stage_status is Status.CONVERGED:
            x, E, r, done = x_stage, E_s, r_s, lam
            loads.append(float(stage.p))
            fractions.pop(0)
            continue
        if opts.ramp == "auto" and bisections < opts.max_bisections and stage_status is not Status.NONFINITE:
            bisections += 1
            fractions.insert(0, 0.5 * (done + lam))
            continue
        status, E, r = stage_status, E_s, r_s
        if stage_status is not Status.NONFINITE:
            x = x_stage
        break
    prob.bar.close()
    timings = dict(prob.t, total=time.perf_counter() - t_start)
    return Solution(np.asarray(x).reshape(n, 3), status, iters, r, E, tuple(history), tuple(loads),
                    timings, dict(prob.stats, bisections=bisections))


def _newton(prob: NewtonProblem, x, params, history):
    """Newton iterations at one load; returns (x, status, energy, residual, iterations)."""
    opts = prob.opts
    E, gf, r = prob.value_grad(x, params)
    if not (np.isfinite(E) and np.isfinite(r)):
        return x, Status.NONFINITE, E, r, 0
    for k in range(opts.max_iter):
        history.append(r)
        if r < opts.tol:
            return x, Status.CONVERGED, E, r, k
        try:
            d = prob.newton_step(x, params, gf)
        except _IndefiniteStep:
            return x, Status.INDEFINITE, E, r, k + 1
        x_new, alpha, at_new = prob.line_search(x, params, E, gf, d)
        if x_new is None:
            return x, Status.LINE_SEARCH_FAILED, E, r, k + 1
        E_new, gf_new, r_new = at_new
        if not (np.isfinite(E_new) and np.isfinite(r_new)):
            return x, Status.NONFINITE, E, r, k + 1
        if prob.reused and (alpha < 1.0 or r_new > prob.reuse.contraction * r):
            prob.reuse.fresh = True  # the carried factor has gone stale
        x, E, gf, r = x_new, E_new, gf_new, r_new
        if alpha == 1.0:
            prob.skip_exact = False  # a full step: near a minimum, try the exact Hessian again
        prob.bar.update(1)
        prob.bar.set_postfix(p=f"{float(params.p):.4g} Pa", residual=f"{r:.2e} N", step=alpha)
        if alpha * float(np.max(np.abs(d))) < opts.step_tol and r >= opts.tol:
            return x, Status.LINE_SEARCH_FAILED, E, r, k + 1
    history.append(r)
    return x, (Status.CONVERGED if r < opts.tol else Status.MAX_ITERATIONS), E, r, opts.max_iter


def _progress(enabled):
    """A tqdm bar over Newton iterations (residual and load in the postfix), or a no-op."""
    from tqdm.auto import tqdm
    return tqdm(desc="Newton", unit="it", disable=not enabled)
