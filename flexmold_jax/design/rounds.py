"""The design rounds (paper Sec. 5.4 and the verification of Sec. 6): steps, verification, trust radius.

A round runs local-global steps (:mod:`.step`, :mod:`.optimizers`) on the
frozen-contact model of a deflated state until D stops decreasing (``rel_tol``)
or ``max_steps``, extracts the support curves and re-simulates the machine from
scratch with them (the verification, always reported beside the optimised
result). The next round starts from that re-simulated state, searching p* again
(``pressure_each_round``).

With a ``trust_radius`` the machine is the truth and the radius follows the ratio
test: the ratio of the machine's decrease of D (the verification against the
membrane the round started on) to the decrease the model predicted. A round that
verifies no better than the best so far is discarded: the next restarts from the
best round with the radius a quarter of the discarded round's largest node move.
A kept round whose ratio is above 3/4 and whose move reached the radius doubles
it; a kept round with a poor ratio keeps it (the first round is always kept, and
the machine's own jumps, 0.01-0.05 mm, would otherwise shrink it on noise).
A round whose verification fails (the machine's Newton does not settle on its boards) is
discarded the same way. ``max_restarts`` discarded rounds in a row, or a gain below
``round_tol``, end the design. ``keep_best`` returns the best round. Boards whose extracted ends cross at a
shared corner are trimmed to meet there
(:func:`~flexmold_jax.geometry.polyline.trim_at_crossings`).

Between rounds, the machine search (:mod:`.machine_search`, ``search``) steps on
the machine's own response to the boards' plan moves, which the frozen-contact
model gets wrong; the next round starts from the best design it found.
"""
from __future__ import annotations

import dataclasses
import time
import warnings
from dataclasses import dataclass

import numpy as np

from ..geometry.polyline import trim_at_crossings
from ..machine.deflate import DeflationError, deflate
from ..machine.scene import MachineScene
from .checkpoint import Progress, load_checkpoint, restore, save_checkpoint
from .icp import icp_pose
from .machine_search import machine_search
from .metrics import distances, table1_metrics
from .optimizers import optimizer_for
from .options import DesignOptions
from .pressure import Target, objective_at
from .result import DesignResult, RoundOutcome
from .search import (chosen_lift, height_search, history_tangent, interior_seed, pressure_search, start_design,
                     support_height, with_curves)
from .step import FrozenContact

__all__ = ["optimize_supports"]


@dataclass(frozen=True)
class _Verified:
    """A round's verification: the deflation, its re-fitted pose, the metrics it adds, and its D."""

    deflation: object
    pose: tuple
    fixed_pose: dict
    refitted: dict
    D: float


