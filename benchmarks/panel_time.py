"""Where a panel's design spends its time: phases, deflations and their counts, compile time.

    python benchmarks/panel_time.py [--panels TP1 TP3 TP4] [--design KEY=VALUE ...] [--label NAME]
                                    [--cache DIR | --no-cache] [--keep DIR] [--out benchmarks/results/panel_time.json]

Designs each panel with ``experiments/configs/<panel>.toml`` exactly as ``flexmold design`` does
(:func:`~flexmold_jax.experiment.run_design`, into a temporary folder or ``--keep DIR/<panel>``,
figures included) and
records, beside the end-to-end wall time:

* the design's phases (``DesignResult.timings``: Weingarten, the start, steps, extraction,
  verifications) and the time JAX spent compiling (``/jax/core/compile/*`` events);
* every deflation (the start at each height tried, each verification): its wall time, inflation
  and deflation parts, load steps, and the Newton solves, iterations, Cholesky factorisations,
  chord solves and pinned-column solves inside it;
* the contact distance queries and the membrane closest-point queries, calls and seconds;
* the verified MAE / MAX and p*.

With the compilation cache (the ``flexmold`` command's default; ``--cache DIR`` picks the folder,
``--no-cache`` runs without one) a second run of the same panel shows the filled-cache time.
Appends one record per panel to ``--out`` and rewrites the Markdown table beside it (``.md``)
from the last record of each (panel, label).
"""
from __future__ import annotations

import argparse
import collections
import dataclasses
import importlib
import importlib.metadata
import json
import platform
import tempfile
import time
from pathlib import Path

import jax
import jax.monitoring

import flexmold_jax as fm
from flexmold_jax.experiment import design_overrides, load_design_config, run_design
from flexmold_jax.output.files import write_json

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "panel_time.json"
PANELS = ("TP1", "TP2", "TP3", "TP4")


class Recorder:
    """Calls and seconds of wrapped functions, and the deflations with what happened inside each."""

    def __init__(self):
        self.calls = collections.Counter()
        self.seconds = collections.Counter()
        self.deflations = []
        self.compile_s = collections.Counter()
        self._inside = None  # the counts of the deflation running now

    def wrap(self, module: str, name: str, key: str, deflation_label: str | None = None):
        """Replace ``module.name`` (``name`` may be ``Class.method``) by a counting wrapper (a
        deflation also gets a record of its own)."""
        mod = importlib.import_module(module)
        *owner, name = name.split(".")
        mod = getattr(mod, owner[0]) if owner else mod
        fn = getattr(mod, name)

        def wrapped(*a, **k):
            if deflation_label is not None:
                self._inside = collections.Counter()
            t = time.perf_counter()
            out = fn(*a, **k)
            dt = time.perf_counter() - t
            self.calls[key] += 1
            self.seconds[key] += dt
            if deflation_label is not None:
                self.deflations.append(dict(kind=deflation_label, wall_s=round(dt, 3),
                                            inflate_s=round(out.timings["inflate"], 3), load_steps=len(out.steps),
                                            pressure_pa=out.pressure, **self._inside))
                self._inside = None
            elif self._inside is not None:
                self._inside[key + "_calls"] += 1
                if hasattr(out, "stats"):  # a Newton solve
                    self._inside["newton_iterations"] += out.iterations
                    self._inside.update({s: v for s, v in out.stats.items() if isinstance(v, int)})
            return out

        setattr(mod, name, wrapped)

    def listen(self):
        def on(event, duration, **_):
            if event.startswith("/jax/core/compile/") or event.startswith("/jax/compilation_cache/cache_retrieval"):
                self.compile_s[event.rsplit("/", 1)[-1]] += duration
        jax.monitoring.register_event_duration_secs_listener(on)


def instrument() -> Recorder:
    c = Recorder()
    c.wrap("flexmold_jax.design.search", "deflate", "deflate", deflation_label="start")
    c.wrap("flexmold_jax.design.rounds", "deflate", "deflate", deflation_label="verification")
    c.wrap("flexmold_jax.machine.deflate", "newton_solve", "newton_solve")
    c.wrap("flexmold_jax.machine.contact", "segment_distances", "contact_query")
    c.wrap("flexmold_jax.design.objective", "MembraneIndex.closest", "closest_points")
    c.wrap("flexmold_jax.design.objective", "MembraneIndex.__init__", "membrane_index")
    c.listen()
    return c


