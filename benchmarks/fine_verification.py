"""Table 1's verifications on a finer machine: each stored design re-simulated with finer strips.

    python benchmarks/fine_verification.py [--panels TP1 TP2 TP3 TP4] [--across 0.0005]
                                           [--results benchmarks/results/table1] [--out PATH]

A design is verified on the mesh it was designed on (its config's strips, placed on its
Weingarten boards). Here its extracted boards and p* (``RESULTS/<panel>/curves.csv`` and
``metrics.json``) are deflated again from scratch with the strips placed on those boards, once with
the config's strips and once with rows ``--across`` apart (the library's default core and half
width around the final boards, everything else the config's), the pose
re-fitted by ICP from the design's pose as the design's own verification does, and scored with
the Table-1 metrics; where a config sets its own contact, also with the library's ``ContactConfig()``.
Rows of panels not named in ``--panels`` are kept from an existing output. Where the fine mesh
and the default one agree, the verified error is the design's, not the mesh's. Writes ``RESULTS/fine_verification.json`` and ``.md``.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from flexmold_jax.design.pressure import Target
from flexmold_jax.experiment import load_design_config
from flexmold_jax.machine import ContactConfig, MembraneConfig, height_at
from flexmold_jax.output import write_json
from deflation import PANELS, reverify, table1_scene

ROOT = Path(__file__).resolve().parents[1]


def verify(scene, p_star, target: Target, R, t, opts):
    """(Table-1 metrics at the re-fitted pose, seconds, vertices, membrane (n, 3), faces)."""
    ver, m, seconds = reverify(scene, p_star, target, R, t, opts.ablation.icp_dofs)
    return m, seconds, scene.mesh.n_vertices, ver.x, scene.mesh.F


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--panels", nargs="*", default=list(PANELS), choices=PANELS)
    ap.add_argument("--across", type=float, default=0.0005, help="the fine mesh's strip row spacing, m")
    ap.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "results" / "table1")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    out = args.out or args.results / "fine_verification.json"
    rows = json.loads(out.read_text())["panels"] if out.is_file() else {}  # panels not re-run are kept
    for panel in args.panels:
        cfg = load_design_config(ROOT / "experiments" / "configs" / f"{panel.lower()}.toml")
        metrics = json.loads((args.results / panel / "metrics.json").read_text())
        scene, p_star = table1_scene(panel, args.results / panel)
        R, t = np.asarray(metrics["pose"]["R"]), np.asarray(metrics["pose"]["t_m"])
        target = Target.from_panel(cfg.panel.load(), R, t, samples=cfg.design.target_samples)
        d = MembraneConfig()
        fine = dataclasses.replace(scene, membrane=dataclasses.replace(
            scene.membrane, band_edge=args.across, band_along=None, band_core=d.band_core, band_half_width=d.band_half_width))
        row = dict(p_star_pa=p_star, stored_verification=dict(mae_mm=metrics["verification"]["mae_mm"],
                                                              max_mm=metrics["verification"]["max_mm"]))
        states = {}
        runs = [("default", scene), ("fine", fine)]
        if scene.contact != ContactConfig():  # a config's own contact settings: also the library's
            runs.append(("library_contact", dataclasses.replace(scene, contact=ContactConfig())))
        for name, sc in runs:
            m, seconds, n, x, F = verify(sc, p_star, target, R, t, cfg.design)
            states[name] = (x, F, sc)
            row[name] = dict(band_edge_m=sc.membrane.band_edge, n_vertices=n, seconds=seconds, mae_mm=m["mae_mm"],
                             max_mm=m["max_mm"], boundary_mae_mm=m["boundary_mae_mm"])
            print(f"{panel} {name} ({sc.membrane.band_edge * 1e3:g} mm rows, {n} vertices, {seconds:.0f} s): "
                  f"MAE {m['mae_mm']:.4f} / MAX {m['max_mm']:.4f} mm", flush=True)
        # the two membranes against each other, at fixed plan points over the panel region
        hx, hz = scene.panel_half_size
        g = np.stack([a.ravel() for a in np.meshgrid(np.linspace(-hx, hx, 41), np.linspace(-hz, hz, 41))], 1)
        hd, hf = (height_at(states[k][0], states[k][1], g) for k in ("default", "fine"))
        d = np.abs(hd - hf)[np.isfinite(hd - hf)] * 1e3
        row["membranes_apart_mm"] = dict(mean=float(d.mean()), max=float(d.max()))
        rows[panel] = row
    write_json(out, dict(across_m=args.across, panels=rows))
    lines = ["# Table 1's designs verified on a finer machine", "",
             f"`python benchmarks/fine_verification.py`: each design's boards at its p*, strips placed on them, "
             f"deflated with the config's strips and with {args.across * 1e3:g} mm rows, pose re-fitted by ICP.", "",
             "| panel | stored verification MAE / MAX [mm] | config's strips: MAE / MAX [mm] | "
             f"{args.across * 1e3:g} mm rows: MAE / MAX [mm] | membranes apart, mean / max [mm] | time default / fine [s] |",
             "|---|---|---|---|---|---|"]
    for panel, r in rows.items():
        lines.append(f"| {panel} | {r['stored_verification']['mae_mm']:.4f} / {r['stored_verification']['max_mm']:.3f} | "
                     f"{r['default']['mae_mm']:.4f} / {r['default']['max_mm']:.3f} | {r['fine']['mae_mm']:.4f} / "
                     f"{r['fine']['max_mm']:.3f} | {r['membranes_apart_mm']['mean']:.4f} / {r['membranes_apart_mm']['max']:.4f} | "
                     f"{r['default']['seconds']:.0f} / {r['fine']['seconds']:.0f} |")
    lines += [""] + [f"{panel}: the config's contact settings; with the library's `ContactConfig()` the same boards verify at "
                     f"{r['library_contact']['mae_mm']:.4f} / {r['library_contact']['max_mm']:.3f} mm."
                     for panel, r in rows.items() if "library_contact" in r]
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
