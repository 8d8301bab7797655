"""Can a design's boards be cut from flat MDF? Re-simulate it with each board flattened.

    python benchmarks/flat_boards.py [--config experiments/configs/tp2.toml]
        [--design benchmarks/results/table1/TP2] [--out benchmarks/results/flat_boards_tp2.json]

The machine's boards are flat CNC-cut MDF (paper Sec. 6.1), so each centerline must lie in a
plane; the design loop's default directions (``curve_directions = "plane"``) do not keep it
there. This benchmark takes a design's extracted curves (``curves.csv`` and ``metrics.json`` in
``--design``, as ``flexmold design`` writes them), projects each board onto its best-fit plane (a
corner node two boards share onto both planes), re-simulates both the design as extracted
and the flattened one from scratch at the design's p* on the config's mesh, re-fits the pose
by ICP as the verification does, and writes Table-1 MAE / MAX for both to ``--out``. A third
case, ``rebanded``, re-simulates the design as extracted on a mesh whose fine bands are placed around the extracted boards (the design's mesh
has them around the initial boards, which the extracted ones may have left): the check that the
verification does not depend on where the bands lie.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from flexmold_jax.design.parametrization import plane_fit
from flexmold_jax.design.pipeline import initial_design
from flexmold_jax.design.pressure import Target
from flexmold_jax.design.search import with_curves
from flexmold_jax.experiment import load_design_config
from flexmold_jax.output import write_json

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from deflation import design_file, reverify  # noqa: E402


def flattened(curves):
    """Each (m, 3) curve projected onto its best-fit plane; shared corner ends onto both planes.
    Returns (curves, per board: max distance from its plane before, m)."""
    planes = [plane_fit(c) for c in curves]
    flat = [c - np.outer((c - o) @ n, n) for c, (o, n) in zip(curves, planes)]
    for i, j in ((i, j) for i in range(len(curves)) for j in range(i + 1, len(curves))):
        for ei in (0, -1):
            for ej in (0, -1):
                if np.linalg.norm(curves[i][ei] - curves[j][ej]) < 1e-9:
                    A = np.stack([planes[i][1], planes[j][1]])
                    b = np.array([planes[i][1] @ planes[i][0], planes[j][1] @ planes[j][0]])
                    P = curves[i][ei]
                    flat[i][ei] = flat[j][ej] = P - A.T @ np.linalg.solve(A @ A.T, A @ P - b)
    return flat, [float(np.abs((c - o) @ n).max()) for c, (o, n) in zip(curves, planes)]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", type=Path, default=ROOT / "experiments" / "configs" / "tp2.toml")
    ap.add_argument("--design", type=Path, default=ROOT / "benchmarks" / "results" / "table1" / "TP2",
                    help="folder with the design's curves.csv and metrics.json (default: the stored TP2 result)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "flat_boards_tp2.json")
    args = ap.parse_args()
    cfg = load_design_config(args.config)
    name = cfg.panel.name
    panel = cfg.panel.load()
    scene0 = initial_design(panel, cfg.scene(), cfg.design)[0]  # the mesh the design ran on
    metrics = json.loads(design_file(args.design, name, "metrics.json").read_text())
    table = np.genfromtxt(design_file(args.design, name, "curves.csv"), delimiter=",", names=True)
    curves = [np.stack([table["x_m"], table["y_m"], table["z_m"]], 1)[table["curve"] == i]
              for i in range(len(scene0.supports))]
    flat, off = flattened(curves)
    R, t = np.asarray(metrics["pose"]["R"]), np.asarray(metrics["pose"]["t_m"])
    target = Target.from_panel(panel, R, t, samples=cfg.design.target_samples)
    rel = lambda q: str(q.resolve().relative_to(ROOT)) if q.resolve().is_relative_to(ROOT) else str(q)
    out = dict(config=rel(args.config), design=rel(args.design),
               p_star_pa=metrics["p_star_pa"], reported_verification_mae_mm=metrics["verification"]["mae_mm"],
               off_plane_mm=[1e3 * d for d in off],
               flattening_moves_mm=[1e3 * float(np.linalg.norm(f - c, axis=1).max()) for f, c in zip(flat, curves)])
    designed = with_curves(scene0, curves).supports
    rebanded = dataclasses.replace(scene0, membrane=scene0.membrane.with_bands(designed))
    out["outside_bands"] = list(scene0.membrane.outside_bands(designed, scene0.contact_radius(0)))
    for label, base, cs in (("as_designed", scene0, curves), ("flattened", scene0, flat),
                            ("rebanded", rebanded, curves)):
        t0 = time.perf_counter()
        scene = with_curves(base, cs)
        _, m, _ = reverify(scene, metrics["p_star_pa"], target, R, t, cfg.design.ablation.icp_dofs)
        out[label] = dict(mae_mm=m["mae_mm"], max_mm=m["max_mm"], n_vertices=scene.mesh.n_vertices,
                          seconds=time.perf_counter() - t0)
        print(f"{label}: MAE {m['mae_mm']:.3f} mm, MAX {m['max_mm']:.2f} mm", flush=True)
    write_json(args.out, out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
