"""The optimal pressure p* = argmin_p D(p) (paper Eq. 11).

The machine is deflated to a starting pressure; then, with the contact set
frozen (the design vertices stay pinned), D(p) is minimised by a safeguarded
secant method on dD/dp, each derivative from implicit differentiation of the
equilibrium (one adjoint solve). Correspondences are recomputed at every
evaluation and held fixed inside its derivative. A final full ramp to p*
confirms the contact set (``contact_changed`` reports whether it did).
"""
from __future__ import annotations

from dataclasses import dataclass

import jax
import numpy as np

from ..design.objective import closest_points, point_to_plane
from ..solve.equilibrium import solve_equilibrium
from .deflate import DeflationResult, deflate, panel_load
from .scene import MachineScene

__all__ = ["Target", "OptimalPressure", "optimal_pressure", "objective_at", "secant_minimize"]


@dataclass(frozen=True)
class Target:
    """A target panel as points in its own frame and its pose in machine coordinates.

    Attributes:
        points: (k, 3) target points y_i, m (panel frame).
        R: (3, 3) rotation; t: (3,) translation, m: machine = R y + t.
        weights: (k,) weights w_i (e.g. areas, m^2); None for equal weights 1/k.
    """

    points: np.ndarray
    R: np.ndarray = None
    t: np.ndarray = None
    weights: np.ndarray = None

    def __post_init__(self):
        P = np.asarray(self.points, dtype=float)
        if P.ndim != 2 or P.shape[1] != 3 or not np.all(np.isfinite(P)):
            raise ValueError(f"target points must be finite with shape (k, 3), found {P.shape}")
        object.__setattr__(self, "points", P)
        object.__setattr__(self, "R", np.eye(3) if self.R is None else np.asarray(self.R, float))
        object.__setattr__(self, "t", np.zeros(3) if self.t is None else np.asarray(self.t, float))
        w = np.full(P.shape[0], 1.0 / P.shape[0]) if self.weights is None else np.asarray(self.weights, float)
        object.__setattr__(self, "weights", w)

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

    def with_pose(self, R, t) -> "Target":
        return Target(self.points, R, t, self.weights)


def objective_at(mesh, x, target: Target) -> float:
    """D (Eq. 13) of the membrane positions x (n, 3) for the posed target, m^2."""
    corr = closest_points(x, mesh.F, target.posed)
    return float(point_to_plane(x, mesh.F, corr, target.posed, weights=target.weights))


@dataclass(frozen=True)
class OptimalPressure:
    """Result of :func:`optimal_pressure`: p* (Pa), D(p*) (m^2), the secant history
    ((p, D, dD/dp) triples), and the confirming full deflation at p*."""

    p_star: float
    D: float
    history: tuple
    deflation: DeflationResult
    contact_changed: bool


def secant_minimize(value_grad, p: float, bounds, tol: float, max_iter: int):
    """Minimise a smooth scalar D(p) on ``bounds`` by a safeguarded secant method on dD/dp.

    ``value_grad(p) -> (D, dD/dp)``. Returns (p, history of (p, D, dD/dp)).
    Where the secant curvature is not positive the step doubles downhill.
    """
    lo, hi = bounds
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


def optimal_pressure(scene: MachineScene, target: Target, pose=None, *, p0: float | None = None,
                     bounds=(-5000.0, -50.0), tol: float = 0.05, max_iter: int = 25,
                     progress: bool = False, record: bool = False) -> OptimalPressure:
    """Find p* = argmin_p D(p) for ``target`` (Eq. 11).

    Args:
        scene: the machine.
        target: :class:`Target` (its pose is used unless ``pose=(R, t)`` is given).
        p0: starting pressure, Pa (default ``scene.pressure``).
        bounds: admissible pressures, Pa.
        tol: stop when the pressure update is below this, Pa.
        record: keep the final ramp's contact history (:func:`deflate`).
    """
    if pose is not None:
        target = target.with_pose(*pose)
    lo, hi = bounds
    if not lo < hi:
        raise ValueError(f"bounds must be increasing, found {bounds}")
    p = float(np.clip(scene.pressure if p0 is None else p0, lo, hi))
    start = deflate(scene, p=p, progress=progress)
    mesh, mat = scene.mesh, scene.material_model
    posed, w = target.posed, target.weights
    state = {"x": start.x}
    load = panel_load(scene)

    def value_grad(pp):
        corr = closest_points(state["x"], mesh.F, posed)

        def D(q):
            sol = solve_equilibrium(mesh, mat, state["x"], start.pinned, q, scene.gravity, bending=scene.bending,
                                    load=load, tol=scene.tol, ramp="none", throw=True)
            state["context"] = sol.context  # concrete solution (sol.x carries the derivative)
            return point_to_plane(sol.x, mesh.F, corr, posed, weights=w)

        val, grad = jax.value_and_grad(D)(pp)
        state["x"] = np.asarray(state["context"].x).reshape(-1, 3)
        return float(val), float(grad)

    p, history = secant_minimize(value_grad, p, bounds, tol, max_iter)
    final = deflate(scene, p=p, progress=progress, record=record)
    changed = not np.array_equal(final.pinned, start.pinned)
    return OptimalPressure(p, objective_at(mesh, final.x, target), tuple(history), final, changed)
