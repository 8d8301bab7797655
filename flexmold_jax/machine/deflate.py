"""Running the machine: inflate, then deflate onto the supports with step-and-project contact.

:func:`deflate` follows the machine's own schedule (Sec. 4.1, Fig. 5): inflate
(p > 0) until the membrane clears every support, then lower the pressure in
steps with contact active. Two ways to stop: (a) at a given pressure p, or
(b) in sensor mode, as the real machine is controlled, when the membrane height
at a sensor point reaches a given value (the pressure that does it is reported).
The optimal pressure p* for a target (Eq. 11) is the design's:
:func:`flexmold_jax.design.optimal_pressure`.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..energy.api import shell_params
from ..energy.gravity import vertex_areas
from ..energy.shell import terms_for
from ..solve.newton import FactorReuse, NewtonOptions, newton_solve
from ..solve.solution import Solution
from .contact import path_depth, project_to_pipes, segment_distances
from .scene import MachineScene

__all__ = ["Sensor", "Inflation", "DeflationResult", "DeflationError", "deflate", "height_at", "panel_load",
           "MachineRun"]


class DeflationError(RuntimeError):
    """The machine cannot be run as set up (supports not cleared, a step that never converges)."""


@dataclass(frozen=True)
class Sensor:
    """Laser distance sensor: deflate until the membrane height at (x, z) reaches ``height``, m.

    ``p_limit`` (Pa) is the lowest pressure the controller may reach.
    """

    x: float
    z: float
    height: float
    p_limit: float = -5000.0
    tol: float = 1e-6


@dataclass(frozen=True, eq=False)
class Inflation:
    """The inflation of a run (:meth:`MachineRun.inflate`), kept so that a later run can replay it.

    The inflated membrane depends on the membrane, its material and loads, and the schedule's
    inflation pressures, never on the supports (it clears them). A later :func:`deflate` of a
    scene with the same ``key`` but other supports replays these states instead of solving them
    again, testing each against its own supports, as a run from scratch does, and solves on
    where the replay ends. It also restores the carried Cholesky factor
    (:class:`~flexmold_jax.solve.FactorReuse`) as the inflation left it, so the deflation that
    follows takes the same path, to the last digit, as one from scratch.

    Attributes:
        key: what the states depend on (membrane, material, loads, tolerances, schedule, contact).
        states: ((p, Solution, carried), ...): every inflation solve of the doubling sequence in
            order (pressure, Pa), with a snapshot of the carried factor it left (or None).
        mesh: the :class:`~flexmold_jax.mesh.Mesh` they were solved on. The carried factor
            belongs to that mesh's Newton system, so a run on another mesh object of the same
            config (one :func:`~flexmold_jax.machine.scene.membrane_mesh` has since dropped)
            solves its inflation anew.
    """

    key: tuple
    states: tuple
    mesh: object = None


def inflation_key(scene: MachineScene) -> tuple:
    """What the inflation of ``scene`` depends on (:attr:`Inflation.key`)."""
    sc = scene.schedule
    return (scene.membrane, scene.material, scene.gravity, scene.panel_weight, scene.panel_half_size, scene.bending,
            scene.tol, scene.contact, sc.inflate_pressure, sc.max_inflate_pressure)


@dataclass(frozen=True)
class DeflationResult:
    """Outcome of :func:`deflate`.

    Attributes:
        solution: the final :class:`~flexmold_jax.solve.Solution` (positions ``.x`` (n, 3)).
        pinned: (n,) bool, clamp and contact vertices.
        contact_curve: (n,) int, support id per vertex in contact, -1 otherwise.
        pressure: the pressure of the final state, Pa.
        inflate_pressure: the pressure at which the membrane cleared the supports, Pa.
        events: contact events, dicts with step, pressure, vertex, curve and the
            position the vertex was projected to (and stays at), m.
        steps: per load step: pressure, Newton iterations, new contacts, deepest penetration.
        timings: seconds (inflate, deflate, total).
        sensor_height: membrane height at the sensor, m (sensor mode), else None.
        history: with ``deflate(..., record=True)``, the contact history that
            :func:`~flexmold_jax.machine.history.support_tangent` differentiates
            through: one dict per projection (``x`` (n, 3) the solved state, ``p``,
            ``pinned`` (n,) before it, ``hit`` and ``seg`` of the stuck vertices,
            ``stuck`` (k, 3) where they stick, ``touched`` (k,) bool: stuck at their
            path's first touch (else radially), ``start``: the load step's start state
            (x, p, pinned)); else None.
        inflation: the run's :class:`Inflation` (pass it to a later :func:`deflate`).
    """

    solution: Solution
    pinned: np.ndarray
    contact_curve: np.ndarray
    pressure: float
    inflate_pressure: float
    events: tuple = ()
    steps: tuple = ()
    timings: dict = field(default_factory=dict)
    sensor_height: float | None = None
    history: tuple | None = None
    inflation: Inflation | None = None

    @property
    def x(self) -> np.ndarray:
        return np.asarray(self.solution.x)

    @property
    def contact(self) -> np.ndarray:
        return self.contact_curve >= 0


def height_at(X, F, xz) -> np.ndarray:
    """Height y of the membrane (n, 3) positions / (m, 3) faces above the points xz (k, 2), m.

    Assumes the membrane is a height field near those points; NaN where no face lies above.
    """
    X, F, P = np.asarray(X), np.asarray(F), np.atleast_2d(np.asarray(xz, dtype=float))
    tri = X[F][:, :, [0, 2]]
    k = min(16, F.shape[0])
    _, cand = cKDTree(tri.mean(axis=1)).query(P, k=k)
    out = np.full(P.shape[0], np.nan)
    for c in range(k):
        f = cand[:, c]
        a, b, cc = tri[f, 0], tri[f, 1], tri[f, 2]
        v0, v1, v2 = b - a, cc - a, P - a
        den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
        l1 = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
        l2 = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
        inside = np.isnan(out) & (l1 >= -1e-12) & (l2 >= -1e-12) & (l1 + l2 <= 1 + 1e-12)
        y = X[F[f], 1]
        out = np.where(inside, (1 - l1 - l2) * y[:, 0] + l1 * y[:, 1] + l2 * y[:, 2], out)
    return out


def panel_load(scene: MachineScene):
    """(n,) downward vertex loads of the cast panel's weight, N (lumped rest areas), or None."""
    if scene.panel_weight <= 0:
        return None
    mesh = scene.mesh
    x = mesh.V_rest[mesh.F]
    A = 0.5 * np.linalg.norm(np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), axis=1)
    area = np.asarray(vertex_areas(A, mesh.F, mesh.n_vertices))  # the lumping gravity uses
    return scene.panel_weight * area * scene.panel_mask()


