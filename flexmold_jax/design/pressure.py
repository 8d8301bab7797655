"""The target, its distance D (Eq. 13) and the optimal pressure p* = argmin_p D(p) (paper Eq. 11).

p* is found by a safeguarded secant method on dD/dp with the contact set frozen
(the design vertices stay pinned), each derivative from implicit differentiation
of the equilibrium (one adjoint solve); correspondences are recomputed at every
evaluation and held fixed inside its derivative. The search is the same
wherever p* is needed: :func:`optimal_pressure` on a fresh deflation of a scene,
and the design loop on its frozen-contact model (:func:`frozen_contact_pressure`).
Its bounds and tolerance default to :data:`P_BOUNDS` and :data:`P_TOL`.
"""
from __future__ import annotations

from dataclasses import dataclass

import jax
import numpy as np

from ..machine.deflate import DeflationResult, deflate, panel_load
from ..machine.scene import MachineScene
from ..solve.equilibrium import solve_equilibrium
from .objective import closest_points, point_to_plane

__all__ = ["Target", "objective_at", "PressureResult", "optimal_pressure", "frozen_contact_pressure",
           "secant_minimize", "P_BOUNDS", "P_TOL", "MAX_ITER"]

P_BOUNDS = (-2000.0, -600.0)  # Pa: the machine's working range (paper Sec. 6, "-600 Pa to -2000 Pa")
P_TOL = 0.5  # Pa: the search stops when its update is below this
MAX_ITER = 25  # secant iterations at most


@dataclass(frozen=True)
class Target:
    """A target panel as points in its own frame and its pose in machine coordinates.

    Attributes:
        points: (k, 3) target points y_i, m (panel frame).
        R: (3, 3) rotation; t: (3,) translation, m: machine = R y + t.
        weights: (k,) weights w_i (e.g. areas, m^2); None for equal weights 1/k.
        n_panel: the first ``n_panel`` points are the panel's own, on which its metrics are measured;
            the others (e.g. a facade's seam points, :mod:`.seams`) count in D and the pose fit only.
            None: all k.
    """

    points: np.ndarray
    R: np.ndarray = None
    t: np.ndarray = None
    weights: np.ndarray = None
    n_panel: int | None = None

    def __post_init__(self):
        P = np.asarray(self.points, dtype=float)
        if P.ndim != 2 or P.shape[1] != 3 or not np.all(np.isfinite(P)):
            raise ValueError(f"target points must be finite with shape (k, 3), found {P.shape}")
        object.__setattr__(self, "points", P)
        object.__setattr__(self, "R", np.eye(3) if self.R is None else np.asarray(self.R, float))
        object.__setattr__(self, "t", np.zeros(3) if self.t is None else np.asarray(self.t, float))
        w = np.full(P.shape[0], 1.0 / P.shape[0]) if self.weights is None else np.asarray(self.weights, float)
        object.__setattr__(self, "weights", w)
        if self.n_panel is not None and not 0 < self.n_panel <= P.shape[0]:
            raise ValueError(f"n_panel must be in 1..{P.shape[0]}, found {self.n_panel}")

    @classmethod
    def from_panel(cls, panel, R=None, t=None, samples: int = 41) -> "Target":
        """Sample a panel's surface on a ``samples`` x ``samples`` parameter grid (equal weights)."""
        u = np.linspace(0.0, 1.0, samples)
        U, W = np.meshgrid(u, u, indexing="ij")
        pts = np.asarray(panel.surface(U.ravel(), W.ravel())).reshape(-1, 3)
        return cls(pts, R, t)

    @property
    def posed(self) -> np.ndarray:
        """(k, 3) target points in machine coordinates, m."""
        return self.points @ self.R.T + self.t

    @property
    def panel_posed(self) -> np.ndarray:
        """(n_panel, 3) the panel's own target points in machine coordinates, m."""
        return self.posed[:self.n_panel]

    def with_pose(self, R, t) -> "Target":
        return Target(self.points, R, t, self.weights, self.n_panel)


def objective_at(mesh, x, target: Target) -> float:
    """D (Eq. 13) of the membrane positions x (n, 3) for the posed target, m^2."""
    corr = closest_points(x, mesh.F, target.posed)
    return float(point_to_plane(x, mesh.F, corr, target.posed, weights=target.weights))


@dataclass(frozen=True)
class PressureResult:
    """Result of :func:`optimal_pressure`.

    Attributes:
        p_star: the optimal pressure, Pa.
        D: D(p*) of the confirming deflation, m^2.
        history: the secant search's (p, D, dD/dp) triples.
        deflation: the confirming deflation from scratch to p*.
        contact_changed: whether its contact set differs from the frozen one.
    """

    p_star: float
    D: float
    history: tuple
    deflation: DeflationResult
    contact_changed: bool


