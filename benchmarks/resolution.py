"""Run time against error for the default machine scene: the study that chose the default resolution.

    python benchmarks/resolution.py [--runs EDGE[:BAND[:STEP[:PEN[:PROJ[:PATTERN]]]]] ...] [--reference SPEC]
                                    [--coarse 0.03] [--corner-gap 0]

Each run deflates the default scene (four gently curved supports around a
205 x 205 mm panel region, meeting at the corners unless ``--corner-gap`` says
otherwise, p = -1000 Pa) on a graded mesh: EDGE (m) in the centre, growing to
``--coarse`` toward the clamp, refined across each support board as BAND says:
``ACROSSxALONG`` (m) a strip along each board with that node spacing across and
along it (``membrane.layout = "strips"``, ``band_edge``, ``band_along``; ACROSS
alone: the default ``band_along``), ``gACROSS`` tensor-grid bands of that
spacing (``layout = "grid"``), "-" no refinement. STEP (Pa), PEN (m), PROJ
("path" or "radial") and PATTERN ("alternating" or "regular") set
``schedule.step``, ``schedule.max_penetration``, ``contact.projection`` and
``membrane.pattern`` (empty: the defaults).
The error of a run is the distance of its panel-region vertices to the
reference run's membrane (closest points on its triangles), mean and max in mm.
Runs are cached as npz in ``benchmarks/results/resolution_runs/`` (gitignored),
so an interrupted study resumes. Writes benchmarks/results/resolution.json and
resolution.png (time against error).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from flexmold_jax.design.objective import closest_points
from flexmold_jax.machine import ContactConfig, MembraneConfig, Schedule, deflate, default_scene, square_supports
from flexmold_jax.output import atomic_path, write_json

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_RUNS = ["0.02:-", "0.01:g0.002", "0.01:g0.0015", "0.01:0.002x0.02", "0.01:0.002x0.01", "0.01:0.002x0.0075",
                "0.01:0.002x0.005", "0.015:0.002x0.005", "0.0075:0.002x0.005", "0.01:0.003x0.005", "0.01:0.0015x0.005",
                "0.01:0.002x0.01::0.0015", "0.01:0.002x0.01::0.0015:radial"]
REFERENCE = "0.005:0.001x0.005"
# The study's deflations factor the Hessian at every Newton iteration (no carried factor), as the
# stored resolution.json was made: its times compare meshes, not solver options.
STUDY_CONTACT = dict(reuse_factor=False, exact_pins=False)


def parse(spec: str, coarse: float):
    parts = spec.split(":") + [""] * 5
    sched, band = Schedule(), parts[1]
    layout = "grid" if band.startswith("g") else "strips"
    across, _, along = band.lstrip("g").partition("x")
    return dict(edge=float(parts[0]), band_edge=None if band in ("-", "") else float(across), layout=layout,
                band_along=float(along or MembraneConfig().band_along),
                step=float(parts[2] or sched.step), max_penetration=float(parts[3] or sched.max_penetration),
                projection=parts[4] or ContactConfig().projection, pattern=parts[5] or MembraneConfig().pattern,
                coarse=max(coarse, float(parts[0])))


def run(spec: str, coarse: float, cache: Path, corner_gap: float = 0.0):
    """Deflate one configuration; cached (npz)."""
    c = parse(spec, coarse)
    scene = default_scene(supports=square_supports(corner_gap=corner_gap),
                          membrane=MembraneConfig(edge=c["edge"], coarse_edge=c["coarse"], band_edge=c["band_edge"],
                                                  layout=c["layout"], band_along=c["band_along"], pattern=c["pattern"]),
                          schedule=Schedule(step=c["step"], max_penetration=c["max_penetration"]),
                          contact=ContactConfig(projection=c["projection"], **STUDY_CONTACT))
    band = ("none" if c["band_edge"] is None else
            f"{c['layout']}{c['band_edge']:g}x{c['band_along']:g}w{scene.membrane.band_half_width:g}")
    path = cache / (f"run_{c['edge']:g}_{band}_{c['step']:g}_{c['max_penetration']:g}_"
                    f"{c['projection']}{'' if c['pattern'] == 'alternating' else '_' + c['pattern']}"
                    f"_coarse_{c['coarse']:g}_gap{corner_gap:g}.npz")
    if path.exists():
        z = np.load(path)
        return scene, SimpleNamespace(x=z["x"], steps=range(int(z["steps"])), contact=z["contact"]), float(z["time"])
    t = time.perf_counter()
    res = deflate(scene)
    t = time.perf_counter() - t
    cache.mkdir(parents=True, exist_ok=True)
    np.savez(path, x=res.x, steps=len(res.steps), contact=res.contact, time=t)
    return scene, res, t


def default_run(cache: Path):
    """The default scene's deflation at the default resolution (the study's cached run).

    Returns (scene, result with ``x`` and ``contact``, seconds, pinned (n,) bool: contacts and clamp).
    """
    m = MembraneConfig()
    scene, res, t = run(f"{m.edge:g}:{m.band_edge:g}x{m.band_along:g}", m.coarse_edge, cache)
    assert scene.mesh.n_vertices == default_scene().mesh.n_vertices, "the cached run is not the default scene"
    return scene, res, t, np.asarray(res.contact) | scene.mesh.boundary_vertex


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", nargs="*", default=DEFAULT_RUNS, help="EDGE[:BAND[:STEP[:PEN]]] per run")
    ap.add_argument("--reference", default=REFERENCE, help="the run the others are compared with")
    ap.add_argument("--coarse", type=float, default=0.03, help="edge length toward the clamp, m")
    ap.add_argument("--corner-gap", type=float, default=0.0, help="how far the boards stop short of the corners, m")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "resolution.json")
    args = ap.parse_args()
    cache = args.out.parent / "resolution_runs"
    sc_ref, ref, t_ref = run(args.reference, args.coarse, cache, args.corner_gap)
    print(f"reference {args.reference}: {sc_ref.mesh.n_vertices} vertices, {t_ref:.1f} s")
    rows = []
    for spec in args.runs:
        scene, res, t = run(spec, args.coarse, cache, args.corner_gap)
        pts = res.x[scene.panel_mask()]
        corr = closest_points(ref.x, sc_ref.mesh.F, pts)
        proj = np.einsum("ij,ijk->ik", np.asarray(corr.bary), ref.x[sc_ref.mesh.F[np.asarray(corr.face)]])
        d = np.linalg.norm(pts - proj, axis=1) * 1e3
        centre = int(np.argmin(np.linalg.norm(scene.mesh.V_rest[:, [0, 2]], axis=1)))
        rows.append(dict(run=spec, **parse(spec, args.coarse), n_vertices=scene.mesh.n_vertices, time_s=t,
                         mean_error_mm=float(d.mean()), max_error_mm=float(d.max()),
                         centre_height_mm=float(res.x[centre, 1] * 1e3), steps=len(res.steps),
                         contacts=int(res.contact.sum())))
        print(f"{spec:>24}: {scene.mesh.n_vertices:6d} vertices, {t:6.1f} s, centre {rows[-1]['centre_height_mm']:.3f} mm, "
              f"error mean {d.mean():.3f} / max {d.max():.3f} mm")
    centre = int(np.argmin(np.linalg.norm(sc_ref.mesh.V_rest[:, [0, 2]], axis=1)))
    reference = dict(run=args.reference, **parse(args.reference, args.coarse), n_vertices=sc_ref.mesh.n_vertices,
                     time_s=t_ref, centre_height_mm=float(ref.x[centre, 1] * 1e3))
    write_json(args.out, dict(coarse_edge_m=args.coarse, corner_gap_m=args.corner_gap, reference=reference, runs=rows))
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    kinds = dict(strips="strips along the boards", grid="tensor-grid bands", none="no refinement")
    for kind, mark in zip(kinds, "osD"):
        r = [x for x in rows if (x["layout"] if x["band_edge"] is not None else "none") == kind]
        if r:
            ax.loglog([x["time_s"] for x in r], [x["mean_error_mm"] for x in r], mark, label=kinds[kind])
        for x in r:
            ax.annotate(x["run"], (x["time_s"], x["mean_error_mm"]), fontsize=6)
    ax.axhline(0.05, color="gray", lw=0.8, ls=":")
    ax.set_xlabel("time per deflation [s]")
    ax.set_ylabel(f"mean error vs {args.reference} [mm]")
    ax.legend(); ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(args.out.with_suffix(".png")) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