class MachineRun:
    """Host-side state of one machine run: mesh, parameters, pinned set, contact bookkeeping."""

    def __init__(self, scene: MachineScene, progress: bool = False, record: bool = False):
        if not scene.supports:
            raise ValueError("the scene has no supports: running the machine needs its boards")
        self.scene = scene
        self.mesh = scene.mesh
        self.segments, self.seg_curve, self.seg_radius = scene.segments
        mat = scene.material_model
        self.load = panel_load(scene)
        self.params = lambda p: shell_params(self.mesh, mat, p, scene.gravity, load=self.load)
        self.terms = terms_for(mat, 1.0, scene.gravity, scene.bending)
        self.opts = NewtonOptions(tol=scene.tol, ramp="none", max_iter=80, system="dirichlet", progress=False)
        # intermediate states (before contact has settled) need not be resolved to
        # round-off: contact is decided on positions accurate to ~1e-9 m anyway
        self.loose = NewtonOptions(tol=max(scene.tol, scene.contact.loose_tol), ramp="none", max_iter=80,
                                   system="dirichlet", progress=False)
        c = scene.contact  # one carried factor for the run
        self.reuse = FactorReuse(contraction=c.chord_contraction, pin_exactly=c.exact_pins) if c.reuse_factor else None
        self.pinned = self.mesh.boundary_vertex.copy()
        self.curve = np.full(self.mesh.n_vertices, -1)
        self.events, self.steps = [], []
        self.history = [] if record else None  # DeflationResult.history
        self.inflation = None  # set by inflate
        self.start = None  # (x, p, pinned) at the start of the current load step
        self.bar = None
        if progress:
            from tqdm.auto import tqdm
            self.bar = tqdm(desc="deflating", unit="step")

    def solve(self, x, p, pinned=None, loose=False) -> Solution:
        pinned = self.pinned if pinned is None else pinned
        return newton_solve(self.mesh, self.params(p), self.terms, np.reshape(x, -1), pinned,
                            self.loose if loose else self.opts, self.reuse)

    def distances(self, X):
        return segment_distances(X, self.segments, within=self.seg_radius.max() + 0.05)[0] - self.seg_radius.min()

    def inflate(self, prior: Inflation | None = None) -> tuple[Solution, float]:
        """Inflate from the rest state, doubling the pressure until the membrane clears every support.

        ``prior``: an :class:`Inflation` of the same membrane (``key``) to replay (see there).
        Sets :attr:`inflation`. Returns (the inflated state, its pressure, Pa)."""
        sched = self.scene.schedule
        key = inflation_key(self.scene)
        if prior is not None and prior.key != key:
            raise ValueError("the inflation to replay belongs to another membrane, material, load or schedule")
        known = () if prior is None or prior.mesh is not self.mesh else prior.states
        p = sched.inflate_pressure
        pts = np.concatenate([s.array for s in self.scene.supports])
        R = self.seg_radius.max()
        x = self.mesh.V_rest  # each higher pressure starts from the last inflated state (continuation)
        states = []
        while p <= sched.max_inflate_pressure:
            if len(states) < len(known):  # replayed: the solution and the factor it left carried
                _, sol, carried = known[len(states)]
                if self.reuse is not None:
                    self.reuse.restore(carried)
            else:
                sol = self.solve(x, p)
                carried = None if self.reuse is None else self.reuse.snapshot()
            states.append((p, sol, carried))
            if sol.converged:
                x = sol.x
                above = height_at(sol.x, self.mesh.F, pts[:, [0, 2]]) - pts[:, 1]
                gap = self.distances(sol.x)
                if np.all(above > R + sched.clearance) and np.all(gap[~self.pinned] > sched.clearance):
                    self.inflation = Inflation(key, tuple(states), self.mesh) if len(states) > len(known) else prior
                    return sol, p
            p *= 2
        raise DeflationError(f"inflation up to {sched.max_inflate_pressure:g} Pa does not clear the supports: they stand "
                             "too high (lower them, or raise schedule.max_inflate_pressure)")

    def step_to(self, x, p):
        """Solve at pressure p from x; returns (solution, deepest penetration before projection, m),
        along the vertex paths too (``schedule.path_spacing``), or (None, inf)."""
        sol = self.solve(x, p, loose=True)
        if not sol.converged:
            return None, np.inf
        X = np.asarray(sol.x)
        depth = self.project(X).depth
        spacing = self.scene.schedule.path_spacing
        if spacing is not None:
            depth = np.maximum(depth, path_depth(x, X, ~self.pinned, self.segments, self.seg_radius, spacing))
        return sol, float(depth.max(initial=-np.inf))

    def project(self, X, X_prev=None):
        c = self.scene.contact
        return project_to_pipes(X, ~self.pinned, self.segments, self.seg_radius, c.tolerance,
                                self.mesh.edges if c.test == "edge" else None,
                                X_prev if c.projection == "path" else None, self.scene.edge_depth)

    def project_and_pin(self, sol, p, step_index, polish: bool = True, x_prev=None) -> Solution:
        """Project and pin penetrating vertices and re-solve until none penetrates.

        ``polish``: resolve the settled state to the scene's full tolerance (the
        final state); intermediate load steps keep the loose tolerance.
        ``x_prev``: (n, 3) state at the start of the load step (for ``contact.projection = "path"``).
        """
        polished = not polish
        for _ in range(self.scene.contact.max_rounds):
            X = np.asarray(sol.x).copy()
            hit, proj, seg, _, touched = self.project(X, x_prev)
            if not hit.any():
                if polished:
                    return sol
                sol, polished = self.solve(X, p), True  # resolve the settled state to full tolerance
                if not sol.converged:
                    raise DeflationError(f"final solve at {p:g} Pa failed: {sol.status.name}")
                continue
            if self.history is not None:
                k = np.nonzero(hit)[0]
                self.history.append(dict(x=X.copy(), p=float(p), pinned=self.pinned.copy(), hit=k, seg=seg[k],
                                         stuck=proj[k], touched=touched[k], start=self.start))
            X[hit] = proj[hit]
            self.pinned = self.pinned | hit
            self.curve[hit] = self.seg_curve[seg[hit]]
            self.events += [dict(step=step_index, pressure=float(p), vertex=int(v), curve=int(self.curve[v]),
                                 position=X[v].tolist()) for v in np.nonzero(hit)[0]]
            sol, polished = self.solve(X, p, loose=True), not polish
            if not sol.converged:
                raise DeflationError(f"re-solve after contact projection failed at {p:g} Pa: {sol.status.name}")
        raise DeflationError(f"contact did not settle after {self.scene.contact.max_rounds} projection rounds at {p:g} Pa")

    def lower(self, sol, p_from, p_to, stop=None):
        """Deflate from the state ``sol`` at ``p_from`` to ``p_to`` (< p_from) in adaptive steps.

        ``stop(sol) -> bool`` ends the descent early (sensor mode). Returns (solution, pressure).
        """
        sched, limit = self.scene.schedule, self.scene.penetration_limit
        step = sched.step
        p = p_from
        while p > p_to + 1e-9:
            p_next = max(p - step, p_to)
            trial, depth = self.step_to(sol.x, p_next)
            too_deep = sched.adaptive and depth > limit
            if (trial is None or too_deep) and step > sched.min_step * (1 + 1e-9):
                step = max(step / 2, sched.min_step)
                continue
            if trial is None:
                raise DeflationError(f"Newton failed at {p_next:g} Pa even with the minimum step {sched.min_step:g} Pa")
            n_before, n_history = len(self.events), len(self.history or ())
            saved = self.pinned.copy(), self.curve.copy()
            self.start = (np.asarray(sol.x), p, saved[0])
            try:
                new = self.project_and_pin(trial, p_next, len(self.steps), polish=p_next <= p_to + 1e-9,
                                           x_prev=np.asarray(sol.x))
            except DeflationError:
                if step <= sched.min_step * (1 + 1e-9):
                    raise
                # a re-solve after projection failed (e.g. a slack membrane near p = 0):
                # undo this step's contacts and retry with half the load step
                self.pinned, self.curve = saved
                del self.events[n_before:]
                if self.history is not None:
                    del self.history[n_history:]
                step = max(step / 2, sched.min_step)
                continue
            sol = new
            self.steps.append(dict(pressure=float(p_next), iterations=int(trial.iterations),
                                   new_contacts=len(self.events) - n_before, max_penetration_m=max(depth, 0.0)))
            if self.bar is not None:
                self.bar.update(1)
                self.bar.set_postfix(p=f"{p_next:.1f} Pa", contacts=int((self.curve >= 0).sum()))
            p = p_next
            if sched.adaptive and depth < limit / 4:
                step = min(2 * step, sched.step)
            if stop is not None and stop(sol):
                break
        return sol, p

    def result(self, sol, p, p_inflate, timings, sensor_height=None) -> DeflationResult:
        if self.bar is not None:
            self.bar.close()
        return DeflationResult(sol, self.pinned.copy(), self.curve.copy(), float(p), float(p_inflate),
                               tuple(self.events), tuple(self.steps), timings, sensor_height,
                               None if self.history is None else tuple(self.history), self.inflation)