def secant_minimize(value_grad, p: float, bounds=P_BOUNDS, tol: float = P_TOL, max_iter: int = MAX_ITER):
    """Minimise a smooth scalar D(p) on ``bounds`` by a safeguarded secant method on dD/dp.

    ``value_grad(p) -> (D, dD/dp)``. Returns (p, history of (p, D, dD/dp)).
    Where the secant curvature is not positive the step doubles downhill.
    """
    lo, hi = bounds
    if not lo < hi:
        raise ValueError(f"bounds must be increasing, found {bounds}")
    history = []
    D0, g0 = value_grad(p)
    history.append((p, D0, g0))
    step = -np.sign(g0) * min(100.0, 0.1 * abs(p) + 10.0)
    p_prev, g_prev = p, g0
    p = float(np.clip(p + step, lo, hi))
    for _ in range(max_iter):
        Dk, gk = value_grad(p)
        history.append((p, Dk, gk))
        curv = (gk - g_prev) / (p - p_prev) if p != p_prev else 0.0
        new = p - gk / curv if curv > 0 else p - np.sign(gk) * 2 * abs(p - p_prev)
        new = float(np.clip(new, lo, hi))
        p_prev, g_prev = p, gk
        if abs(new - p) < tol:
            return new, history
        p = new
    return p, history


def optimal_pressure(scene: MachineScene, target: Target, *, p0: float | None = None, bounds=P_BOUNDS,
                     tol: float = P_TOL, max_iter: int = MAX_ITER, progress: bool = False,
                     record: bool = False) -> PressureResult:
    """p* for ``target`` at its pose on the machine ``scene`` (Eq. 11), confirmed by a deflation.

    Deflates to ``p0`` (default ``scene.pressure``, clipped to ``bounds``), searches p*
    on the whole membrane with that contact set frozen, and deflates again from scratch
    to p* so that the contact set is the one the machine makes.

    Args:
        scene: the machine.
        target: the posed :class:`Target`.
        p0: starting pressure, Pa.
        bounds: admissible pressures, Pa.
        tol: stop when the pressure update is below this, Pa.
        record: keep the final deflation's contact history (:func:`~flexmold_jax.machine.deflate`).
    """
    lo, hi = bounds
    p = float(np.clip(scene.pressure if p0 is None else p0, lo, hi))
    start = deflate(scene, p=p, progress=progress)
    mesh, mat = scene.mesh, scene.material_model
    posed, w = target.posed, target.weights
    x = {"now": start.x}
    load = panel_load(scene)

    def value_grad(pp):
        corr = closest_points(x["now"], mesh.F, posed)
        solved = {}

        def D(q):
            sol = solve_equilibrium(mesh, mat, x["now"], start.pinned, q, scene.gravity, bending=scene.bending,
                                    load=load, tol=scene.tol, ramp="none", throw=True)
            solved["context"] = sol.context  # concrete solution (sol.x carries the derivative)
            return point_to_plane(sol.x, mesh.F, corr, posed, weights=w)

        val, grad = jax.value_and_grad(D)(pp)
        x["now"] = np.asarray(solved["context"].x).reshape(-1, 3)
        return float(val), float(grad)

    p, history = secant_minimize(value_grad, p, bounds, tol, max_iter)
    final = deflate(scene, p=p, progress=progress, record=record, inflation=start.inflation)
    changed = not np.array_equal(final.pinned, start.pinned)
    return PressureResult(p, objective_at(mesh, final.x, target), tuple(history), final, changed)


def frozen_contact_pressure(model, state, *, bounds=P_BOUNDS, tol: float = P_TOL, refit: bool = True):
    """p* of a design state on its frozen-contact model (the design loop's p* search).

    Each D(p) relaxes the model at p from the current state and, with ``refit``, first
    re-fits the pose by ICP, so p* minimises D over pressure and pose together; the
    derivative at the fitted pose is the reduced function's (envelope theorem).

    Args:
        model: a :class:`~flexmold_jax.design.step.FrozenContact`.
        state: its :class:`~flexmold_jax.design.step.LoopState`.

    Returns:
        (state relaxed at p* (pose re-fitted with ``refit``), search history).
    """
    now = {"state": state}

    def value_grad(q):
        x = model.relax(now["state"].x, q)
        if x is None:
            raise RuntimeError(f"interior solve failed at {q:g} Pa")
        s = now["state"].replace(x=x, p=q)
        now["state"] = model.icp(s) if refit else s
        return model.value_grad(now["state"], "p", q)

    p, history = secant_minimize(value_grad, state.p, bounds, tol, MAX_ITER)
    x = model.relax(now["state"].x, p)
    if x is None:
        raise RuntimeError(f"interior solve failed at p* = {p:g} Pa")
    out = now["state"].replace(x=x, p=p)
    return (model.icp(out) if refit else out), history