def optimize_supports(scene: MachineScene, target: Target, options: DesignOptions | None = None, *,
                      checkpoint=None, resume: bool = False, machine=None) -> DesignResult:
    """The simulation-based part of the design, from the supports of ``scene`` and the pose of ``target``.

    Deflate at ``scene.pressure`` (at each height of the ``h0`` search), find p* and the
    pose, then run the rounds (module docstring). Arguments as
    :func:`~flexmold_jax.design.design_mold`; ``init`` and ``fit`` of the result are None.
    ``machine``: the machine every deflation runs on, ``machine(scene, p=, progress=, record=,
    inflation=) -> DeflationResult`` (default :func:`~flexmold_jax.machine.deflate`).
    """
    opts = options or DesignOptions()
    machine = deflate if machine is None else machine
    timings = dict(weingarten=0.0, forward=0.0, optimize=0.0, extract=0.0, verify=0.0)
    t0 = time.perf_counter()
    h_start = support_height(scene)
    bbox = np.ptp(target.points[:target.n_panel], axis=0)
    F = scene.mesh.F
    metric = lambda x, tg: table1_metrics(x, F, tg.panel_posed, bbox=bbox)

    saved = load_checkpoint(checkpoint) if (resume and checkpoint is not None) else None
    t1 = time.perf_counter()
    inflation = None  # the membrane's inflation, once a deflation has made it (replayed by the next)
    if saved is None:
        prog, model, state, snapshots, inflation = _begin(scene, target, opts, metric, machine)
        best = None
    else:
        prog, model, state, snapshots, best = restore(saved, scene, target, opts, machine)
    timings["forward"] = time.perf_counter() - t1
    # the checkpoint of a state of the current round (model and best: this function's current ones)
    save = (lambda st: save_checkpoint(checkpoint, prog, model, st, snapshots, best)) if checkpoint is not None \
        else (lambda st: None)
    opt = optimizer_for(opts, model.param.n_dofs)
    bar = _bar(opts.progress, opts.max_steps * opts.rounds)
    last, verified, final_scene, curves = best, None, None, None

    def outcome():  # what the design reports of the current round (copied: later rounds move on)
        return RoundOutcome(round=prog.round, curves=curves, p=float(state.p), target=state.target,
                            scene=final_scene, x=state.x.copy(), metrics=dict(prog.metrics),
                            verification=None if verified is None else verified.deflation,
                            verification_pose=None if verified is None else verified.pose,
                            mae=float("nan") if verified is None else verified.refitted["mae_mm"])

    while True:
        t2 = time.perf_counter()
        state = _steps(model, state, opt, prog, opts, metric, snapshots, bar, save)
        prog.metrics["optimized"] = metric(state.x, state.target)
        timings["optimize"] += time.perf_counter() - t2
        t3 = time.perf_counter()
        curves = trim_at_crossings(model.curves(state))  # boards that cross at a corner meet there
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
        try:
            verified = _verify(machine, final_scene, state, target, opts, metric, inflation)
        except DeflationError as err:  # the machine did not settle on these boards: a discarded round
            if best is None or prog.radius is None:
                raise
            warnings.warn(f"design round {prog.round}: the verification failed ({err}); the round is discarded",
                          RuntimeWarning, stacklevel=2)
            moved = model.moved(state)
            prog.rounds.append(dict(optimized=prog.metrics["optimized"], verification=None, error=str(err),
                                    trust_radius_m=model.radius, moved_m=moved, ratio=None,
                                    boards_outside_bands=list(outside)))
            timings["verify"] += time.perf_counter() - t4
            prog.restarts += 1
            if (moved == 0.0 or prog.round + 1 >= opts.rounds
                    or (opts.max_restarts is not None and prog.restarts >= opts.max_restarts)):
                break
            radius = _next_radius(prog.radius, moved, None, False, opts.ablation.trust_update)
            model, state = _next_round(best, opts, radius, prog, target.weights, machine)
            save(state)
            continue
        inflation = verified.deflation.inflation
        prog.metrics["verification_fixed_pose"] = verified.fixed_pose
        prog.metrics["verification"] = verified.refitted
        moved = model.moved(state)
        # the ratio test: from the machine membrane the round's model was built on, the verified
        # decrease of D against the model's (each at its re-fitted pose where the rounds fit it)
        before = model.objective(model.x0, _refit(model.x0, model.mesh, state.target, target, opts)
                                 if opts.icp else state.target)
        predicted = before - model.objective(state.x, state.target)
        ratio = (before - verified.D) / predicted if predicted > 0 else None  # None: no decrease predicted
        prog.rounds.append(dict(optimized=prog.metrics["optimized"], verification=verified.refitted,
                                trust_radius_m=model.radius, moved_m=moved, ratio=ratio,
                                boards_outside_bands=list(outside)))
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
        # next round: the machine's own state with the extracted pipes; a round that verified worse
        # is discarded (restart from the best one); the radius follows the ratio test
        src = last if improved else best
        if radius is not None:
            if moved == 0.0 and not improved:
                break  # the round moved nothing: no smaller radius changes it
            radius = _next_radius(radius, moved, ratio, improved, opts.ablation.trust_update)
        if prog.round + 2 == opts.rounds and opts.final_trust_radius is not None:
            radius = min(radius, opts.final_trust_radius)
        if opts.search.steps:
            t5 = time.perf_counter()
            found, record = _machine_search(machine, src, opts, metric, inflation)
            prog.rounds[-1]["machine_search"] = record
            timings["search"] = timings.get("search", 0.0) + time.perf_counter() - t5
            if found is not None:
                src = found
                if found.mae < best.mae - 1e-6:
                    best = found
        model, state = _next_round(src, opts, radius, prog, target.weights, machine)
        save(state)
    bar.close()
    timings["total"] = time.perf_counter() - t0
    if best is None:  # no verification: the last round
        best = last = outcome()
    out = best if opts.keep_best else last
    tg = dataclasses.replace(out.target, weights=target.weights)  # Eq. 13's weights, not a round's reweighting
    searched = tuple(prog.h0_search)
    return DesignResult(curves=out.curves, p_star=out.p, R=tg.R, t=tg.t, scene=out.scene, membrane=out.x,
                        metrics=out.metrics, history=tuple(prog.history), snapshots=tuple(snapshots), timings=timings,
                        init=None, fit=None, verification=out.verification, target=tg,
                        h0=h_start + chosen_lift(searched), h0_eq7=float("nan"), rounds=tuple(prog.rounds),
                        verification_pose=out.verification_pose, chosen_round=out.round, h0_search=searched)


