"""Gauss-Newton on the machine itself, along the boards' plan moves (a correction of the loop's model).

The design rounds (:mod:`.rounds`) minimise the frozen-contact model, whose response
to a horizontal board move is wrong (:mod:`.board_moves`); their fixed point is the
model's optimum, not the machine's. This search measures the machine's own response
along the plan moves and steps on it:

1. the residual r(u) (k,) of a design with its boards moved by ``u`` (2 b,) is the
   weighted point-to-plane distance of the target points (D = r . r, Eq. 13) to the
   membrane deflated from scratch, with the pose re-fitted by ICP on it (the pose
   is projected out, as the verification does);
2. J = dr/du by forward differences of whole deflations (``step``), run side by
   side on ``workers`` threads;
3. Levenberg-Marquardt steps within a trust radius (the largest coefficient, m),
   managed by the ratio of the verified decrease of D to the predicted one: below
   1/4 the radius shrinks to a quarter of the step, above 3/4 with the step on the
   radius it doubles; a step that does not lower D is not taken;
4. after every step the Jacobian takes Broyden's rank-one update
   ``J += (r1 - r0 - J s) s^T / s^T s``, so each further step costs one deflation.

The search ends after ``evaluations`` steps, when a step gains less than ``tol`` of
D, or when the radius falls below ``step``/8. Its result is the best design seen.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from ..geometry.polyline import trim_at_crossings
from ..machine.deflate import DeflationError, DeflationResult
from ..machine.scene import MachineScene
from .board_moves import plan_moves
from .icp import icp_pose
from .objective import closest_points, plane_distances
from .pressure import Target
from .search import with_curves

__all__ = ["Evaluation", "SearchResult", "machine_residual", "machine_search"]


@dataclass(frozen=True)
class Evaluation:
    """One design run on the machine.

    Attributes:
        u: (2 b,) plan-move coefficients, m.
        curves: the b support centerlines, m.
        scene: the machine with them.
        deflation: its deflation from scratch at p.
        target: the target at the pose ICP fitted to that membrane.
        r: (k,) residuals, m (sqrt(w_i) times the signed point-to-plane distance; D = r . r).
    """

    u: np.ndarray
    curves: list
    scene: MachineScene
    deflation: DeflationResult
    target: Target
    r: np.ndarray

    @property
    def D(self) -> float:
        """D (Eq. 13), m^2."""
        return float(self.r @ self.r)


@dataclass(frozen=True)
class SearchResult:
    """Result of :func:`machine_search`.

    Attributes:
        best: the best :class:`Evaluation` (the start when no step lowered D).
        start: the start's :class:`Evaluation`.
        steps: per step: ``u`` (m), ``D`` (m^2, None where the deflation failed), ``predicted``
            (D predicted by the linear model, m^2), ``ratio`` (None where the deflation failed or no
            decrease was predicted), ``radius_m`` (the radius it was
            taken within), ``accepted``.
        deflations: the deflations run (the Jacobian's and the steps').
        status: "converged" (a step gained less than ``tol``, or there is no step to take), "radius" (the radius fell below
            step / 8), "evaluations" (the step budget was used) or "failed" (no Jacobian:
            every difference deflation failed).
        jacobian: (k, 2 b) the last Jacobian (differences, then Broyden updates), m per m; None
            when it failed.
    """

    best: Evaluation
    start: Evaluation
    steps: tuple = ()
    deflations: int = 0
    status: str = "evaluations"
    jacobian: np.ndarray = field(default=None, repr=False)


def machine_residual(deflation: DeflationResult, scene: MachineScene, target: Target, icp_dofs: str = "paper"):
    """(residuals (k,) m, the target at the pose ICP fits to ``deflation``'s membrane)."""
    x, F = np.asarray(deflation.x), scene.mesh.F
    res = icp_pose(x, F, target.points, target.R, target.t, target.weights, dofs=icp_dofs)
    posed = target.with_pose(res.R, res.t)
    r = plane_distances(x, F, closest_points(x, F, posed.posed), posed.posed)
    return np.sqrt(posed.weights) * np.asarray(r), posed


def machine_search(machine, scene: MachineScene, deflation: DeflationResult, target: Target, p: float, *,
                   step: float = 1e-3, radius: float = 2e-3, evaluations: int = 3, tol: float = 1e-3,
                   workers: int = 2, icp_dofs: str = "paper", inflation=None) -> SearchResult:
    """The search of the module docstring from a deflated design.

    Args:
        machine: the machine, ``machine(scene, p=..., inflation=...) -> DeflationResult``
            (:func:`~flexmold_jax.machine.deflate`).
        scene: the machine with the design's supports; ``deflation`` its deflation at ``p``.
        target: the target (its pose: the start of every ICP fit).
        p: the pressure every deflation runs to, Pa.
        step: forward-difference step of every coefficient, m.
        radius: the first trust radius (largest coefficient), m.
        evaluations: Levenberg-Marquardt steps at most (one deflation each).
        tol: end when a step lowers D by less than this share of it.
        workers: deflations run side by side.
        icp_dofs: the pose's degrees of freedom (:func:`~flexmold_jax.design.icp.icp_pose`).
        inflation: the membrane's inflation, replayed by every deflation.
    """
    moves = plan_moves([s.array for s in scene.supports])
    tg0 = machine_residual(deflation, scene, target, icp_dofs)[1]  # every evaluation's ICP starts here,
    r0, start_tg = machine_residual(deflation, scene, tg0, icp_dofs)  # the start's too
    start = Evaluation(np.zeros(moves.size), list(moves.curves), scene, deflation, start_tg, r0)

    def run(u):
        curves = trim_at_crossings(moves.apply(u))
        try:
            sc = with_curves(scene, curves)
            d = machine(sc, p=p, inflation=inflation)
        except (DeflationError, ValueError, ArithmeticError, RuntimeError):
            return None
        r, tg = machine_residual(d, sc, tg0, icp_dofs)
        return Evaluation(np.asarray(u, float), curves, sc, d, tg, r)

    probes = [step * e for e in np.eye(moves.size)]
    with ThreadPoolExecutor(max(1, int(workers))) as pool:
        cols = list(pool.map(run, probes))
    if all(c is None for c in cols):
        return SearchResult(start, start, (), len(cols), "failed")
    J = np.stack([np.zeros_like(r0) if c is None else (c.r - r0) / step for c in cols], axis=1)
    best, records, status, n_def = start, [], "evaluations", len(cols)
    for _ in range(int(evaluations)):
        s = _lm_step(J, best.r, radius)
        if not np.any(s):  # the machine does not respond to the plan moves here
            status = "converged"
            break
        pred_r = best.r + J @ s
        pred = float(pred_r @ pred_r)
        trial = run(best.u + s)
        n_def += 1
        D = None if trial is None else trial.D
        gain_pred = best.D - pred
        ratio = None if D is None or gain_pred <= 0 else (best.D - D) / gain_pred
        accepted = D is not None and D < best.D
        records.append(dict(u=(best.u + s).tolist(), D=D, predicted=pred, ratio=ratio, radius_m=radius,
                            accepted=accepted))
        if trial is not None:  # the machine's answer corrects the Jacobian, taken or not
            J = J + np.outer(trial.r - best.r - J @ s, s) / float(s @ s)
        size = float(np.max(np.abs(s)))
        if not accepted or ratio is None or ratio < 0.25:
            radius = 0.25 * size
        elif ratio > 0.75 and size > 0.9 * radius:
            radius = 2.0 * radius
        if accepted:
            gain = best.D - D
            best = trial
            if gain < tol * (best.D + gain):
                status = "converged"
                break
        if radius < step / 8:
            status = "radius"
            break
    return SearchResult(best, start, tuple(records), n_def, status, J)


def _lm_step(J, r, radius):
    """The Levenberg-Marquardt step s minimising |r + J s|^2 + mu |s|^2 with max |s_i| <= radius
    (mu = 0 when the Gauss-Newton step is inside; else mu by bisection on a log scale)."""
    A, g = J.T @ J, J.T @ r
    scale = float(np.trace(A)) / A.shape[0]
    if not scale > 0:
        return np.zeros(A.shape[0])
    solve = lambda mu: -np.linalg.solve(A + (mu + 1e-12) * scale * np.eye(A.shape[0]), g)
    s = solve(0.0)
    if np.max(np.abs(s)) <= radius:
        return s
    lo, hi = -12.0, 12.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if np.max(np.abs(solve(10.0 ** mid))) > radius:
            lo = mid
        else:
            hi = mid
    return solve(10.0 ** hi)
