"""Checkpoints of a design: where the rounds stand, written atomically, and the resume from them.

A checkpoint (``.npz``) holds the :class:`Progress` record, the current round's
model start and design state, the step snapshots and the best verified round so
far (its final machine state, not its event log). It is written after every
step, when a round's steps end and when a round starts; a design resumed from it
continues as it would have, except that an optax optimiser restarts its own state.

Checkpoints carry a schema (:data:`SCHEMA`; one without is of the same layout, written before it
was recorded). :func:`load_checkpoint` refuses a damaged, truncated or foreign file, or one of
another schema, with a :class:`CheckpointError` that names the file and
what to do (delete it, or design without resuming); it never unpickles anything.
"""
from __future__ import annotations

import json
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..geometry.io import atomic_path
from ..machine.deflate import DeflationResult, deflate
from ..solve.solution import Solution, Status
from .options import DesignOptions
from .pressure import Target
from .result import RoundOutcome
from .search import history_tangent, interior_seed, with_curves
from .step import FrozenContact, LoopState

__all__ = ["SCHEMA", "CheckpointError", "Progress", "save_checkpoint", "load_checkpoint", "restore"]

SCHEMA = "flexmold_jax.checkpoint/1"
"""The schema of the checkpoints written here (``meta["schema"]``)."""

_META = ("round", "step", "opt_state", "history", "metrics", "rounds", "p", "radius", "restarts", "stepped",
         "h0_search", "start_p", "R", "t", "n_curves")
_ARRAYS = ("x", "start_x", "start_pinned", "start_curve", "snapshots")


class CheckpointError(ValueError):
    """A checkpoint that cannot be resumed from (damaged, truncated, foreign or of another schema)."""


@dataclass
class Progress:
    """Where the design's rounds stand (what a checkpoint saves besides the arrays).

    Attributes:
        round, step: the current round and its steps taken.
        opt_state: the optimiser's state in this round (eta, the damping mu, or optax's).
        history: per step, as ``DesignResult.history``.
        metrics: the Table-1 metrics so far ("initial", "optimized", "verification", ...).
        radius: the trust radius of this round, m (None: none).
        restarts: discarded rounds in a row.
        stepped: the round's steps have ended (a resume goes on to verify).
        h0_search: as ``DesignResult.h0_search``.
        rounds: per verified round, as ``DesignResult.rounds``.
        start: (x (n, 3), pinned (n,), contact ids (n,), p) of the deflation the round's model is built on.
    """

    round: int
    step: int
    opt_state: object
    history: list
    metrics: dict
    radius: float | None
    restarts: int
    stepped: bool
    h0_search: list
    rounds: list
    start: tuple


def save_checkpoint(path, prog: Progress, model: FrozenContact, state: LoopState, snapshots, best=None):
    """Write everything needed to continue the design, and the best verified round so far (npz, atomically)."""
    x0, pinned, curve, p = prog.start
    saved_opt = prog.opt_state if prog.opt_state is None or isinstance(prog.opt_state, float) else None
    meta = dict(schema=SCHEMA, round=prog.round, step=prog.step, opt_state=saved_opt, history=prog.history,
                metrics=prog.metrics,
                rounds=prog.rounds, p=state.p, radius=prog.radius, restarts=prog.restarts, stepped=prog.stepped,
                h0_search=prog.h0_search, start_p=float(p), R=np.asarray(state.target.R).tolist(),
                t=np.asarray(state.target.t).tolist(), n_curves=len(model.scene.supports))
    arrays = {f"support_{i}": s.array for i, s in enumerate(model.scene.supports)}
    if state.nodes is not None:
        arrays["nodes"] = state.nodes
    if best is not None:
        ver = best.verification
        meta["best"] = dict(mae=best.mae, round=best.round, p=best.p, metrics=best.metrics,
                            R=np.asarray(best.target.R).tolist(), t=np.asarray(best.target.t).tolist(),
                            vR=np.asarray(best.verification_pose[0]).tolist(),
                            vt=np.asarray(best.verification_pose[1]).tolist(),
                            ver_p=ver.pressure, ver_p_inflate=ver.inflate_pressure)
        arrays.update({f"best_curve_{i}": c for i, c in enumerate(best.curves)},
                      best_x=best.x, best_ver_x=ver.x, best_ver_pinned=ver.pinned, best_ver_curve=ver.contact_curve)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, meta=json.dumps(meta), x=state.x, start_x=x0, start_pinned=pinned, start_curve=curve,
                     snapshots=np.asarray(snapshots), **arrays)


