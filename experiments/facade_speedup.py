"""Measure the facade's parallel speed-up: the same panels with 1 and with N dask workers.

    python experiments/facade_speedup.py [CONFIG] [--workers 1 2] [--panels P5 P8] [--max-steps N] [--out DIR]

Runs :func:`flexmold_jax.experiment.run_facade` once per worker count (a fresh
LocalCluster of processes, one thread each) into OUT/w<N>/ and writes
OUT/speedup.json and OUT/speedup.md: wall time per worker count (cluster start
excluded, reported apart) and the speed-up wall(1) / wall(N). Each worker
process runs its own JAX/XLA and CHOLMOD, which use several threads; on a
machine with fewer cores than workers x threads the speed-up is below N.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="example:\n  python experiments/facade_speedup.py --panels P5 P8 --max-steps 4")
    ap.add_argument("config", nargs="?", type=Path, default=HERE / "configs" / "facade.toml")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--panels", nargs="+", help="subset of the config's panels")
    ap.add_argument("--max-steps", type=int, help="override design.max_steps")
    ap.add_argument("--out", type=Path, default=Path("out/facade_speedup"))
    args = ap.parse_args(argv)

    from flexmold_jax.config import ConfigError
    from flexmold_jax.experiment import check_panel_names, load_facade_config, run_facade
    from flexmold_jax.output import write_json

    try:
        cfg = load_facade_config(args.config)
        if args.panels:
            check_panel_names(args.panels)
            cfg = dataclasses.replace(cfg, panels=tuple(args.panels))
        if args.max_steps is not None:
            cfg = dataclasses.replace(cfg, design=dataclasses.replace(cfg.design, max_steps=args.max_steps))
        if any(w < 1 for w in args.workers):
            raise ValueError(f"--workers must be >= 1, found {args.workers}")
    except (ConfigError, ValueError) as err:
        print(f"facade_speedup: error: {err}", file=sys.stderr)
        return 2
    runs = []
    for w in args.workers:
        print(f"{len(cfg.panels)} panels with {w} worker(s)...", flush=True)
        rec = run_facade(cfg, args.out / f"w{w}", workers=w, figures=False)
        runs.append(dict(workers=w, wall_s=rec["wall_s"], startup_s=rec["startup_s"], sum_task_s=rec["sum_task_s"],
                         n_failed=rec["n_failed"]))
        print(f"  wall {rec['wall_s']:.1f} s (+ {rec['startup_s']:.1f} s start), sum of panel times "
              f"{rec['sum_task_s']:.1f} s", flush=True)
    base = next((r["wall_s"] for r in runs if r["workers"] == min(args.workers)), None)
    for r in runs:
        r["speedup"] = base / r["wall_s"] if base and r["wall_s"] > 0 else None
    write_json(args.out / "speedup.json", dict(panels=list(cfg.panels), runs=runs, cpus=os.cpu_count(),
                                               config=str(args.config), max_steps=cfg.design.max_steps))
    lines = [f"# Facade speed-up ({len(cfg.panels)} panels, {os.cpu_count()} CPUs)", "",
             "| workers | wall [s] | cluster start [s] | sum of panel times [s] | speed-up |", "|---|---|---|---|---|"]
    lines += [f"| {r['workers']} | {r['wall_s']:.1f} | {r['startup_s']:.1f} | {r['sum_task_s']:.1f} | "
              f"{'-' if r['speedup'] is None else format(r['speedup'], '.2f')} |" for r in runs]
    (args.out / "speedup.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0 if all(r["n_failed"] == 0 for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
