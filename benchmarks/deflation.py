"""One verification deflation of a Table-1 design: where its time goes, and what it counts.

    python benchmarks/deflation.py [--panel TP4] [--design DIR] [--layout strips|grid] [--warm] [--label NAME]
                                   [--compare X.npy] [--save X.npy]

Rebuilds the scene of a Table-1 design (``experiments/configs/<panel>.toml``, the support
curves and p* of ``--design``, by default the stored result ``benchmarks/results/table1/<panel>/``
(its ``curves.csv`` and ``metrics.json``), the mesh's bands placed around those curves) and runs
the machine from scratch to p*: the verification
re-simulation that takes most of a design's time. Records the wall time and its phases
(inflation, deflation; the Newton phases summed over every solve; the contact queries), and
the counts that do not depend on the machine's load: load steps, contact events, Newton
solves and iterations, Cholesky factorisations and chord solves. ``--compare`` gives the
largest vertex distance to a membrane saved before (``--save``), m: a change that should not
alter the result is checked with it (also over the panel region alone). Appends to
benchmarks/results/deflation.json (``--out``).
"""
from __future__ import annotations

import argparse
import collections
import importlib
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

import flexmold_jax as fm
from flexmold_jax.design.icp import icp_pose
from flexmold_jax.design.metrics import table1_metrics
from flexmold_jax.experiment import load_design_config
from flexmold_jax.machine import Support

ROOT = Path(__file__).resolve().parents[1]
TABLE1 = ROOT / "benchmarks" / "results" / "table1"  # the current Table-1 designs, one folder per panel
PANELS = ("TP1", "TP2", "TP3", "TP4")


def design_file(folder: Path, panel: str, name: str) -> Path:
    """``folder/name`` (what ``flexmold design`` writes), or ``folder/<panel>_<name>`` if only that exists."""
    f = Path(folder) / name
    alt = Path(folder) / f"{panel}_{name}"
    return alt if not f.is_file() and alt.is_file() else f


def table1_scene(panel: str, design: Path | None = None):
    """(scene with the design's supports, its p*, Pa). ``design``: the design's folder
    (default: the stored Table-1 result ``benchmarks/results/table1/<panel>/``)."""
    d = TABLE1 / panel if design is None else Path(design)
    C = np.loadtxt(design_file(d, panel, "curves.csv"), delimiter=",", skiprows=1)
    metrics = json.loads(design_file(d, panel, "metrics.json").read_text())
    supports = tuple(Support(tuple(map(tuple, C[C[:, 0] == i][:, 2:5].tolist())), 0.005)
                     for i in np.unique(C[:, 0]).astype(int))
    scene = replace(load_design_config(ROOT / "experiments" / "configs" / f"{panel.lower()}.toml").machine,
                    supports=supports)
    return replace(scene, membrane=scene.membrane.with_bands(supports)), float(metrics["p_star_pa"])


def reverify(scene, p, target, R, t, icp_dofs):
    """A design's boards re-simulated as its verification does: ``scene`` deflated from scratch to ``p`` Pa,
    the target's pose re-fitted by ICP from (R, t), scored with the Table-1 metrics. Returns (the deflation,
    the metrics, the deflation's seconds)."""
    t0 = time.perf_counter()
    ver = fm.deflate(scene, p=p)
    seconds = time.perf_counter() - t0
    res = icp_pose(ver.x, scene.mesh.F, target.points, R, t, target.weights, dofs=icp_dofs)
    metrics = table1_metrics(ver.x, scene.mesh.F, target.with_pose(res.R, res.t).posed,
                             bbox=np.ptp(target.points, axis=0))
    return ver, metrics, seconds


