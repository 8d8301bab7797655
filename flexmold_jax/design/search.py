"""The design's start: the first deflation, the pose and p*, and the boards' height (Sec. 4.2, Eq. 7, 11).

Height and pressure both set how far the membrane sags between the boards, and
the machine's pressure range is narrow (-600 to -2000 Pa). With ``h0 =
"search"``, :func:`height_search` starts at the height of the initial supports
(Eq. 7, clipped to ``max_h0``) and moves the boards and the panel by ``h0_step``
while p* sits on a bound of ``p_bounds``: up while the panel wants less suction
than the machine gives, down while it wants more. It stops when p* lies inside
the range, when D at p* and the fitted pose stops falling, or at the end of
``h0_range``. Each height tried costs one deflation.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..machine.deflate import deflate
from ..machine.history import support_tangent
from ..machine.scene import MachineScene, Support
from .metrics import table1_metrics
from .options import DesignOptions
from .pressure import Target, frozen_contact_pressure
from .step import FrozenContact
from .supports import arc_centroid

__all__ = ["start_design", "height_search", "pressure_search", "support_height", "pipes", "with_curves",
           "interior_seed", "chosen_lift", "history_tangent"]

_H_TOL = 1e-9  # m: heights this close to an end of h0_range count as inside (sums of steps round)


def pipes(curves, radius: float) -> tuple[Support, ...]:
    """Supports of bullnose radius ``radius`` (m) around the centerlines ``curves`` ((m, 3) each, m)."""
    return tuple(Support(tuple(map(tuple, np.asarray(c, dtype=float).tolist())), radius) for c in curves)


def with_curves(scene: MachineScene, curves) -> MachineScene:
    """``scene`` with its supports replaced by pipes of its radius around ``curves`` ((m, 3) each, m)."""
    return dataclasses.replace(scene, supports=pipes(curves, scene.supports[0].radius))


def support_height(scene: MachineScene) -> float:
    """Height y of the support centerlines' arc-length centroid, m (the h0 of Eq. 7)."""
    return float(arc_centroid([s.array for s in scene.supports])[1])


def interior_seed(target: Target) -> np.ndarray:
    """(2,) x-z centre of the posed target, m: a point inside the contact ring."""
    return target.panel_posed[:, [0, 2]].mean(axis=0)


def pressure_search(model: FrozenContact, state, opts: DesignOptions):
    """p* on the frozen-contact model with the options' bounds, tolerance and pose rule."""
    refit = opts.icp and opts.ablation.pressure_pose == "refit"
    return frozen_contact_pressure(model, state, bounds=opts.p_bounds, tol=opts.p_tol, refit=refit)[0]


def start_design(scene: MachineScene, target: Target, opts: DesignOptions, inflation=None, machine=deflate):
    """Deflate at ``scene.pressure``, build the frozen-contact model on it, fit the pose and p*.

    ``inflation``: an earlier run's :class:`~flexmold_jax.machine.deflate.Inflation` of this
    membrane, replayed (the same deflation as from scratch); ``machine``: the machine
    (:func:`~flexmold_jax.machine.deflate` or a stand-in of its signature). Returns
    (deflation, model, state)."""
    first = machine(scene, p=scene.pressure, progress=opts.progress, inflation=inflation)
    model = FrozenContact(scene, first.x, first.pinned, first.contact_curve, opts, interior_seed(target),
                          opts.trust_radius)
    state = model.start(first.pressure, target)
    if opts.icp:
        state = model.icp(state)
    if opts.optimize_pressure:
        state = pressure_search(model, state, opts)
    return first, model, state


def _lifted(scene: MachineScene, target: Target, dy: float):
    """``scene`` with every support, and ``target`` with its pose, raised by ``dy``, m."""
    up = np.array([0.0, dy, 0.0])
    return with_curves(scene, [s.array + up for s in scene.supports]), target.with_pose(target.R, target.t + up)


def height_search(scene: MachineScene, target: Target, opts: DesignOptions, machine=deflate):
    """The boards' height for ``h0 = "search"`` (module docstring), from the supports of ``scene``.

    Returns (deflation, model, state, scene, records) of the height chosen; ``records`` as
    ``DesignResult.h0_search``. A failed deflation at the first height is raised; at a
    later one it ends the search. Every height replays the first one's inflation. ``machine``: as
    :func:`start_design`.
    """
    lo, hi = opts.p_bounds
    base = support_height(scene)
    records, best, lift, direction, inflation = [], None, 0.0, 0.0, None
    while True:
        sc, tg = _lifted(scene, target, lift)
        try:
            first, model, state = start_design(sc, tg, opts, inflation, machine)
            inflation = first.inflation
        except (ValueError, ArithmeticError, RuntimeError) as err:
            if best is None:
                raise
            records.append(dict(lift_m=lift, error=str(err).splitlines()[0], chosen=False))
            break
        D = model.objective(state.x, state.target)
        mae = table1_metrics(state.x, sc.mesh.F, state.target.panel_posed)["mae_mm"]
        records.append(dict(lift_m=lift, p_star_pa=float(state.p), D=float(D), mae_mm=float(mae), chosen=False))
        if best is not None and not D < best[-1]:
            break
        best = (first, model, state, sc, len(records) - 1, D)
        move = 1.0 if state.p >= hi - opts.p_tol else -1.0 if state.p <= lo + opts.p_tol else 0.0
        if move == 0.0 or move == -direction:
            break
        direction, lift = move, lift + move * opts.h0_step
        if not opts.h0_range[0] - _H_TOL <= base + lift <= opts.h0_range[1] + _H_TOL:  # ends included
            break
    first, model, state, sc, k, _ = best
    records[k]["chosen"] = True
    return first, model, state, sc, tuple(records)


def chosen_lift(records) -> float:
    """The lift of the height the search kept (``DesignResult.h0_search``), m; 0 without a search."""
    return next((r["lift_m"] for r in records if r["chosen"]), 0.0)


def history_tangent(scene: MachineScene, deflation, opts: DesignOptions, machine=deflate):
    """The contact-history tangent of ``deflation`` for ``contact_motion = "history"`` (else None);
    a deflation kept without its history (a checkpoint's best round) is recorded again on
    ``machine`` (as :func:`start_design`)."""
    if opts.ablation.contact_motion != "history":
        return None
    if deflation.history is None:
        deflation = machine(scene, p=deflation.pressure, progress=opts.progress, record=True)
    return support_tangent(scene, deflation)
