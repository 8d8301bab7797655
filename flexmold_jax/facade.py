"""A facade of panels (paper Sec. 6.2) designed on a Dask cluster, neighbours designed together.

``flexmold facade CONFIG`` runs :func:`run_facade`:

1. **The check** (:func:`screen_facade`), before any simulation: each panel through
   :func:`~flexmold_jax.design.check_panel`. A Weingarten fit worse than ``screen_limit`` (rms)
   predicts a large error: the deflated membrane can at best be such a surface. For those panels
   other splits of the facade surface are checked (the window shifted by half a panel, and the
   panel cut in two halves) and the best reported: what would help.
2. **Pass 0**: every panel designed alone, as the paper does.
3. **Seam passes** 1..``seams.passes``: every panel continues its design from the previous pass
   (:func:`~flexmold_jax.design.redesign`, ``seams.rounds`` rounds) with its target extended by the
   consensus of each of its seams: the midpoint of the two neighbours' verified membranes of the
   previous pass, across a band either side of the edge (:mod:`flexmold_jax.design.seams`). All
   panels of a pass work from the same previous pass (block Jacobi), so each stays an independent
   task and the facade runs on any Dask cluster.
4. **The seams** after each pass: gap and kink per shared edge, from the samples each task takes
   of its own verified membrane along its seams, placed by its re-fitted pose.

Outputs: the last pass in ``OUT/<panel>/``, earlier ones in ``OUT/passes/<k>/<panel>/``;
``OUT/facade.json``, ``OUT/facade.md`` and ``OUT/assembled.png`` (:mod:`flexmold_jax.output.facade`).
"""
from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np

from .design import DesignStart, check_panel, redesign
from .design.seams import consensus_points, facade_seams, seam_metrics, surface_samples, to_facade, vertex_normals
from .experiment import DesignConfig, FacadeConfig, config_record, run_design
from .geometry import panels
from .output import write_json, write_text
from .output.facade import assembled_picture, facade_markdown

__all__ = ["PanelWork", "design_panel_task", "screen_facade", "run_facade"]


@dataclass(frozen=True)
class PanelWork:
    """What one facade task does besides designing its panel.

    Attributes:
        index: the pass.
        seams: the panel's :class:`~flexmold_jax.design.Seam` s, sampled on its verified membrane.
        start: :meth:`DesignStart.as_dict` of the panel's previous pass; None: design it alone from scratch.
        points: (j, 3) the seams' consensus points, panel frame, m (None: none).
        weight: their weight (:func:`~flexmold_jax.design.seams.seam_target`).
        rounds: design rounds of the continued design.
    """

    index: int = 0
    seams: tuple = ()
    start: dict | None = None
    points: np.ndarray | None = None
    weight: float = 0.0
    rounds: int | None = None


def _samples(design, offset, seams, k) -> dict:
    """The task's additions to its summary: its pass ``k``, the start of a next pass, the pose its
    membrane is placed by, and its verified membrane's samples of each seam (facade coordinates)."""
    start = DesignStart.from_design(design)
    out = dict(facade_pass=k, start=start.as_dict(), placed_pose=dict(R=start.R.tolist(), t=start.t.tolist()),
               seam_samples={})
    if design.verification is None:
        return out
    x = to_facade(design.verification.x, start.R, start.t, offset)
    F = design.scene.mesh.F
    normals = vertex_normals(x, F)
    for s in seams:
        q, n = surface_samples(x, F, s.points.reshape(-1, 3), normals)
        out["seam_samples"][s.key] = [q.tolist(), n.tolist()]
    return out


def design_panel_task(config: DesignConfig, out_dir: str, figures: bool = True, work: PanelWork | None = None) -> dict:
    """One facade task (runs on a dask worker): design a panel (``work.start``: continue it), write
    OUT/<panel>/, return its summary with the seam samples of ``work.seams``.

    Failures come back as ``{"panel": ..., "error": "..."}`` so one panel does not stop the facade.
    """
    w = work or PanelWork()
    t0 = time.perf_counter()
    try:
        design = None  # run_design's default: design_mold, alone from scratch
        if w.start is not None:
            start = DesignStart.from_dict(w.start)
            design = lambda panel, scene, options, **kw: redesign(panel, scene, start, options, points=w.points,
                                                                  weight=w.weight, rounds=w.rounds, **kw)
        offset = config.panel.load().offset
        return run_design(config, out_dir, progress=False, figures=figures, design=design,
                          annotate=lambda d: _samples(d, offset, w.seams, w.index))
    except Exception as err:  # reported per panel in facade.json / facade.md
        return dict(panel=config.panel.title, error=f"{type(err).__name__}: {err}", seconds=time.perf_counter() - t0,
                    out=str(out_dir), host=dict(node=platform.node(), pid=os.getpid()))
    finally:  # each panel's mesh compiles its own programs: a long-lived worker would keep them all
        jax.clear_caches()


