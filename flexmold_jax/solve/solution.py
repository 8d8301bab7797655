"""The result of an equilibrium solve: positions, a status and statistics."""
from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Status", "Solution", "EquilibriumError"]


class Status(enum.Enum):
    """Outcome of :func:`~flexmold_jax.solve_equilibrium`; each carries a hint."""

    CONVERGED = "converged: max |free gradient| below tol"
    MAX_ITERATIONS = "iteration limit reached: raise max_iter, or ramp the load (ramp=k)"
    LINE_SEARCH_FAILED = ("line search found no decrease: the start may be far from equilibrium "
                          "(ramp the load) or tol is below round-off for this mesh")
    NONFINITE = "non-finite energy or gradient: check inputs (degenerate or inverted elements?)"
    LINEAR_SOLVE_FAILED = "no linear solver produced a finite step (singular system?)"
    INDEFINITE = ("the exact Hessian became indefinite during a load step (an unstable path): "
                  "ramp the load (ramp='auto' bisects the step) or use hessian='projected'")

    @property
    def message(self) -> str:
        return self.value


class EquilibriumError(RuntimeError):
    """Raised by ``solve_equilibrium(..., throw=True)`` when it did not converge."""

    def __init__(self, solution: "Solution"):
        self.solution = solution
        super().__init__(f"{solution.status.name}: {solution.status.message} "
                         f"(residual {solution.residual:.3e} N after {solution.iterations} iterations)")


@dataclass(frozen=True)
class Solution:
    """Equilibrium found by Newton's method.

    Attributes:
        x: (n, 3) positions, m (the last finite iterate if not converged).
        status: :class:`Status`.
        iterations: Newton iterations over all load steps.
        residual: max |gradient| over free DOFs at ``x``, N.
        energy: total energy at ``x``, J.
        residual_history: residual before each iteration, N.
        load_steps: pressures, Pa, of the load steps that were solved.
        timings: seconds per phase (``energy_grad``, ``hessian``, ``linear_solve``,
            ``line_search``, ``total``).
        stats: counts (``factorizations``: numeric factorisations, as CHOLMOD reports them;
            ``reused``: solves with a factor already computed; ``pinned_solves``: extra solves that
            hold DOFs pinned since a carried factor was made, ``FactorReuse.pin_exactly``;
            ``projected``, ``shifted``, ``lu_fallbacks``).
        stable: whether the exact free Hessian at ``x`` is positive definite (a
            stable equilibrium; derivatives then use its Cholesky factor, else LU);
            None when not checked (checked whenever derivatives are taken, or
            with ``check_stability=True``).
        context: what :func:`~flexmold_jax.solve.sensitivity_matrix` needs
            (mesh, parameters, terms, pinned mask); not part of the result's value.
    """

    x: np.ndarray
    status: Status
    iterations: int
    residual: float
    energy: float
    residual_history: tuple = ()
    load_steps: tuple = ()
    timings: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)
    stable: bool | None = None
    context: object = field(default=None, repr=False, compare=False)

    @property
    def converged(self) -> bool:
        return self.status is Status.CONVERGED

    def summary(self) -> str:
        t = self.timings.get("total", float("nan"))
        stab = {True: ", stable", False: ", UNSTABLE (indefinite Hessian)", None: ""}[self.stable]
        return (f"{self.status.name}: {self.iterations} Newton iterations over {len(self.load_steps)} "
                f"load steps, residual {self.residual:.2e} N, energy {self.energy:.6e} J, {t:.2f} s{stab}")
