"""One verification deflation of a shipped design: where its time goes, and what it counts.

    python benchmarks/deflation.py [--panel TP4] [--label NAME] [--compare X.npy] [--save X.npy]

Rebuilds the scene of a shipped Table-1 design (``experiments/configs/<panel>.toml``, the
support curves and p* stored in ``benchmarks/results/table1_default/<result>/``, the mesh's
bands placed around those curves) and runs the machine from scratch to p*: the verification
re-simulation that takes most of a design's time. Records the wall time and its phases
(inflation, deflation; the Newton phases summed over every solve; the contact queries), and
the counts that do not depend on the machine's load: load steps, contact events, Newton
solves and iterations, Cholesky factorisations and chord solves. ``--compare`` gives the
largest vertex distance to a membrane saved before (``--save``), m: a change that should not
alter the result is checked with it (also over the panel region alone). Appends to benchmarks/results/deflation.json.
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
from flexmold_jax.experiment import load_design_config
from flexmold_jax.machine import Support

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = {"TP1": "tp1_shipped_session18", "TP2": "tp2_shipped_session18",
           "TP3": "tp3_shipped_session18", "TP4": "tp4_shipped_session18"}


def shipped_scene(panel: str):
    """(scene with the shipped design's supports, its p*, Pa)."""
    d = ROOT / "benchmarks" / "results" / "table1_default" / SHIPPED[panel]
    C = np.loadtxt(d / f"{panel}_curves.csv", delimiter=",", skiprows=1)
    metrics = json.loads((d / f"{panel}_metrics.json").read_text())
    supports = tuple(Support(tuple(map(tuple, C[C[:, 0] == i][:, 2:5].tolist())), 0.005)
                     for i in np.unique(C[:, 0]).astype(int))
    scene = load_design_config(ROOT / "experiments" / "configs" / f"{panel.lower()}.toml").machine.scene(supports)
    return replace(scene, membrane=scene.membrane.with_bands(supports)), float(metrics["p_star_pa"])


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
    ap.add_argument("--panel", default="TP4", choices=sorted(SHIPPED))
    ap.add_argument("--label", default="", help="a name for this run in the JSON")
    ap.add_argument("--exact-pins", action="store_true",
                    help="contact.exact_pins on (chord steps hold newly pinned DOFs exactly; the config's setting otherwise)")
    ap.add_argument("--chord-contraction", type=float,
                    help="contact.chord_contraction (the config's otherwise)")
    ap.add_argument("--compare", type=Path, help="a membrane (n, 3) saved by --save: report the largest difference")
    ap.add_argument("--save", type=Path, help="save the final membrane (n, 3) here (.npy)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "deflation.json")
    args = ap.parse_args()

    scene, p_star = shipped_scene(args.panel)
    if args.exact_pins:
        scene = replace(scene, contact=replace(scene.contact, exact_pins=True))
    if args.chord_contraction is not None:
        scene = replace(scene, contact=replace(scene.contact, chord_contraction=args.chord_contraction))
    deflate_mod = importlib.import_module("flexmold_jax.machine.deflate")
    contact_mod = importlib.import_module("flexmold_jax.machine.contact")
    count = collections.Counter()
    _counting(deflate_mod, "newton_solve", count, "newton_solve")
    _counting(deflate_mod, "project_to_pipes", count, "contact_projection")
    _counting(contact_mod, "segment_distances", count, "segment_distances")
    t = time.perf_counter()
    res = fm.deflate(scene, p=p_star)
    total = time.perf_counter() - t
    record = dict(label=args.label, panel=args.panel, p_star_pa=p_star, n_vertices=int(scene.mesh.n_vertices),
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
