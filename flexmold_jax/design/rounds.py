"""The design rounds (paper Sec. 5.4 and the verification of Sec. 6): steps, verification, trust radius.

A round runs local-global steps (:mod:`.step`, :mod:`.optimizers`) on the
frozen-contact model of a deflated state until D stops decreasing (``rel_tol``)
or ``max_steps``, extracts the support curves and re-simulates the machine from
scratch with them (the verification, always reported beside the optimised
result). The next round starts from that re-simulated state, searching p* again
(``pressure_each_round``). With a ``trust_radius`` the machine is the truth: a
round whose verification is no better than the best so far is discarded, and the
next restarts from the best round with the radius halved to the discarded
round's largest node move; ``max_restarts`` discarded rounds in a row, or a gain
below ``round_tol``, end the design. ``keep_best`` returns the best round.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np

from ..machine.deflate import deflate
from ..machine.scene import MachineScene
from .checkpoint import Progress, load_checkpoint, restore, save_checkpoint
from .icp import icp_pose
from .metrics import table1_metrics
from .optimizers import optimizer_for
from .options import DesignOptions
from .pressure import Target
from .result import DesignResult, RoundOutcome
from .search import (chosen_lift, height_search, history_tangent, interior_seed, pressure_search, start_design,
                     support_height, with_curves)
from .step import FrozenContact

__all__ = ["optimize_supports"]


@dataclass(frozen=True)
class _Verified:
    """A round's verification: the deflation, its re-fitted pose, and the metrics it adds."""

    deflation: object
    pose: tuple
    fixed_pose: dict
    refitted: dict


