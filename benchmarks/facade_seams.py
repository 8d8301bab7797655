"""Where a facade's seams stand after its passes: each membrane's tilt at its edges and its distance to
the consensus it was given.

    python benchmarks/facade_seams.py OUT [--config experiments/configs/facade.toml]
                                          [--results benchmarks/results/facade]

``OUT`` is the folder of ``flexmold facade CONFIG --out OUT``. From the seam samples every pass's
panels wrote into their ``run.json`` (``OUT/passes/<k>/<panel>/`` and the last pass in
``OUT/<panel>/``) it measures, per seam and pass:

* each membrane's **tilt** along the edge: the angle between its normal and the design surface's
  (mean, max, degrees); a kink is the two tilts meeting;
* from pass 1 on, each membrane's **distance to the consensus** it was given (the midpoint of the
  two membranes of the pass before, mean over the band, mm) and how far it **moved** from the pass
  before (mm).

Writes ``seam_analysis.json`` into ``--results`` and prints a table.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from flexmold_jax import experiment
from flexmold_jax.design import facade_seams
from flexmold_jax.geometry import panels
from flexmold_jax.output import write_json

ROOT = Path(__file__).resolve().parents[1]


def design_normals(points) -> np.ndarray:
    """(k, 3) unit normals of the facade design surface at facade points (k, 3)."""
    S, h = panels.facade_surface(), 3 * panels.HALF_WIDTH
    u, v = (points[:, 0] + h) / (2 * h), (h - points[:, 2]) / (2 * h)
    d = S.derivatives(u, v, 1)
    n = np.cross(np.asarray(d[(1, 0)]), np.asarray(d[(0, 1)]))
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path, help="the folder of flexmold facade --out")
    ap.add_argument("--config", type=Path, default=ROOT / "experiments" / "configs" / "facade.toml")
    ap.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "results" / "facade")
    args = ap.parse_args()
    cfg = experiment.load_facade_config(args.config)
    seams = facade_seams([panels.get(n) for n in cfg.panels], cfg.seams)
    earlier = args.out / "passes"
    folders = sorted(earlier.iterdir(), key=lambda p: int(p.name)) if earlier.is_dir() else []
    passes = [{n: json.loads((f / n / "run.json").read_text()) for n in cfg.panels} for f in folders + [args.out]]
    k, r = cfg.seams.samples, cfg.seams.rows
    edge = slice((r // 2) * k, (r // 2 + 1) * k)
    rows = []
    for s in seams:
        n_design = design_normals(s.edge)
        rec = dict(seam=s.key, passes=[])
        for j, now in enumerate(passes):
            q = {n: np.asarray(now[n]["seam_samples"][s.key][0]) for n in (s.a, s.b)}
            normal = {n: np.asarray(now[n]["seam_samples"][s.key][1])[edge] for n in (s.a, s.b)}
            entry = {}
            for n in (s.a, s.b):
                tilt = np.degrees(np.arccos(np.clip(np.abs(np.sum(normal[n] * n_design, axis=1)), 0.0, 1.0)))
                entry[n] = dict(tilt_mean_deg=float(tilt.mean()), tilt_max_deg=float(tilt.max()))
                if j > 0:
                    before = {m: np.asarray(passes[j - 1][m]["seam_samples"][s.key][0]) for m in (s.a, s.b)}
                    c = 0.5 * (before[s.a] + before[s.b])
                    entry[n]["to_consensus_mm"] = float(1e3 * np.linalg.norm(q[n] - c, axis=1).mean())
                    entry[n]["moved_mm"] = float(1e3 * np.linalg.norm(q[n] - before[n], axis=1).mean())
            rec["passes"].append(entry)
        rows.append(rec)
        last = rec["passes"][-1]
        print(f"{s.key}: tilt {s.a} {last[s.a]['tilt_mean_deg']:.2f}, {s.b} {last[s.b]['tilt_mean_deg']:.2f} deg"
              + (f"; to the consensus {last[s.a]['to_consensus_mm']:.3f} / {last[s.b]['to_consensus_mm']:.3f} mm, "
                 f"moved {last[s.a]['moved_mm']:.3f} / {last[s.b]['moved_mm']:.3f} mm" if len(passes) > 1 else ""))
    write_json(args.results / "seam_analysis.json", dict(seams=rows, passes=len(passes), out=str(args.out)))
    print(f"wrote {args.results}/seam_analysis.json")


if __name__ == "__main__":
    main()
