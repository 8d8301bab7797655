"""Does the test of the vertex paths (``Schedule.path_spacing``) change a finished design's verification?

    python benchmarks/path_check.py experiments/configs/tp4.toml OUT/TP4/checkpoint.npz \
        [--out benchmarks/results/path_check_tp4.json]

The design's best round (its curves and p*, from the checkpoint ``design_mold`` writes) is
re-simulated from scratch twice on the design's own mesh (the config's membrane with bands
around the Weingarten supports, as ``design_mold`` builds it): with the path test (the
default) and without it (``path_spacing = None``: only the end points of each load step are
tested). Each result is posed by ICP from the design's pose and scored
with the Table-1 metrics; the JSON holds both, the contact counts per board, the largest
vertex distance between the two membranes, and the times.
"""
from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np

from flexmold_jax.design.checkpoint import load_checkpoint
from flexmold_jax.design.pipeline import initial_design
from flexmold_jax.design.pressure import Target
from flexmold_jax.design.search import with_curves
from flexmold_jax.experiment import load_design_config
from flexmold_jax.output import write_json
from deflation import reverify


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("config", type=Path)
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    cfg = load_design_config(args.config)
    saved = load_checkpoint(args.checkpoint)
    if saved is None or "best" not in saved["meta"]:
        raise SystemExit(f"{args.checkpoint}: no checkpoint with a verified round")
    best = saved["meta"]["best"]
    panel = cfg.panel.load()
    scene0, init, _, _ = initial_design(panel, cfg.scene(), cfg.design)
    curves = [saved[f"best_curve_{i}"] for i in range(saved["meta"]["n_curves"])]
    scene = with_curves(scene0, curves)
    target = Target.from_panel(panel, np.asarray(best["R"]), np.asarray(best["t"]), samples=cfg.design.target_samples)
    out, states = dict(config=str(args.config), checkpoint=str(args.checkpoint), round=best["round"],
                       p_star_pa=best["p"], recorded_verification_mae_mm=best["metrics"]["verification"]["mae_mm"],
                       runs={}), {}
    for name, spacing in (("path test", scene.schedule.path_spacing), ("end points only", None)):
        sc = dataclasses.replace(scene, schedule=dataclasses.replace(scene.schedule, path_spacing=spacing))
        ver, m, seconds = reverify(sc, best["p"], target, target.R, target.t, cfg.design.ablation.icp_dofs)
        states[name] = ver.x
        out["runs"][name] = dict(path_spacing_m=spacing, seconds=seconds, load_steps=len(ver.steps),
                                 contacts_per_board=[int(np.sum(ver.contact_curve == i)) for i in range(len(curves))],
                                 mae_mm=m["mae_mm"], max_mm=m["max_mm"], metrics=m)
        print(f"{name:16s}: MAE {m['mae_mm']:.4f} mm, MAX {m['max_mm']:.3f} mm, {len(ver.steps)} load steps, "
              f"{seconds:.0f} s")
    a, b = states.values()
    out["max_vertex_difference_mm"] = float(np.linalg.norm(a - b, axis=1).max() * 1e3)
    print(f"largest vertex difference {out['max_vertex_difference_mm']:.4f} mm; "
          f"recorded verification {out['recorded_verification_mae_mm']:.4f} mm")
    if args.out is not None:
        write_json(args.out, out)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
