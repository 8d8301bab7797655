"""Weingarten-fit benchmark: the default solver on every library panel, and the ablations on TP1-TP4.

    python benchmarks/weingarten.py [--panels TP1 ...] [--compare TP1 ...] [--repeats 3] [--out FILE]

Per panel: compile time (first call; the executable is shared by all panels
with the same options and shapes, so later panels report 0), run time after
compile (median of ``--repeats``), LM iterations, status, relation residual
(RMS / max, relative to |p|), distance to the target (RMS / max, mm), lambda,
mu, active bounds. On the ``--compare`` panels: the paper's auxiliary kbar
formulation, and the ablations relation="linear" and relation="none".
Results go to JSON (default benchmarks/results/weingarten.json).

OPENBLAS_NUM_THREADS defaults to 1 here (set before numpy loads): on a loaded
2-core machine scipy's OpenBLAS threads, which JAX's LAPACK calls use, stall for
~0.1 s per call. Our solver avoids LAPACK in its loop.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402

from flexmold_jax import panels  # noqa: E402
from flexmold_jax.design.weingarten import WeingartenOptions, weingarten_fit  # noqa: E402
from flexmold_jax.output import write_json  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _record(fit, run_s=None) -> dict:
    keys = ("iterations", "status", "rms_relation", "max_relation", "rms_distance", "max_distance", "lam", "mu",
            "active_bounds", "shares", "cost", "compile_s", "setup_s")
    out = {k: getattr(fit, k) for k in keys}
    out["run_s"] = fit.run_s if run_s is None else run_s
    return out


def bench(name: str, options: WeingartenOptions, repeats: int) -> dict:
    """Fit once (compiles if needed), then ``repeats`` more times; median run time."""
    panel = panels.get(name)
    first = weingarten_fit(panel, options)
    runs = [weingarten_fit(panel, options).run_s for _ in range(repeats)]
    return _record(first, float(np.median(runs)) if runs else first.run_s)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--panels", nargs="+", default=panels.names())
    ap.add_argument("--compare", nargs="+", default=["TP1", "TP2", "TP3", "TP4"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "weingarten.json"))
    args = ap.parse_args()

    default = WeingartenOptions()
    rows = {}
    print(f"{'panel':5s} {'compile s':>9s} {'run s':>7s} {'it':>4s} {'status':9s} {'rel rms':>8s} {'rel max':>8s} "
          f"{'d rms mm':>8s} {'d max mm':>8s} {'lam m^2':>9s} {'mu m':>8s}  active")
    for name in args.panels:
        r = rows[name] = bench(name, default, args.repeats)
        print(f"{name:5s} {r['compile_s']:9.2f} {r['run_s']:7.3f} {r['iterations']:4d} {r['status']:9s} "
              f"{r['rms_relation']:8.1e} {r['max_relation']:8.1e} {r['rms_distance'] * 1e3:8.3f} "
              f"{r['max_distance'] * 1e3:8.3f} {r['lam']:9.2e} {r['mu']:8.3f}  {','.join(r['active_bounds']) or '-'}")

    compare = {}
    print(f"\n{'panel':5s} {'variant':9s} {'compile s':>9s} {'run s':>7s} {'it':>4s} {'cost':>10s} {'rel rms':>8s} "
          f"{'d rms mm':>8s} {'d max mm':>8s}  active")
    for name in args.compare:
        base = rows.get(name) or bench(name, default, args.repeats)
        variants = {
            "lm": None,
            "aux": dataclasses.replace(default, formulation="aux"),
            "linear": dataclasses.replace(default, relation="linear"),
            "none": dataclasses.replace(default, relation="none"),
        }
        compare[name] = {}
        for label, opts in variants.items():
            r = compare[name][label] = base if opts is None else bench(name, opts, args.repeats)
            print(f"{name:5s} {label:9s} {r['compile_s']:9.2f} {r['run_s']:7.3f} {r['iterations']:4d} {r['cost']:10.4e} "
                  f"{r['rms_relation']:8.1e} {r['rms_distance'] * 1e3:8.3f} {r['max_distance'] * 1e3:8.3f}  "
                  f"{','.join(r['active_bounds']) or '-'}")

    machine = dict(cpus=os.cpu_count(), jax=jax.__version__, openblas_threads=os.environ.get("OPENBLAS_NUM_THREADS"),
                   load_average=os.getloadavg(), date=time.strftime("%Y-%m-%d %H:%M"))
    write_json(args.out, dict(machine=machine, options=dataclasses.asdict(default), panels=rows, compare=compare))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
