"""The interior sub-problem on the default scene: speed-up, DOF reduction, difference to the full solve.

    python benchmarks/interior.py [--dp 50] [--dy 0.0002] [--repeats 3] [--run EDGE[:BAND] --coarse C]
    python benchmarks/interior.py --panel TP4 --out benchmarks/results/interior_tp4.json

Deflates the default scene at its default resolution, or with ``--run`` and
``--coarse`` at another one (specs as in ``benchmarks/resolution.py``, whose
cache the runs share), or with ``--panel`` the verification deflation of a stored Table-1
design (its boards and p*, as in ``benchmarks/deflation.py``), closes the contact ring, and re-solves
with the same pinned set in two ways, the full membrane
(:func:`flexmold_jax.solve_equilibrium`) and the interior sub-problem
(:func:`flexmold_jax.machine.solve_interior`), for two changes:

* ``pressure``: the pressure lowered by ``--dp`` Pa (the p* search);
* ``ring``: the contact vertices of one board raised by ``--dy`` m (a design update).

Both start from the deflated state. Times are medians of ``--repeats`` warm runs (compiled
once per mesh before). The difference is the largest distance between the two solutions
over the interior vertices; it is exactly zero in exact arithmetic when the pinned band
covers every bending stencil (reported as ``band_covers_stencil``). The Newton phases
(energy and gradient, Hessian, linear solve, line search) of the last timed run of each are
recorded too. Writes benchmarks/results/interior.json.
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

import flexmold_jax as fm
from flexmold_jax.machine import interior_problem, solve_interior
from flexmold_jax.machine.deflate import panel_load
from flexmold_jax.output import write_json
from resolution import default_run, run
from timing import timed

ROOT = Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dp", type=float, default=50.0, help="pressure change of the re-solve, Pa")
    ap.add_argument("--dy", type=float, default=0.0002, help="lift of one board's contact vertices, m")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--run", help="another mesh: EDGE[:BAND] as in resolution.py (default: the default scene)")
    ap.add_argument("--coarse", type=float, default=0.03, help="with --run: edge length toward the clamp, m")
    ap.add_argument("--panel", help="a stored Table-1 design's verification state instead (TP1-TP4, benchmarks/results/table1/<panel>)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "interior.json")
    args = ap.parse_args()

    cache = ROOT / "benchmarks" / "results" / "resolution_runs"
    if args.panel is not None:
        from deflation import table1_scene

        scene, p_star = table1_scene(args.panel)
        scene = dataclasses.replace(scene, pressure=p_star)
        t = time.perf_counter()
        res = fm.deflate(scene)
        t_deflate = time.perf_counter() - t
        pinned = np.asarray(res.contact) | scene.mesh.boundary_vertex
    elif args.run is None:
        scene, res, t_deflate, pinned = default_run(cache)
    else:
        scene, res, t_deflate = run(args.run, args.coarse, cache)
        pinned = np.asarray(res.contact) | scene.mesh.boundary_vertex
    mesh, mat, load = scene.mesh, scene.material_model, panel_load(scene)
    name = (f"{args.panel} verification" if args.panel else
            "default" if args.run is None else f"{args.run}, coarse {args.coarse:g}")
    t = time.perf_counter()
    try:
        prob = interior_problem(mesh, pinned, bending=scene.bending)
    except ValueError as err:  # e.g. TP3: boards with gaps, the design loop solves the full membrane
        out = dict(scene=name, n_vertices=mesh.n_vertices, deflation_s=t_deflate,
                   ring_closed=False, reason=str(err))
        write_json(args.out, out)
        print(f"no interior sub-problem: {err}; wrote {args.out}")
        return
    t_build = time.perf_counter() - t
    inside = prob.free
    outside_free = ~pinned & ~inside
    covers = not np.any(inside[mesh.stencil].any(1) & outside_free[mesh.stencil].any(1))

    # the change of ring: one board's contact vertices lifted by dy (x held)
    x_ring = res.x.copy()
    board = np.asarray(res.contact) & (mesh.V_rest[:, 0] > 0.5 * np.abs(mesh.V_rest[:, 2]))
    x_ring[board, 1] += args.dy
    cases = {"pressure": (res.x, scene.pressure - args.dp), "ring": (x_ring, scene.pressure)}
    out = dict(scene=name,
               n_vertices=mesh.n_vertices, deflation_s=t_deflate, build_s=t_build,
               ring_closed=True, full_free_dofs=prob.full_free_dofs, interior_free_dofs=3 * int(inside.sum()),
               dof_reduction=prob.dof_reduction, band_covers_stencil=bool(covers),
               interior_elements=int(prob.mesh.F.shape[0]), cases={})
    for name, (x0, p) in cases.items():
        full = lambda: fm.solve_equilibrium(mesh, mat, x0, pinned, p, scene.gravity, bending=scene.bending,
                                            load=load)
        inner = lambda: solve_interior(prob, mat, x0, p, scene.gravity, bending=scene.bending, load=load)
        full(), inner()  # compile
        s_full, t_full, _ = timed(full, args.repeats)
        s_in, t_in, _ = timed(inner, args.repeats)
        assert s_full.converged and s_in.converged, (s_full.status, s_in.status)
        diff = float(np.linalg.norm(s_full.x[inside] - s_in.x[inside], axis=1).max())
        moved = float(np.linalg.norm(s_full.x[inside] - x0[inside], axis=1).max())
        out["cases"][name] = dict(pressure=p, full_s=t_full, interior_s=t_in, speedup=t_full / t_in,
                                  full_iterations=s_full.iterations, interior_iterations=s_in.iterations,
                                  full_phases_s=s_full.timings, interior_phases_s=s_in.timings,
                                  max_difference_m=diff, interior_moved_m=moved)
        print(f"{name:8s}: full {t_full:.3f} s ({s_full.iterations} it), interior {t_in:.3f} s "
              f"({s_in.iterations} it), {t_full / t_in:.1f}x; difference {diff:.2e} m (moved {moved:.2e} m)")
    print(f"{mesh.n_vertices} vertices; DOFs {prob.full_free_dofs} -> {out['interior_free_dofs']} "
          f"({prob.dof_reduction:.1f}x fewer); band covers the stencil: {covers}")
    write_json(args.out, out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