def deflate(scene: MachineScene, p=None, sensor: Sensor | None = None, *,
            progress: bool = False, record: bool = False, inflation: Inflation | None = None) -> DeflationResult:
    """Run the machine: inflate, then deflate onto the supports.

    Args:
        scene: the :class:`~flexmold_jax.machine.MachineScene`.
        p: final pressure, Pa (default ``scene.pressure``).
        sensor: a :class:`Sensor`: deflate until the membrane height there
            reaches ``sensor.height`` (the reported pressure is the one that does it).
        progress: tqdm bar over load steps.
        record: keep the contact history (``DeflationResult.history``) for
            :func:`~flexmold_jax.machine.history.support_tangent` (mode a).
        inflation: the :class:`Inflation` of an earlier run on the same membrane
            (``DeflationResult.inflation``), replayed instead of solved again: the same
            result as a run from scratch, without the inflation's solves.

    Returns:
        :class:`DeflationResult`. Raises :class:`DeflationError` when the
        supports cannot be cleared or a step cannot be solved.
    """
    if p is not None and sensor is not None:
        raise ValueError("give at most one of p and sensor")
    if record and sensor is not None:
        raise ValueError("record=True is not supported in sensor mode (its bisection rewinds the contact history)")
    t0 = time.perf_counter()
    run = MachineRun(scene, progress, record)
    sol, p_inf = run.inflate(inflation)
    t1 = time.perf_counter()
    if sensor is None:
        p_final = scene.pressure if p is None else float(p)
        if not np.isfinite(p_final) or p_final >= p_inf:
            raise ValueError(f"the final pressure must be finite and below the inflation pressure {p_inf:g} Pa, found {p_final}")
        sol, p_end = run.lower(sol, p_inf, p_final)
        return run.result(sol, p_end, p_inf, dict(inflate=t1 - t0, deflate=time.perf_counter() - t1,
                                                  total=time.perf_counter() - t0))
    sol, p_end, h = _sensor_descent(run, sol, p_inf, sensor)
    return run.result(sol, p_end, p_inf, dict(inflate=t1 - t0, deflate=time.perf_counter() - t1,
                                              total=time.perf_counter() - t0), sensor_height=h)


