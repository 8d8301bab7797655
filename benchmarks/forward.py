"""Forward-solver benchmark: per-phase times on sheets, and LibShell's static cases.

    python benchmarks/forward.py [--sizes 2500 10000 40000] [--reference-dir DIR] [--out FILE]

For each sheet (about n vertices, 0.3 m square, boundary pinned, p = -1000 Pa,
gravity; the S_P1 dome setup) it records compile time, then time per energy,
gradient, Hessian assembly (element Hessians + scatter, free block), CHOLMOD
factorisation and back-substitution (sparsax factor tokens), the Newton
iterations and the total solve time; then, for every static case in the
reference folder, our solve time and time per Newton iteration next to the
``solve_time_s`` and ``iterations`` LibShell's C++ Newton recorded. Results go
to JSON (default benchmarks/results/forward.json). Times are medians of repeats
(warm: compilation excluded; ``--repeats`` solves per reference case).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import sparsax

import flexmold_jax as fm
from flexmold_jax.energy.api import flat_positions, shell_params, topology
from flexmold_jax.energy.blocked import energy_and_gradient_blocked, energy_blocked
from flexmold_jax.energy.shell import terms_for
from flexmold_jax.output import write_json
from flexmold_jax.solve.newton import NewtonOptions, NewtonProblem, system_hessian
from timing import timed

ROOT = Path(__file__).resolve().parents[1]


def _median_time(fn, repeats=5):
    jax.block_until_ready(fn())  # compile
    return timed(fn, repeats)[1]


def bench_sheet(n_side: int) -> dict:
    mesh = fm.rectangle(0.3, 0.3, n_side, n_side)
    mat, p, g = fm.Material(), -1000.0, 9.81
    pinned = mesh.boundary_vertex
    params = shell_params(mesh, mat, p, g)
    terms = terms_for(params.material, p, g)
    prob = NewtonProblem(mesh, terms, np.repeat(pinned, 3), NewtonOptions(), params.V_rest)
    # a representative state: the equilibrium itself (solve first; includes compilation)
    t0 = time.perf_counter()
    sol = fm.solve_equilibrium(mesh, mat, mesh.V_rest, pinned, p, g)
    first = time.perf_counter() - t0
    x = flat_positions(mesh, sol.x)
    topo = topology(mesh)
    n_free, n_sys = prob.free.size, prob.sys.free.size  # Newton factors the Dirichlet system (n_sys DOFs)
    b = jnp.ones(n_sys)
    Ax = prob.hessian(x, params, False)[0]  # the system Newton factors (perturbed so each repeat refactors)
    factor = lambda: sparsax.factor(prob.Ai, prob.Aj, Ax * (1 + 1e-12 * np.random.rand()), n_sys)
    tok = factor()
    res = dict(
        n_vertices=mesh.n_vertices, n_free_dof=int(n_free), n_system_dof=int(n_sys), hessian_nnz_free=int(prob.sys.sel.size),
        energy_s=_median_time(lambda: energy_blocked(x, params, topo, terms, prob.rest)),
        energy_and_gradient_s=_median_time(lambda: energy_and_gradient_blocked(x, params, topo, terms, prob.rest)),
        hessian_assembly_s=_median_time(lambda: system_hessian(x, params, topo, prob.src, prob.dst, terms,
                                                               False, prob.sys.sel.size, prob.rest)),
        factorization_s=_median_time(factor),
        back_substitution_s=_median_time(lambda: sparsax.solve_factor(tok, b)),
    )
    t0 = time.perf_counter()
    sol = fm.solve_equilibrium(mesh, mat, mesh.V_rest, pinned, p, g)
    res.update(total_solve_s=time.perf_counter() - t0, newton_iterations=sol.iterations,
               compile_and_first_solve_s=first, phases_s=sol.timings, converged=sol.converged)
    res["compile_s_estimate"] = first - res["total_solve_s"]
    res["time_per_newton_iteration_s"] = res["total_solve_s"] / max(sol.iterations, 1)
    res["newton_iteration_over_factorization"] = res["time_per_newton_iteration_s"] / res["factorization_s"]
    return res


def bench_reference(ref_dir: Path, repeats: int = 3) -> list:
    out = []
    for f in sorted(ref_dir.glob("*.npz")):
        d = np.load(f)
        if "pinned" not in d:
            continue
        mesh = fm.Mesh.from_arrays(d["V_rest"], d["F"])
        mat = fm.Material(float(d["E"]), float(d["nu"]), float(d["h"]), float(d["rho"]))
        args = (mesh, mat, d["V_init"], d["pinned"], float(d["p"]), float(d["g"]))
        fm.solve_equilibrium(*args)  # compile
        sol, t, times = timed(lambda: fm.solve_equilibrium(*args), repeats)
        ref_t, ref_it = float(d["solve_time_s"]), int(d["iterations"])
        out.append(dict(case=f.stem, n_vertices=mesh.n_vertices, converged=sol.converged,
                        max_abs_dev_m=float(np.abs(sol.x - d["V"]).max()), residual_n=sol.residual,
                        solve_s=t, solve_s_runs=times, iterations=sol.iterations, per_iteration_s=t / max(sol.iterations, 1),
                        libshell_solve_s=ref_t, libshell_iterations=ref_it,
                        libshell_per_iteration_s=ref_t / ref_it, total_ratio=t / ref_t,
                        per_iteration_ratio=(t / max(sol.iterations, 1)) / (ref_t / ref_it),
                        phases_s=sol.timings, stats=sol.stats))
        print(f"{f.stem:10s} ours {t:7.2f} s / {sol.iterations:2d} it   LibShell {ref_t:7.2f} s / {ref_it} it   "
              f"total {t / ref_t:.2f}x  per-it {out[-1]['per_iteration_ratio']:.2f}x  dev {out[-1]['max_abs_dev_m']:.1e} m")
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="*", default=[2500, 10000, 40000])
    ap.add_argument("--reference-dir", type=Path, default=Path(os.environ.get(
        "FLEXMOLD_REFERENCE_DIR", ROOT.parent / "shared" / "reference" / "libshell")))
    ap.add_argument("--repeats", type=int, default=3, help="solves per reference case (the median is reported)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "forward.json")
    args = ap.parse_args()
    sheets = []
    for n in args.sizes:
        r = bench_sheet(int(round(np.sqrt(n))))
        sheets.append(r)
        print(f"sheet {r['n_vertices']:6d} v: energy {r['energy_s']*1e3:.1f} ms, grad {r['energy_and_gradient_s']*1e3:.1f} ms, "
              f"hessian {r['hessian_assembly_s']*1e3:.1f} ms, factor {r['factorization_s']*1e3:.1f} ms, "
              f"solve {r['back_substitution_s']*1e3:.1f} ms, {r['newton_iterations']} it, total {r['total_solve_s']:.2f} s, "
              f"iteration/factorization {r['newton_iteration_over_factorization']:.2f}")
    if not args.reference_dir.is_dir():
        print(f"no LibShell reference data at {args.reference_dir} (set FLEXMOLD_REFERENCE_DIR or "
              "--reference-dir): the comparison with LibShell is skipped", file=sys.stderr)
    refs = bench_reference(args.reference_dir, args.repeats) if args.reference_dir.is_dir() else []
    write_json(args.out, dict(machine=dict(cpus=os.cpu_count(), jax=jax.__version__, sparsax=sparsax.__version__),
                              sheets=sheets, reference=refs))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
