"""Element Hessians: autodiff (``element_hessians``) vs closed form (``element_hessians_fast``).

Also times ``element_hessians_blocked`` (the closed form in fixed blocks of faces, what Newton
uses: its first call on a new mesh compiles no kernel once any mesh has been run) and checks
that it equals ``element_hessians_fast`` bit for bit.

Times both on rectangle(0.3, 0.3, n, n) grids (n = 41, 81, 161 by default) at a
deformed state (a Gaussian bump plus noise), with bending and pressure, checks
that they agree, prints a table and merges the results into
``benchmarks/results/element_hessian.json`` under a key naming the XLA flags in
effect (``XLA_FLAGS`` must be set before the process starts, e.g.
``XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"``).

    python benchmarks/element_hessian.py [--sizes 41 81 161] [--reps 7]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from flexmold_jax import Material, rectangle  # (importing flexmold_jax turns on x64)
from flexmold_jax.energy.api import shell_params, topology
from flexmold_jax.energy.element_hessian import element_hessians_blocked, element_hessians_fast
from flexmold_jax.energy.hessian import element_hessians
from flexmold_jax.energy.shell import rest_geometry, terms_for

OUT = Path(__file__).resolve().parent / "results" / "element_hessian.json"


def problem(n: int, seed: int = 0, p: float = -900.0):
    mesh = rectangle(0.3, 0.3, n, n)
    rng = np.random.default_rng(seed)
    V = mesh.V_rest.copy()
    V[:, 1] += 0.02 * np.exp(-(V[:, 0] ** 2 + V[:, 2] ** 2) / 0.01)
    V += 1e-4 * rng.standard_normal(V.shape)
    params = shell_params(mesh, Material(), p, 9.81)
    return mesh, jnp.asarray(V.ravel()), params, topology(mesh), terms_for(params.material, p, 9.81, True)


def _time(f, reps):
    wall, cpu = [], []
    for _ in range(reps):
        t, c = time.perf_counter(), time.process_time()
        jax.block_until_ready(f())
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return wall, cpu


def run(n: int, reps: int) -> dict:
    mesh, x, params, topo, terms = problem(n)
    rest = jax.jit(rest_geometry)(topo, params.V_rest)
    fns = {
        "autodiff": lambda: element_hessians(x, params, topo, terms),
        "fast": lambda: element_hessians_fast(x, params, topo, terms),
        "fast_rest_given": lambda: element_hessians_fast(x, params, topo, terms, rest=rest),
        "blocked_rest_given": lambda: element_hessians_blocked(x, params, topo, terms, rest=rest),
    }
    out = {"n_grid": n, "n_faces": int(mesh.n_faces)}
    for name, f in fns.items():
        t = time.perf_counter()
        jax.block_until_ready(f())
        out[f"{name}_first_call_s"] = round(time.perf_counter() - t, 2)  # compile + run
    ref, fast = np.asarray(fns["autodiff"]()), np.asarray(fns["fast"]())
    out["rel_err_frobenius"] = float(np.linalg.norm(fast - ref) / np.linalg.norm(ref))
    out["max_rel_err_per_element"] = float(
        (np.linalg.norm(fast - ref, axis=(1, 2)) / np.linalg.norm(ref, axis=(1, 2))).max())
    samples = {k: ([], []) for k in fns}
    for _ in range(reps):  # interleaved, so load changes hit all variants alike
        for name, f in fns.items():
            w, c = _time(f, 1 if name == "autodiff" else 3)
            samples[name][0].extend(w)
            samples[name][1].extend(c)
    for name, (w, c) in samples.items():
        out[f"{name}_ms_min"] = round(1e3 * min(w), 2)
        out[f"{name}_ms_median"] = round(1e3 * float(np.median(w)), 2)
        out[f"{name}_cpu_ms_median"] = round(1e3 * float(np.median(c)), 2)
    out["blocked_max_abs_diff"] = float(np.abs(np.asarray(fns["blocked_rest_given"]())
                                               - np.asarray(fns["fast_rest_given"]())).max())
    out["speedup_median"] = round(out["autodiff_ms_median"] / out["fast_ms_median"], 2)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[41, 81, 161])
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--tag", default="", help="extra label for the JSON key (e.g. 'taskset -c 1')")
    args = ap.parse_args()
    flags = os.environ.get("XLA_FLAGS", "").strip()
    key = " | ".join(t for t in (flags or "default", args.tag) if t)
    rows = [run(n, args.reps) for n in args.sizes]
    print(f"XLA_FLAGS: {flags or '(none)'}  {args.tag}  usable cores: {len(os.sched_getaffinity(0))}/{os.cpu_count()}"
          f"  load avg {os.getloadavg()[0]:.1f}  jax {jax.__version__}")
    print(f"{'grid':>8} {'faces':>7} | {'autodiff ms':>12} | {'fast ms':>9} {'(rest given)':>12} | "
          f"{'speedup':>7} | {'rel err':>8} | {'1st call s (ad/fast/blocked)':>28} | {'blocked ms':>10}")
    for r in rows:
        print(f"{r['n_grid']:>4}x{r['n_grid']:<3} {r['n_faces']:>7} | {r['autodiff_ms_median']:>12.1f} | "
              f"{r['fast_ms_median']:>9.1f} {r['fast_rest_given_ms_median']:>12.1f} | {r['speedup_median']:>6.1f}x | "
              f"{r['rel_err_frobenius']:>8.1e} | {r['autodiff_first_call_s']:>9.1f} / {r['fast_first_call_s']:.1f} / "
              f"{r['blocked_rest_given_first_call_s']:<8.1f} | {r['blocked_rest_given_ms_median']:>10.1f}")
    print("(medians of interleaved wall-clock runs; min and CPU time are in the JSON)")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    data = json.loads(OUT.read_text()) if OUT.exists() else {}
    data[key] = {"xla_flags": flags, "tag": args.tag, "cpus_usable": len(os.sched_getaffinity(0)), "machine": platform.processor() or platform.machine(),
                 "cpu_count": os.cpu_count(), "jax": jax.__version__,
                 "loadavg_at_end": list(os.getloadavg()), "results": rows}
    OUT.write_text(json.dumps(data, indent=2) + "\n")
    print(f"wrote {OUT} [{key}]")


if __name__ == "__main__":
    main()