def screen_facade(config: FacadeConfig) -> list[dict]:
    """The check of every panel (module docstring, 1.): per panel its Weingarten fit (rms, max, mm), the
    problems the initialisation finds, ``predicted_large``, and for those the better splits found."""
    scene, opts = config.panel_config(config.panels[0]).scene(), config.design
    limit_mm = 1e3 * config.screen_limit
    rows = []
    for name in config.panels:
        c = check_panel(panels.get(name), scene, opts)
        row = dict(panel=name, weingarten_rms_mm=c.weingarten_rms_mm, weingarten_max_mm=c.weingarten_max_mm,
                   problems=list(c.problems), predicted_large=bool(c.problems) or not c.weingarten_rms_mm <= limit_mm)
        if row["predicted_large"]:
            row["alternatives"] = _alternatives(name, scene, opts, config.panels)
        rows.append(row)
    return rows


def _alternatives(name, scene, opts, names) -> list[dict]:
    """Other splits of the facade around panel ``name``, each checked: the window shifted by half a panel
    (staying on the facade) and the panel cut in two halves; sorted by their worst Weingarten fit."""
    H = panels.HALF_WIDTH
    x0, _, z0 = panels.get(name).offset
    lo = min(min(panels.get(n).offset[k] for n in names) for k in (0, 2))
    hi = max(max(panels.get(n).offset[k] for n in names) for k in (0, 2))
    cands = []
    for dx in (-H / 2, 0.0, H / 2):
        for dz in (-H / 2, 0.0, H / 2):
            if (dx or dz) and lo - 1e-9 <= x0 + dx <= hi + 1e-9 and lo - 1e-9 <= z0 + dz <= hi + 1e-9:
                cands.append((f"shifted by ({1e3 * dx:+.0f}, {1e3 * dz:+.0f}) mm",
                              [panels.facade_window(x0 + dx, z0 + dz)]))
    for axis, label in ((0, "cut in two along x"), (1, "cut in two along z")):
        half = (H / 2, H) if axis == 0 else (H, H / 2)
        sides = [(x0 + s * H / 2, z0) if axis == 0 else (x0, z0 + s * H / 2) for s in (-1, 1)]
        cands.append((label, [panels.facade_window(cx, cz, half=half) for cx, cz in sides]))
    out = []
    for label, windows in cands:
        checks = [check_panel(w, scene, opts) for w in windows]
        out.append(dict(split=label, weingarten_rms_mm=[c.weingarten_rms_mm for c in checks],
                        problems=[p for c in checks for p in c.problems]))
    return sorted(out, key=lambda r: (bool(r["problems"]), max(r["weingarten_rms_mm"])))


def _work(name, k, prev, seams, config: FacadeConfig) -> PanelWork:
    """Panel ``name``'s task of pass ``k`` from the latest verified rows ``prev`` of the passes before."""
    mine = tuple(s for s in seams if name in (s.a, s.b))
    row = prev.get(name) or {}
    if k == 0 or "start" not in row:
        return PanelWork(index=k, seams=mine)  # alone (again, if it never succeeded)
    offset = np.asarray(panels.get(name).offset)
    pts = [consensus_points(prev[s.a]["seam_samples"][s.key], prev[s.b]["seam_samples"][s.key]) - offset
           for s in mine if all(s.key in (prev.get(n) or {}).get("seam_samples", {}) for n in (s.a, s.b))]
    o = config.seams
    return PanelWork(index=k, seams=mine, start=row["start"], points=np.concatenate(pts) if pts else None,
                     weight=o.weight, rounds=o.rounds)


def _run_pass(client, task, config: FacadeConfig, folder: Path, works, figs, skip_existing, progress, k):
    """One pass: every panel's task; returns (rows by panel, wall seconds, sum of the task seconds,
    the panels designed). ``skip_existing``: reuse a panel's run.json of this pass."""
    from dask.distributed import as_completed
    from tqdm.auto import tqdm

    rows, todo = {}, []
    for name in config.panels:
        done = folder / name / "run.json"
        rec = json.loads(done.read_text()) if skip_existing and done.is_file() else {}
        if rec.get("facade_pass", 0) == k and rec:
            rec.pop("config", None)
            rows[name] = dict(rec, reused=True)
        else:
            todo.append(name)
    t0 = time.perf_counter()
    futures = {}
    for name in todo:
        futures[client.submit(task, config.panel_config(name), str(folder / name), figs, works[name],
                              key=f"design-{name}" if k == 0 else f"seams{k}-{name}", pure=False)] = name
    bar = tqdm(total=len(futures), desc=f"facade pass {k}", unit="panel", disable=not progress)
    for fut in as_completed(futures):
        name = futures[fut]
        try:
            rows[name] = fut.result()
        except Exception as err:  # a worker died or the task raised
            rows[name] = dict(panel=name, error=f"{type(err).__name__}: {err}")
        bar.update(1)
        bar.set_postfix_str(f"{name}: {_status(rows[name])}")
    bar.close()
    wall = time.perf_counter() - t0
    return rows, wall, sum(float(rows[n].get("seconds") or 0.0) for n in todo), todo