def optimize_supports(scene: MachineScene, target: Target, options: DesignOptions | None = None, *,
                      checkpoint=None, resume: bool = False) -> DesignResult:
    """The simulation-based part of the design, from the supports of ``scene`` and the pose of ``target``.

    Deflate at ``scene.pressure`` (at each height of the ``h0`` search), find p* and the
    pose, then run the rounds (module docstring). Arguments as
    :func:`~flexmold_jax.design.design_mold`; ``init`` and ``fit`` of the result are None.
    """
    opts = options or DesignOptions()
    timings = dict(weingarten=0.0, forward=0.0, optimize=0.0, extract=0.0, verify=0.0)
    t0 = time.perf_counter()
    h_start = support_height(scene)
    bbox = np.ptp(target.points, axis=0)
    F = scene.mesh.F
    metric = lambda x, tg: table1_metrics(x, F, tg.posed, bbox=bbox)

    saved = load_checkpoint(checkpoint) if (resume and checkpoint is not None) else None
    t1 = time.perf_counter()
    inflation = None  # the membrane's inflation, once a deflation has made it (replayed by the next)
    if saved is None:
        prog, model, state, snapshots, inflation = _begin(scene, target, opts, metric)
        best = None
    else:
        prog, model, state, snapshots, best = restore(saved, scene, target, opts)
    timings["forward"] = time.perf_counter() - t1
    # the checkpoint of a state of the current round (model and best: this function's current ones)
    save = (lambda st: save_checkpoint(checkpoint, prog, model, st, snapshots, best)) if checkpoint is not None \
        else (lambda st: None)
    opt = optimizer_for(opts, model.param.n_dofs)
    bar = _bar(opts.progress, opts.max_steps * opts.rounds)
    last, verified, final_scene, curves = best, None, None, None

    def outcome():  # what the design reports of the current round (copied: later rounds move on)
        return RoundOutcome(prog.round, curves, float(state.p), state.target, final_scene, state.x.copy(),
                            dict(prog.metrics), None if verified is None else verified.deflation,
                            None if verified is None else verified.pose,
                            float("nan") if verified is None else verified.refitted["mae_mm"])

    while True:
        t2 = time.perf_counter()
        state = _steps(model, state, opt, prog, opts, metric, snapshots, bar, save)
        prog.metrics["optimized"] = metric(state.x, state.target)
        timings["optimize"] += time.perf_counter() - t2
        t3 = time.perf_counter()
        curves = model.curves(state)
        try:
            final_scene = with_curves(scene, curves)
        except ValueError as err:  # e.g. neighbouring boards crossed: no machine is built from these
            if best is None:
                raise ValueError(f"design round {prog.round}: the extracted supports are not a valid scene "
                                 f"({err}); try fewer steps (max_steps) or more smoothing") from err
            warnings.warn(f"design round {prog.round}: the extracted supports are not a valid scene ({err}); "
                          f"returning round {best.round}", RuntimeWarning, stacklevel=2)
            prog.rounds.append(dict(optimized=prog.metrics["optimized"], verification=None, error=str(err)))
            break
        timings["extract"] += time.perf_counter() - t3
        outside = scene.membrane.outside_bands(final_scene.supports, scene.contact_radius(0))
        if outside:
            warnings.warn(f"design round {prog.round}: board(s) {list(outside)} left the mesh's fine bands "
                          "(placed around the initial boards), so the membrane meets them on the coarser grid; "
                          "widen membrane.band_half_width", RuntimeWarning, stacklevel=2)
        if not opts.verify:
            break
        t4 = time.perf_counter()
        verified = _verify(final_scene, state, target, opts, metric, inflation)
        inflation = verified.deflation.inflation
        prog.metrics["verification_fixed_pose"] = verified.fixed_pose
        prog.metrics["verification"] = verified.refitted
        moved = model.moved(state)
        prog.rounds.append(dict(optimized=prog.metrics["optimized"], verification=verified.refitted,
                                trust_radius_m=model.radius, moved_m=moved, boards_outside_bands=list(outside)))
        timings["verify"] += time.perf_counter() - t4
        last = outcome()
        mae = last.mae
        improved = best is None or mae < best.mae - 1e-6  # 1 nm: ICP re-fits differ by ~1e-8 mm
        settled = (improved and best is not None and opts.round_tol is not None
                   and best.mae - mae < opts.round_tol * best.mae)
        if improved:
            best = last
        radius = prog.radius
        prog.restarts = 0 if improved or radius is None else prog.restarts + 1
        if (settled or prog.round + 1 >= opts.rounds
                or (opts.max_restarts is not None and prog.restarts >= opts.max_restarts)):
            break
        # next round: the machine's own state with the extracted pipes; with a trust radius, a round
        # that verified worse is discarded (restart from the best one, radius reduced)
        src = last
        if radius is not None and not improved:
            # half the discarded round's largest node move: half the radius alone repeats that
            # round exactly when the radius did not bind it
            if moved == 0.0:
                break  # the round moved nothing: no smaller radius changes it
            radius, src = 0.5 * moved, best
        if prog.round + 2 == opts.rounds and opts.final_trust_radius is not None:
            radius = min(radius, opts.final_trust_radius)
        model, state = _next_round(src, opts, radius, prog)
        save(state)
    bar.close()
    timings["total"] = time.perf_counter() - t0
    if best is None:  # no verification: the last round
        best = last = outcome()
    out = best if opts.keep_best else last
    tg = out.target
    searched = tuple(prog.h0_search)
    return DesignResult(out.curves, out.p, tg.R, tg.t, out.scene, out.x, out.metrics, tuple(prog.history),
                        tuple(snapshots), timings, None, None, out.verification, tg, h_start + chosen_lift(searched),
                        float("nan"), tuple(prog.rounds), out.verification_pose, out.round, searched)