def markdown(records) -> str:
    last = {}
    for r in records:
        last[(r["panel"], r.get("label", ""))] = r
    rows = ["| panel | label | end to end [s] | compile [s] | Weingarten | start | steps | verifications | "
            "deflations (s each) | factorisations | chord solves | contact queries | verified MAE / MAX [mm] | p* [Pa] |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (panel, label), r in sorted(last.items()):
        ph = r["phases_s"]
        each = ", ".join(f"{d['wall_s']:.0f}" for d in r["deflations"])
        rows.append(f"| {panel} | {label} | {r['wall_s']:.0f} | {r['compile_s']:.0f} | {ph.get('weingarten', 0):.1f} | "
                    f"{ph.get('forward', 0):.0f} | {ph.get('optimize', 0):.0f} | {ph.get('verify', 0):.0f} | "
                    f"{len(r['deflations'])} ({each}) | {r['totals']['factorizations']} | {r['totals']['reused']} | "
                    f"{r['calls'].get('contact_query', 0)} | {r['verified_mae_mm']:.4f} / {r['verified_max_mm']:.3f} | "
                    f"{r['p_star_pa']:.1f} |")
    return "\n".join(rows) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--panels", nargs="+", default=["TP1", "TP3", "TP4"], choices=PANELS)
    ap.add_argument("--design", nargs="*", default=[], metavar="KEY=VALUE", help="design options over the config's")
    ap.add_argument("--label", default="", help="a name for these runs in the JSON and the table")
    ap.add_argument("--cache", type=Path, default=None, help="compilation cache folder (default: the command's)")
    ap.add_argument("--no-cache", action="store_true", help="run without the compilation cache")
    ap.add_argument("--keep", type=Path, default=None,
                    help="write each design to KEEP/<panel>/ (default: a temporary folder, deleted)")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    if not args.no_cache:
        fm.enable_compilation_cache(args.cache)
    for panel in args.panels:
        cfg = load_design_config(ROOT / "experiments" / "configs" / f"{panel.lower()}.toml")
        over = design_overrides(args.design, cfg.design)
        if over:
            cfg = dataclasses.replace(cfg, design=dataclasses.replace(cfg.design, **over))
        count = instrument()
        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(tmp) if args.keep is None else args.keep / panel
            t = time.perf_counter()
            summary = run_design(cfg, folder, progress=False)
            wall = time.perf_counter() - t
            metrics = json.loads((folder / "metrics.json").read_text())
        totals = collections.Counter()
        for d in count.deflations:
            totals.update({k: v for k, v in d.items() if isinstance(v, int) and k != "load_steps"})
        ver = metrics["verification"]
        record = dict(panel=panel, label=args.label, wall_s=round(wall, 2), design_s=summary.get("seconds"),
                      phases_s={k: round(v, 2) for k, v in metrics["timings_s"].items()},
                      compile_s=round(sum(count.compile_s.values()), 2), compile_parts_s=dict(count.compile_s),
                      deflations=count.deflations, totals=dict(totals), calls=dict(count.calls),
                      seconds={k: round(v, 2) for k, v in count.seconds.items()},
                      rounds=len(metrics.get("rounds", [])), chosen_round=metrics.get("chosen_round"),
                      verified_mae_mm=ver["mae_mm"], verified_max_mm=ver["max_mm"],
                      optimized_mae_mm=metrics["optimized"]["mae_mm"], p_star_pa=metrics["p_star_pa"],
                      cache=None if args.no_cache else str(args.cache or fm.compilation_cache.default_cache_dir()),
                      design_overrides=over,
                      machine=dict(node=platform.node(), python=platform.python_version(), jax=jax.__version__,
                                   sparsax=importlib.metadata.version("sparsax")),
                      when=time.strftime("%Y-%m-%d %H:%M:%S"))
        runs = json.loads(args.out.read_text()) if args.out.exists() else []
        runs.append(record)
        write_json(args.out, runs)
        args.out.with_suffix(".md").write_text(markdown(runs))
        print(json.dumps({k: record[k] for k in ("panel", "wall_s", "compile_s", "phases_s", "verified_mae_mm",
                                                  "verified_max_mm", "p_star_pa")}))


if __name__ == "__main__":
    main()