def _seams(seams, rows) -> list[dict]:
    """Gap and kink of every seam whose two panels were verified."""
    out = []
    for s in seams:
        sa, sb = ((rows.get(n) or {}).get("seam_samples", {}).get(s.key) for n in (s.a, s.b))
        if sa is not None and sb is not None:
            out.append(seam_metrics(s, sa, sb))
    return out


def _status(r: dict) -> str:
    if r.get("error"):
        return "failed"
    m = (r.get("metrics") or {}).get("verification") or (r.get("metrics") or {}).get("optimized") or {}
    return f"MAE {m.get('mae_mm', float('nan')):.3f} mm"


def _public(row: dict) -> dict:
    """A panel row of facade.json: its summary without the data passed between passes."""
    return {k: v for k, v in row.items() if k not in ("start", "seam_samples")}


def run_facade(config: FacadeConfig, out_dir, *, workers: int | None = None, scheduler: str | None = None,
               task=design_panel_task, processes: bool = True, figures: bool | None = None,
               progress: bool = True, skip_existing: bool = False, picture: bool = True) -> dict:
    """Check, design and seam-design every facade panel with dask.distributed (module docstring);
    write OUT/facade.json, OUT/facade.md and OUT/assembled.png.

    Args:
        workers: LocalCluster workers (default ``config.workers``), one thread each.
        scheduler: address of a running scheduler (``Client(address)``) instead of a LocalCluster.
        task: the per-panel function ``task(DesignConfig, out_dir, figures, PanelWork) -> dict``.
        processes: LocalCluster workers as processes (True) or threads in this process.
        skip_existing: reuse the run.json of panels already designed in a pass's folder (up to the
            first pass that designs a panel again).
        picture: render OUT/assembled.png (pyvista, off screen).
    """
    from dask.distributed import Client, LocalCluster

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n_workers = int(workers or config.workers)
    if n_workers < 1:
        raise ValueError(f"--workers must be >= 1, found {n_workers}")
    figs = config.out.figures if figures is None else figures
    facade_panels = [panels.get(n) for n in config.panels]
    seams = facade_seams(facade_panels, config.seams)
    n_passes = config.seams.passes if seams else 0
    t_check = time.perf_counter()
    checks = screen_facade(config)
    check_s = time.perf_counter() - t_check
    t0 = time.perf_counter()
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=processes, dashboard_address=None)
        client = Client(cluster)
    # good: each panel's latest verified row (a panel whose pass failed keeps the one before)
    passes, rows, good, reuse = [], {}, {}, skip_existing
    try:
        t_ready = time.perf_counter()
        n_live = len(client.scheduler_info().get("workers", {})) if scheduler else n_workers
        for k in range(n_passes + 1):
            folder = out if k == n_passes else out / "passes" / str(k)
            works = {n: _work(n, k, good, seams, config) for n in config.panels}
            rows, wall, task_s, todo = _run_pass(client, task, config, folder, works, figs, reuse, progress, k)
            reuse = reuse and not todo  # a pass designed again: the passes after it start from it
            good.update({n: r for n, r in rows.items() if not r.get("error") and "start" in r})
            passes.append(dict(index=k, folder=str(folder), wall_s=wall, sum_task_s=task_s,
                               n_failed=sum(1 for r in rows.values() if r.get("error")), seams=_seams(seams, rows),
                               panels=[_pass_row(rows[n]) for n in config.panels]))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    wall = sum(p["wall_s"] for p in passes)
    task_s = sum(p["sum_task_s"] for p in passes)
    record = dict(panels=[_public(rows[n]) for n in config.panels], checks=checks, check_s=check_s,
                  seams=passes[-1]["seams"], passes=passes,
                  workers=n_live, scheduler=scheduler or "LocalCluster", processes=processes if not scheduler else None,
                  wall_s=wall, startup_s=t_ready - t0, sum_task_s=task_s,
                  parallel_efficiency=task_s / (wall * max(n_live, 1)) if wall > 0 and task_s > 0 else None,
                  n_failed=passes[-1]["n_failed"], config=config_record(config),
                  host=dict(node=platform.node(), cpus=os.cpu_count()))
    if picture and seams:
        placed = {n: (out / n / "verification.vtu", rows[n].get("placed_pose")) for n in config.panels}
        record["picture"] = assembled_picture(placed, seams, record["seams"], out / "assembled.png")
    write_json(out / "facade.json", record)
    write_text(out / "facade.md", facade_markdown(record))
    return record


def _pass_row(r: dict) -> dict:
    """A panel's entry in a pass of facade.json: its verified MAE / MAX and time."""
    v = (r.get("metrics") or {}).get("verification") or {}
    return dict(panel=r.get("panel"), mae_mm=v.get("mae_mm"), max_mm=v.get("max_mm"), seconds=r.get("seconds"),
                error=r.get("error"), reused=bool(r.get("reused")))

