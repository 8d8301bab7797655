"""The ``flexmold`` command line (thin layer: parse, call the library, report).

    flexmold simulate [--out DIR] [--edge M] [--pressure PA]

For now ``simulate`` runs the default example: the paper's 660 x 880 mm silicone
membrane, clamped at its edge, under uniform suction, solved to equilibrium;
it writes ``membrane.vtu``, ``membrane.ply`` and ``summary.json`` and prints a
summary. User mistakes end with a one-line message and exit code 2.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

__all__ = ["main"]


def _simulate(args) -> int:
    from . import Material, rectangle_by_edge, solve_equilibrium
    from .output import write_json, write_membrane

    if not args.edge > 0 or not np.isfinite(args.pressure):
        raise ValueError("--edge must be positive and --pressure finite")
    mesh = rectangle_by_edge(0.66, 0.88, args.edge, pattern="alternating")
    mat = Material()
    sol = solve_equilibrium(mesh, mat, mesh.V_rest, mesh.boundary_vertex, p=args.pressure, g=9.81,
                            progress=True)
    out = Path(args.out)
    disp = sol.x - mesh.V_rest
    pdata = {"pinned": mesh.boundary_vertex, "displacement": disp, "height": sol.x[:, 1]}
    write_membrane(out / "membrane.vtu", sol.x, mesh.F, pdata)
    write_membrane(out / "membrane.ply", sol.x, mesh.F, pdata)
    summary = dict(status=sol.status.name, converged=sol.converged, iterations=sol.iterations,
                   residual_n=sol.residual, energy_j=sol.energy, pressure_pa=args.pressure,
                   n_vertices=mesh.n_vertices, n_faces=mesh.n_faces, mean_edge_m=mesh.mean_edge_length,
                   min_height_m=float(sol.x[:, 1].min()), timings_s=sol.timings, stats=sol.stats)
    write_json(out / "summary.json", summary)
    print(f"membrane {mesh.n_vertices} vertices, p = {args.pressure:g} Pa: {sol.summary()}")
    print(f"centre sag {-sol.x[:, 1].min() * 1e3:.2f} mm; wrote {out}/membrane.vtu, membrane.ply, summary.json")
    return 0 if sol.converged else 1


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="flexmold", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="example:\n  flexmold simulate --out out/example --edge 0.02")
    sub = parser.add_subparsers(dest="command", required=True)
    sim = sub.add_parser("simulate", help="clamped membrane under suction (default example)")
    sim.add_argument("--out", default="out/example", help="output folder (default: out/example)")
    sim.add_argument("--edge", type=float, default=0.02, help="mesh edge length, m (default 0.02)")
    sim.add_argument("--pressure", type=float, default=-600.0, help="pressure, Pa (default -600)")
    sim.set_defaults(run=_simulate)
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except (ValueError, OSError) as err:
        print(f"flexmold: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