def _begin(scene: MachineScene, target: Target, opts: DesignOptions, metric):
    """The first round's model and state, the progress record that starts the rounds, the snapshots,
    and the first deflation's :class:`~flexmold_jax.machine.deflate.Inflation`."""
    if opts.h0 == "search":
        first, model, state, scene, searched = height_search(scene, target, opts)
    else:
        (first, model, state), searched = start_design(scene, target, opts), ()
    if opts.ablation.contact_motion == "history":  # the first round's model: a recorded deflation at p*
        first = deflate(scene, p=state.p, progress=opts.progress, record=True)
        model = FrozenContact(scene, first.x, first.pinned, first.contact_curve, opts, interior_seed(state.target),
                              opts.trust_radius, tangent=history_tangent(scene, first, opts))
        state = model.start(first.pressure, state.target)
        if opts.icp:
            state = model.icp(state)
    m = metric(state.x, state.target)
    prog = Progress(round=0, step=0, opt_state=None, history=[], metrics={"initial": m}, radius=opts.trust_radius,
                    restarts=0, stepped=False, h0_search=list(searched), rounds=[],
                    start=(first.x, first.pinned, first.contact_curve, first.pressure))
    prog.history.append(dict(round=0, step=0, D=model.objective(state.x, state.target), eta=0.0, halvings=0,
                             pose=_pose(state.target), mae_mm=m["mae_mm"], boundary_mae_mm=m["boundary_mae_mm"],
                             seconds=0.0))
    return prog, model, state, [state.x.copy()], first.inflation


def _steps(model, state, opt, prog: Progress, opts: DesignOptions, metric, snapshots, bar, save):
    """The round's local-global steps until D stops falling or ``max_steps``; returns the state."""
    while prog.step < opts.max_steps and not prog.stepped:
        ts = time.perf_counter()
        if opts.icp:
            state = model.icp(state)
        D_before = model.objective(state.x, state.target)
        outcome, state, prog.opt_state = opt.step(model, state, prog.opt_state)
        if outcome is None:
            prog.stepped = True  # converged (or no descent): a resume with more steps verifies
            save(state)
            break
        D, size, halvings = outcome
        prog.step += 1
        m = metric(state.x, state.target)
        prog.history.append(dict(round=prog.round, step=len(prog.history), D=D, eta=size, halvings=halvings,
                                 pose=_pose(state.target), mae_mm=m["mae_mm"], boundary_mae_mm=m["boundary_mae_mm"],
                                 seconds=time.perf_counter() - ts))
        snapshots.append(state.x.copy())
        bar.update(1)
        bar.set_postfix(D=f"{D:.3e}", mae=f"{m['mae_mm']:.3f} mm")
        prog.stepped = D_before - D < opts.rel_tol * D_before  # a resume then goes straight to verifying
        save(state)
    return state


def _verify(final_scene: MachineScene, state, target: Target, opts: DesignOptions, metric, inflation) -> _Verified:
    """Re-simulate the machine from scratch with the round's curves at its p*, and re-fit the pose.
    ``inflation``: the design's earlier inflation of this membrane, replayed (it does not depend on
    the supports: the run is the same as from scratch, without the inflation's solves)."""
    ver = deflate(final_scene, p=state.p, progress=opts.progress, record=opts.ablation.contact_motion == "history",
                  inflation=inflation)
    res = icp_pose(ver.x, final_scene.mesh.F, target.points, state.target.R, state.target.t, target.weights,
                   dofs=opts.ablation.icp_dofs)
    return _Verified(ver, (res.R, res.t), metric(ver.x, state.target),
                     metric(ver.x, state.target.with_pose(res.R, res.t)))


def _next_round(src: RoundOutcome, opts: DesignOptions, radius, prog: Progress):
    """The model and state of the next round, from the verified machine state of ``src``."""
    ver = src.verification
    prog.round, prog.step, prog.opt_state, prog.radius, prog.stepped = prog.round + 1, 0, None, radius, False
    prog.start = (ver.x, ver.pinned, ver.contact_curve, src.p)
    tg = src.target.with_pose(*src.verification_pose)
    model = FrozenContact(src.scene, ver.x, ver.pinned, ver.contact_curve, opts, interior_seed(tg), radius,
                          tangent=history_tangent(src.scene, ver, opts))
    state = model.start(src.p, tg)
    if opts.optimize_pressure and opts.pressure_each_round:
        state = pressure_search(model, state, opts)
    return model, state


def _pose(target: Target) -> dict:
    return dict(R=np.asarray(target.R).tolist(), t=np.asarray(target.t).tolist())


def _bar(enabled, total):
    from tqdm.auto import tqdm
    return tqdm(total=total, desc="designing", unit="step", disable=not enabled)