def _counting(module, name, counter, key):
    """Wrap ``module.name`` so that its calls and seconds add up in ``counter[key]``."""
    fn = getattr(module, name)

    def wrapped(*a, **k):
        t = time.perf_counter()
        out = fn(*a, **k)
        counter[key + "_calls"] += 1
        counter[key + "_s"] += time.perf_counter() - t
        if hasattr(out, "stats"):  # a Newton solve
            counter["newton_iterations"] += out.iterations
            counter.update({k: v for k, v in out.stats.items() if isinstance(v, int)})
            counter.update({"newton_" + k + "_s": v for k, v in out.timings.items() if k != "total"})
        return out

    setattr(module, name, wrapped)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--panel", default="TP4", choices=PANELS, help="the config experiments/configs/<panel>.toml")
    ap.add_argument("--design", type=Path, default=None,
                    help="folder with the design's curves.csv and metrics.json (default benchmarks/results/table1/<panel>)")
    ap.add_argument("--label", default="", help="a name for this run in the JSON")
    ap.add_argument("--exact-pins", action="store_true",
                    help="contact.exact_pins on (chord steps hold newly pinned DOFs exactly; the config's setting otherwise)")
    ap.add_argument("--chord-contraction", type=float,
                    help="contact.chord_contraction (the config's otherwise)")
    ap.add_argument("--layout", choices=("strips", "grid"),
                    help="membrane.layout, the refinement along the boards (the config's otherwise)")
    ap.add_argument("--warm", action="store_true",
                    help="deflate once untimed first: the record is then the warm time that a design's later "
                         "verifications see (compiled programs and the mesh's caches in place)")
    ap.add_argument("--compare", type=Path, help="a membrane (n, 3) saved by --save: report the largest difference")
    ap.add_argument("--save", type=Path, help="save the final membrane (n, 3) here (.npy)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "deflation.json")
    args = ap.parse_args()

    scene, p_star = table1_scene(args.panel, args.design)
    if args.exact_pins:
        scene = replace(scene, contact=replace(scene.contact, exact_pins=True))
    if args.chord_contraction is not None:
        scene = replace(scene, contact=replace(scene.contact, chord_contraction=args.chord_contraction))
    if args.layout is not None:
        scene = replace(scene, membrane=replace(scene.membrane, layout=args.layout))
    deflate_mod = importlib.import_module("flexmold_jax.machine.deflate")
    contact_mod = importlib.import_module("flexmold_jax.machine.contact")
    count = collections.Counter()
    _counting(deflate_mod, "newton_solve", count, "newton_solve")
    _counting(deflate_mod, "project_to_pipes", count, "contact_projection")
    _counting(contact_mod, "segment_distances", count, "segment_distances")
    if args.warm:
        fm.deflate(scene, p=p_star)
        count.clear()
    t = time.perf_counter()
    res = fm.deflate(scene, p=p_star)
    total = time.perf_counter() - t
    design = TABLE1 / args.panel if args.design is None else args.design
    design = design.resolve()
    record = dict(label=args.label, panel=args.panel,
                  design=str(design.relative_to(ROOT)) if design.is_relative_to(ROOT) else str(design),
                  p_star_pa=p_star, n_vertices=int(scene.mesh.n_vertices), layout=scene.membrane.layout, warm=args.warm,
                  reuse_factor=scene.contact.reuse_factor, exact_pins=scene.contact.exact_pins,
                  chord_contraction=scene.contact.chord_contraction,
                  wall_s=total, phases_s=res.timings, load_steps=len(res.steps), contact_events=len(res.events),
                  inflate_pressure_pa=res.inflate_pressure, counts={k: v for k, v in count.items() if not k.endswith("_s")},
                  seconds={k: round(v, 3) for k, v in count.items() if k.endswith("_s")},
                  when=time.strftime("%Y-%m-%d %H:%M:%S"))
    if args.compare is not None:
        diff = np.linalg.norm(res.x - np.load(args.compare), axis=1)
        record["max_difference_m"] = float(diff.max())
        record["panel_max_difference_m"] = float(diff[scene.panel_mask()].max())
    if args.save is not None:
        np.save(args.save, res.x)
    runs = json.loads(args.out.read_text()) if args.out.exists() else []
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(runs + [record], indent=1) + "\n")
    print(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