def load_checkpoint(path) -> dict | None:
    """The arrays of a checkpoint and its "meta" record, or None when ``path`` does not exist.

    Raises :class:`CheckpointError` for a file that is not a complete checkpoint of :data:`SCHEMA`."""
    path = Path(path)
    if not path.exists():
        return None
    fix = "delete it, or run the design without --resume to start afresh"
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        meta = json.loads(str(data["meta"]))
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, TypeError) as err:
        what = "not a checkpoint" if isinstance(err, KeyError) else "damaged or truncated"
        raise CheckpointError(f"checkpoint {path} is {what} ({type(err).__name__}); {fix}") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"checkpoint {path} is not a checkpoint (its record is no table); {fix}")
    if meta.get("schema", SCHEMA) != SCHEMA:  # none: written before the schema was recorded, the same layout
        raise CheckpointError(f"checkpoint {path} has schema {meta['schema']!r}, not {SCHEMA!r} (another version "
                              f"wrote it); {fix}")
    n = meta.get("n_curves")
    missing = [k for k in _META if k not in meta] + [k for k in _ARRAYS if k not in data]
    missing += [f"support_{i}" for i in range(n if isinstance(n, int) else 0) if f"support_{i}" not in data]
    if missing:
        shown = ", ".join(missing[:3]) + (f" and {len(missing) - 3} more" if len(missing) > 3 else "")
        raise CheckpointError(f"checkpoint {path} is incomplete or not a design's checkpoint (no {shown}); {fix}")
    data["meta"] = meta
    return data


def restore(saved: dict, scene, target: Target, opts: DesignOptions, machine=deflate):
    """(progress, model, state, snapshots, best) from a loaded checkpoint, on ``scene``'s machine
    (``machine``: what re-records the start's deflation for ``contact_motion = "history"``)."""
    meta = saved["meta"]
    sc = with_curves(scene, [saved[f"support_{i}"] for i in range(meta["n_curves"])])
    tangent = None
    if opts.ablation.contact_motion == "history":  # the event log is not saved: record the start's deflation again
        start = machine(sc, p=meta["start_p"], record=True)
        if not np.array_equal(start.pinned, saved["start_pinned"]):
            warnings.warn("resume: the re-recorded deflation has another contact set than the checkpoint's start",
                          RuntimeWarning, stacklevel=3)
        tangent = history_tangent(sc, start, opts, machine)
    tg = target.with_pose(np.asarray(meta["R"]), np.asarray(meta["t"]))
    model = FrozenContact(sc, saved["start_x"], saved["start_pinned"], saved["start_curve"], opts, interior_seed(tg),
                          meta["radius"], tangent=tangent)
    state = LoopState(saved["x"].copy(), meta["p"], tg, saved["nodes"].copy() if "nodes" in saved else None)
    prog = Progress(round=meta["round"], step=meta["step"], opt_state=meta["opt_state"], history=meta["history"],
                    metrics=meta["metrics"], radius=meta["radius"], restarts=meta["restarts"], stepped=meta["stepped"],
                    h0_search=meta["h0_search"], rounds=meta["rounds"],
                    start=(saved["start_x"], saved["start_pinned"], saved["start_curve"], meta["start_p"]))
    best = None
    if "best" in meta:
        b = meta["best"]
        curves = [saved[f"best_curve_{i}"] for i in range(meta["n_curves"])]
        ver = DeflationResult(Solution(saved["best_ver_x"], Status.CONVERGED, 0, float("nan"), float("nan")),
                              saved["best_ver_pinned"], saved["best_ver_curve"], b["ver_p"], b["ver_p_inflate"])
        best = RoundOutcome(b["round"], curves, b["p"], target.with_pose(np.asarray(b["R"]), np.asarray(b["t"])),
                            with_curves(scene, curves), saved["best_x"], b["metrics"], ver,
                            (np.asarray(b["vR"]), np.asarray(b["vt"])), b["mae"])
    return prog, model, state, list(saved["snapshots"]), best