def _sensor_descent(run: MachineRun, sol, p_inf, sensor: Sensor):
    """Deflate until the height at the sensor drops to sensor.height, then bisect the last step."""
    F = run.mesh.F
    h_of = lambda s: float(height_at(s.x, F, [[sensor.x, sensor.z]])[0])
    if not np.isfinite(h_of(sol)):
        raise ValueError(f"sensor point ({sensor.x}, {sensor.z}) lies outside the membrane")
    if h_of(sol) <= sensor.height:
        raise DeflationError(f"the inflated membrane is already below the sensor target {sensor.height} m")
    prev = {"sol": sol, "p": p_inf, "pinned": run.pinned.copy(), "curve": run.curve.copy(), "n_events": 0}

    def stop(s):
        if h_of(s) <= sensor.height:
            return True
        prev.update(sol=s, p=run.steps[-1]["pressure"], pinned=run.pinned.copy(), curve=run.curve.copy(),
                    n_events=len(run.events))
        return False

    s, p = run.lower(sol, p_inf, sensor.p_limit, stop=stop)
    if h_of(s) > sensor.height:
        raise DeflationError(f"the sensor height {sensor.height} m is not reached down to {sensor.p_limit:g} Pa")
    lo, hi = p, prev["p"]  # height(lo) <= target < height(hi)
    h_lo, h_hi = h_of(s), h_of(prev["sol"])
    best, side = s, 0
    for _ in range(40):  # regula falsi (Illinois): the height is smooth in p between contact events
        if abs(h_of(best) - sensor.height) <= sensor.tol or hi - lo < 1e-6:
            break
        mid = hi - (h_hi - sensor.height) * (hi - lo) / (h_hi - h_lo)
        mid = min(max(mid, lo + 1e-3 * (hi - lo)), hi - 1e-3 * (hi - lo))
        run.pinned, run.curve = prev["pinned"].copy(), prev["curve"].copy()
        del run.events[prev["n_events"]:]
        trial, _ = run.step_to(prev["sol"].x, mid)
        if trial is None:
            raise DeflationError(f"Newton failed at {mid:g} Pa during the sensor search")
        trial = run.project_and_pin(trial, mid, len(run.steps), x_prev=np.asarray(prev["sol"].x))
        best, p, h_mid = trial, mid, h_of(trial)
        if h_mid > sensor.height:
            hi, h_hi = mid, h_mid
            prev.update(sol=trial, p=mid, pinned=run.pinned.copy(), curve=run.curve.copy(), n_events=len(run.events))
            h_lo = h_lo if side != 1 else sensor.height + 0.5 * (h_lo - sensor.height)
            side = 1
        else:
            lo, h_lo = mid, h_mid
            h_hi = h_hi if side != -1 else sensor.height + 0.5 * (h_hi - sensor.height)
            side = -1
    return best, p, h_of(best)
