"""Cost of implicit derivatives: one gradient against one forward solve, and the sensitivity matrix.

    python benchmarks/gradient.py [--sizes 2500 10000 40000] [--out FILE]

Dome set-up (0.3 m square, boundary pinned, p = -1000 Pa, gravity). The gradient
of a point-to-plane objective with respect to the pressure and all pinned
positions costs the stability-check factorisation at the solution plus one
back-substitution; its time is (time of forward + gradient) - (time of forward),
medians of three repeats.
S (Eq. 15) is built for a ring of design vertices (the pinned boundary) with one
factorisation and a multi-right-hand-side solve. Writes JSON (default
benchmarks/results/gradient.json).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import flexmold_jax as fm
from flexmold_jax.design import closest_points, point_to_plane
from flexmold_jax.output import write_json
from flexmold_jax.solve import sensitivity_matrix

ROOT = Path(__file__).resolve().parents[1]


def bench(n_side: int, repeats: int = 3) -> dict:
    mesh = fm.rectangle(0.3, 0.3, n_side, n_side)
    mat, pinned = fm.Material(), mesh.boundary_vertex
    ref = fm.solve_equilibrium(mesh, mat, mesh.V_rest, pinned, -1000.0, 9.81)
    y = ref.x[~pinned][::7] + np.array([0.0, 1e-3, 0.0])
    corr = closest_points(ref.x, mesh.F, y)

    def D(V, p):
        sol = fm.solve_equilibrium(mesh, mat, V, pinned, p, 9.81)
        return point_to_plane(sol.x, mesh.F, corr, y)

    V0 = jnp.asarray(mesh.V_rest)
    grad = jax.grad(D, argnums=(0, 1))
    D(V0, -1000.0), grad(V0, -1000.0)  # compile
    fwd, both = [], []
    for k in range(repeats):  # new pressures each time, so nothing is served from a cache
        t = time.perf_counter(); D(V0, -1001.0 - 2 * k); fwd.append(time.perf_counter() - t)
        t = time.perf_counter(); jax.block_until_ready(grad(V0, -1002.0 - 2 * k)); both.append(time.perf_counter() - t)
    t_fwd, t_both = float(np.median(fwd)), float(np.median(both))
    sol = fm.solve_equilibrium(mesh, mat, mesh.V_rest, pinned, -1000.0, 9.81, check_stability=True)
    t = time.perf_counter(); S = sensitivity_matrix(sol); t_S = time.perf_counter() - t
    res = dict(n_vertices=mesh.n_vertices, forward_s=t_fwd, forward_plus_gradient_s=t_both,
               gradient_s=t_both - t_fwd, gradient_over_forward=(t_both - t_fwd) / t_fwd,
               forward_newton_iterations=ref.iterations, design_dofs=S.shape[1], sensitivity_matrix_s=t_S)
    print(f"{mesh.n_vertices:6d} v: forward {t_fwd:.3f} s, gradient {t_both - t_fwd:.3f} s "
          f"(ratio {res['gradient_over_forward']:.2f}), S ({S.shape[0]} x {S.shape[1]}) {t_S:.3f} s")
    return res


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="*", default=[2500, 10000, 40000])
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "gradient.json")
    args = ap.parse_args()
    rows = [bench(int(round(np.sqrt(n)))) for n in args.sizes]
    write_json(args.out, dict(jax=jax.__version__, cases=rows))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