def _next_radius(radius: float, moved: float, ratio: float, kept: bool, rule: str) -> float:
    """The trust radius after a round that moved its nodes by at most ``moved`` (m), with the ratio
    ``ratio`` of verified to predicted decrease (None: none predicted); ``kept``: it verified better than the best before;
    ``rule``: ``Ablations.trust_update``."""
    if not kept:
        return (0.25 if rule == "ratio" else 0.5) * moved
    if rule == "ratio" and ratio is not None and ratio > 0.75 and moved > 0.9 * radius:
        return 2.0 * radius
    return radius


def _machine_search(machine, src: RoundOutcome, opts: DesignOptions, metric, inflation):
    """The machine search from the verified round ``src``: (its best design as a :class:`RoundOutcome`,
    or None when no step lowered D; the record kept in ``DesignResult.rounds``)."""
    o = opts.search
    tg = src.target.with_pose(*src.verification_pose)
    res = machine_search(machine, src.scene, src.verification, tg, src.p, step=o.fd_step, radius=o.radius,
                         evaluations=o.steps, tol=o.tol, workers=o.workers, icp_dofs=opts.ablation.icp_dofs,
                         inflation=inflation)
    b = res.best
    m = metric(b.deflation.x, b.target)
    record = dict(status=res.status, deflations=res.deflations, D_start=res.start.D, D=b.D, verification=m,
                  coefficients_m=b.u.tolist(),
                  steps=[{k: v for k, v in st.items() if k != "u"} for st in res.steps])
    if b is res.start:
        return None, record
    metrics = dict(src.metrics, verification=m, verification_fixed_pose=m)
    return RoundOutcome(round=src.round, curves=b.curves, p=src.p, target=b.target, scene=b.scene,
                        x=np.asarray(b.deflation.x), metrics=metrics, verification=b.deflation,
                        verification_pose=(b.target.R, b.target.t), mae=m["mae_mm"]), record


def _begin(scene: MachineScene, target: Target, opts: DesignOptions, metric, machine):
    """The first round's model and state, the progress record that starts the rounds, the snapshots,
    and the first deflation's :class:`~flexmold_jax.machine.deflate.Inflation`."""
    if opts.h0 == "search":
        first, model, state, scene, searched = height_search(scene, target, opts, machine)
    else:
        (first, model, state), searched = start_design(scene, target, opts, machine=machine), ()
    if opts.ablation.contact_motion == "history":  # the first round's model: a recorded deflation at p*
        first = machine(scene, p=state.p, progress=opts.progress, record=True)
        model = FrozenContact(scene, first.x, first.pinned, first.contact_curve, opts, interior_seed(state.target),
                              opts.trust_radius, tangent=history_tangent(scene, first, opts, machine))
        state = model.start(first.pressure, state.target)
        if opts.icp:
            state = model.icp(state)
    if opts.objective_power != 2:
        state = state.replace(target=_reweighted(state.target, state.x, scene.mesh.F, target.weights,
                                                 opts.objective_power))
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


