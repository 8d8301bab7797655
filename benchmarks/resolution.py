"""Run time against error for the default machine scene (issue: choose the default resolution).

    python benchmarks/resolution.py [--edges 0.02 0.015 0.01 0.0075 0.005 0.0035 0.0025] [--coarse 0.02]

The default scene (four gently curved supports around a 205 x 205 mm panel
region, p = -1000 Pa) is deflated on meshes whose edge length in the support
region is each of ``--edges`` (graded to ``--coarse`` toward the clamp). The
error of a run is the distance of its panel-region vertices to the finest
run's membrane (closest points on its triangles), mean and max in mm. Writes
benchmarks/results/resolution.json and resolution.png (time against error).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from flexmold_jax.design.objective import closest_points
from flexmold_jax.machine import MembraneConfig, deflate, default_scene
from flexmold_jax.output import atomic_path, write_json

ROOT = Path(__file__).resolve().parents[1]


def run(edge: float, coarse: float | None, cache: Path):
    """Deflate at one resolution; each run is cached (npz) so an interrupted study resumes."""
    scene = default_scene(membrane=MembraneConfig(edge=edge, coarse_edge=None if coarse is None or coarse <= edge
                                                  else coarse))
    path = cache / f"edge_{edge * 1e4:.0f}_coarse_{(coarse or 0) * 1e4:.0f}.npz"
    if path.exists():
        z = np.load(path)
        return scene, SimpleNamespace(x=z["x"], steps=range(int(z["steps"])), contact=z["contact"]), float(z["time"])
    t = time.perf_counter()
    res = deflate(scene)
    t = time.perf_counter() - t
    cache.mkdir(parents=True, exist_ok=True)
    np.savez(path, x=res.x, steps=len(res.steps), contact=res.contact, time=t)
    return scene, res, t


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--edges", type=float, nargs="*", default=[0.02, 0.015, 0.01, 0.0075, 0.005, 0.0035, 0.0025])
    ap.add_argument("--coarse", type=float, default=0.02, help="edge length toward the clamp, m")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "resolution.json")
    args = ap.parse_args()
    runs = []
    for e in sorted(args.edges, reverse=True):
        scene, res, t = run(e, args.coarse, args.out.parent / "resolution_runs")
        runs.append((e, scene, res, t))
        print(f"edge {e * 1e3:5.2f} mm: {scene.mesh.n_vertices:6d} vertices, {t:7.2f} s, "
              f"{len(res.steps)} steps, {int(res.contact.sum())} contacts")
    e_ref, sc_ref, ref, _ = runs[-1]
    rows = []
    for e, scene, res, t in runs:
        mask = scene.panel_mask()
        pts = res.x[mask]
        corr = closest_points(ref.x, sc_ref.mesh.F, pts)
        tri = ref.x[sc_ref.mesh.F[np.asarray(corr.face)]]
        proj = np.einsum("ij,ijk->ik", np.asarray(corr.bary), tri)
        d = np.linalg.norm(pts - proj, axis=1) * 1e3
        rows.append(dict(edge_m=e, n_vertices=scene.mesh.n_vertices, time_s=t, mean_error_mm=float(d.mean()),
                         max_error_mm=float(d.max()), steps=len(res.steps), contacts=int(res.contact.sum()),
                         reference_edge_m=e_ref))
        print(f"edge {e * 1e3:5.2f} mm: mean {d.mean():.4f} mm, max {d.max():.4f} mm, {t:.1f} s")
    ok = [r for r in rows[:-1] if r["mean_error_mm"] < 0.05]
    choice = min(ok, key=lambda r: r["time_s"]) if ok else None
    write_json(args.out, dict(coarse_edge_m=args.coarse, runs=rows, default_choice=choice))
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4))
    r = rows[:-1]
    ax.loglog([x["time_s"] for x in r], [x["mean_error_mm"] for x in r], "o-", label="mean")
    ax.loglog([x["time_s"] for x in r], [x["max_error_mm"] for x in r], "s--", label="max")
    for x in r:
        ax.annotate(f"{x['edge_m'] * 1e3:g} mm", (x["time_s"], x["mean_error_mm"]), fontsize=7)
    ax.axhline(0.05, color="gray", lw=0.8, ls=":")
    ax.set_xlabel("time per deflation [s]"); ax.set_ylabel("error vs finest [mm]"); ax.legend(); ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(args.out.with_suffix(".png")) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    print(f"default choice: {choice}; wrote {args.out}")


if __name__ == "__main__":
    main()