def _verify(machine, final_scene: MachineScene, state, target: Target, opts: DesignOptions, metric,
            inflation) -> _Verified:
    """Re-simulate the machine from scratch with the round's curves at its p*, and re-fit the pose.
    ``inflation``: the design's earlier inflation of this membrane, replayed (it does not depend on
    the supports: the run is the same as from scratch, without the inflation's solves)."""
    ver = machine(final_scene, p=state.p, progress=opts.progress, record=opts.ablation.contact_motion == "history",
                  inflation=inflation)
    refit = _refit(ver.x, final_scene.mesh, state.target, target, opts)
    # D as the rounds see it: at the re-fitted pose where the rounds fit the pose, else at the design's
    return _Verified(ver, (refit.R, refit.t), metric(ver.x, state.target), metric(ver.x, refit),
                     objective_at(final_scene.mesh, ver.x, refit if opts.icp else state.target))


def _refit(x, mesh, posed: Target, target: Target, opts: DesignOptions) -> Target:
    """``posed`` (a round's target) at the pose ICP fits to the membrane x (n, 3), from its own pose,
    with ``target``'s weights (Eq. 13's, as the Table-1 verification)."""
    res = icp_pose(x, mesh.F, target.points, posed.R, posed.t, target.weights, dofs=opts.ablation.icp_dofs)
    return posed.with_pose(res.R, res.t)


def _reweighted(target: Target, x, F, weights, power: float) -> Target:
    """``target`` with the weights of Eq. 13 set for the objective sum_i w_i |e_i|^power: the
    least-squares weights ``weights`` (k,) times (|e_i| / e_rms)^(power - 2), with e_i the distances
    of the posed points to the membrane (x (n, 3), F) and |e_i| floored at e_rms / 4 (one
    iteratively reweighted least-squares step); ``power = 2``: ``weights`` unchanged."""
    if power == 2:
        return dataclasses.replace(target, weights=weights)
    e = distances(x, F, target.posed)
    rms = float(np.sqrt(np.sum(weights * e**2) / np.sum(weights)))
    if not rms > 0:
        return dataclasses.replace(target, weights=weights)
    w = weights * (np.maximum(e, 0.25 * rms) / rms) ** (power - 2)
    return dataclasses.replace(target, weights=w * (np.sum(weights) / np.sum(w)))


def _next_round(src: RoundOutcome, opts: DesignOptions, radius, prog: Progress, weights, machine):
    """The model and state of the next round, from the verified machine state of ``src``
    (``weights``: the target's least-squares weights, reweighted by ``objective_power``;
    ``machine``: as :func:`optimize_supports`)."""
    ver = src.verification
    prog.round, prog.step, prog.opt_state, prog.radius, prog.stepped = prog.round + 1, 0, None, radius, False
    prog.start = (ver.x, ver.pinned, ver.contact_curve, src.p)
    tg = _reweighted(src.target.with_pose(*src.verification_pose), ver.x, src.scene.mesh.F, weights,
                     opts.objective_power)
    model = FrozenContact(src.scene, ver.x, ver.pinned, ver.contact_curve, opts, interior_seed(tg), radius,
                          tangent=history_tangent(src.scene, ver, opts, machine))
    state = model.start(src.p, tg)
    if opts.optimize_pressure and opts.pressure_each_round:
        state = pressure_search(model, state, opts)
    return model, state


def _pose(target: Target) -> dict:
    return dict(R=np.asarray(target.R).tolist(), t=np.asarray(target.t).tolist())


def _bar(enabled, total):
    from tqdm.auto import tqdm
    return tqdm(total=total, desc="designing", unit="step", disable=not enabled)
