"""Reproduce the paper's Table 1 (accuracy of the four test panels TP1..TP4).

    python experiments/reproduce_table1.py [--panels TP1 TP2 TP3 TP4] [--out benchmarks/results/table1]
                                           [--max-steps N] [--design KEY=VALUE ...]
    python experiments/reproduce_table1.py --from-results benchmarks/results/table1   # only rebuild the tables

Designs each panel with ``experiments/configs/tp<i>.toml`` into OUT/<panel>/ (what ``flexmold
design`` writes: metrics.json, curves.csv/.dxf, VTU/PLY, machine.json, figures; the repository
keeps metrics.json and curves.csv of each), or, with ``--from-results DIR``, reads the
DIR/<panel>/metrics.json written before. Then writes OUT/table1.md and OUT/table1.json over every
panel found in OUT (or DIR), so designing one panel updates its row and keeps the others: our
optimised and verified (re-simulated) errors beside the paper's numbers, the upper part of
Table 1 ("simulated", the paper's optimisation results) and the lower part ("scanned" membranes).
The default OUT is ``benchmarks/results/table1``, where the current results are stored.

Axes: the paper's z is the vertical, ours is y; so paper x = our x, paper y = our z, paper
z = our y. Percentages: the paper's caption divides x/y-MAPE by the bounding-box side, but
its printed values are (to rounding) every error over the spatial diagonal of the box; we
print ours the same way (error / our diagonal of the panel's bounding box).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
DEFAULT_OUT = ROOT / "benchmarks" / "results" / "table1"
PANELS = ("TP1", "TP2", "TP3", "TP4")
COLUMNS = ("total", "x", "y", "z")  # paper axes

# Table 1, mm and % (MAE, MAPE, MAX, RMAX) per paper axis.
_T = lambda *v: {a: dict(mae_mm=v[2 * i], mape_pct=v[2 * i + 1], max_mm=v[8 + 2 * i], rmax_pct=v[9 + 2 * i])
                 for i, a in enumerate(COLUMNS)}
PAPER = {
    "simulated": {  # upper table: the paper's optimisation results
        "TP1": _T(0.41, 0.13, 0.04, 0.01, 0.06, 0.02, 0.40, 0.13, 2.03, 0.64, 0.39, 0.12, 0.50, 0.16, 1.93, 0.61),
        "TP2": _T(0.99, 0.30, 0.14, 0.04, 0.24, 0.07, 0.93, 0.29, 3.76, 1.16, 0.85, 0.26, 2.11, 0.65, 3.00, 0.92),
        "TP3": _T(0.39, 0.12, 0.03, 0.01, 0.06, 0.02, 0.38, 0.12, 1.69, 0.52, 0.22, 0.07, 0.57, 0.18, 1.59, 0.49),
        "TP4": _T(0.75, 0.23, 0.03, 0.01, 0.16, 0.05, 0.72, 0.22, 2.78, 0.86, 0.19, 0.06, 0.92, 0.29, 2.62, 0.82),
    },
    "scanned": {  # lower table: laser scans of the deflated membrane
        "TP1": _T(0.37, 0.10, 0.04, 0.01, 0.06, 0.02, 0.36, 0.10, 1.33, 0.37, 0.30, 0.08, 0.46, 0.13, 1.25, 0.35),
        "TP2": _T(0.87, 0.27, 0.13, 0.04, 0.20, 0.06, 0.82, 0.26, 2.72, 0.85, 0.97, 0.30, 1.32, 0.41, 2.69, 0.84),
        "TP3": _T(0.41, 0.13, 0.03, 0.01, 0.07, 0.02, 0.40, 0.13, 1.68, 0.53, 0.21, 0.07, 0.55, 0.17, 1.59, 0.50),
        "TP4": _T(0.39, 0.12, 0.01, 0.00, 0.10, 0.03, 0.38, 0.12, 1.26, 0.39, 0.13, 0.04, 0.53, 0.17, 1.15, 0.36),
    },
}
OUR_AXIS = {"x": "x", "y": "z", "z": "y"}  # paper axis -> our axis


def to_paper_axes(m: dict) -> dict:
    """Our table1_metrics block -> {total, x, y, z} in the paper's axes, % over the box diagonal."""
    diag = m.get("diagonal_mm")
    pct = lambda v: None if v is None or not diag else 100.0 * v / diag
    out = {"total": dict(mae_mm=m["mae_mm"], mape_pct=pct(m["mae_mm"]), max_mm=m["max_mm"], rmax_pct=pct(m["max_mm"]))}
    for a in ("x", "y", "z"):
        b = m[OUR_AXIS[a]]
        out[a] = dict(mae_mm=b["mae_mm"], mape_pct=pct(b["mae_mm"]), max_mm=b["max_mm"], rmax_pct=pct(b["max_mm"]))
    return out


def read_metrics(folder: Path) -> dict:
    """The metrics blocks ({"optimized": ..., "verification": ..., ...}) of one design folder."""
    for name in ("metrics.json", "run.json"):
        f = folder / name
        if f.is_file():
            data = json.loads(f.read_text())
            if "optimized" not in data and isinstance(data.get("metrics"), dict):
                data = dict(data["metrics"], p_star_pa=data.get("p_star_pa"), steps=data.get("steps"))
            if "optimized" in data:
                return data
    raise FileNotFoundError(f"no metrics.json with an 'optimized' block in {folder}")


def present(results: Path) -> list:
    """The panels of PANELS that have a results folder with a metrics.json in ``results``."""
    return [p for p in PANELS if any((results / n / f).is_file() for n in (p, p.lower())
                                     for f in ("metrics.json", "run.json"))]


def _find(results: Path, panel: str) -> Path:
    for cand in (results / panel, results / panel.lower()):
        if cand.is_dir():
            return cand
    raise FileNotFoundError(f"no results folder for {panel} in {results} (expected {results / panel})")


def _cell(block, axis, kind):
    v = block[axis][f"{kind}_mm"]
    p = block[axis]["mape_pct" if kind == "mae" else "rmax_pct"]
    return "-" if v is None else (f"{v:.2f} mm" + ("" if p is None else f" ({p:.2f}%)"))


def markdown(rows: dict) -> str:
    head = ("| panel | source | Total MAE (MAPE) | x-MAE | y-MAE | z-MAE | Total MAX (RMAX) | x-MAX | y-MAX | z-MAX |\n"
            "|---|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for panel, r in rows.items():
        entries = [("paper, simulated", r["paper_simulated"]), ("ours, optimised", r.get("optimized")),
                   ("ours, verification", r.get("verification")), ("paper, scanned", r["paper_scanned"])]
        for label, b in entries:
            if b is None:
                continue
            cells = [_cell(b, a, "mae") for a in COLUMNS] + [_cell(b, a, "max") for a in COLUMNS]
            lines.append(f"| {panel} | {label} | " + " | ".join(cells) + " |")
    notes = ("\nAxes as in the paper (z vertical; our y). Our percentages: error / spatial diagonal of the panel's "
             "bounding box. 'verification': the design re-simulated from scratch with the extracted curves, pose "
             "re-fitted by ICP.\n")
    ratio = ["", "| panel | p* [Pa] | steps | MAE opt / paper | MAX opt / paper | MAE verif / paper | MAX verif / paper |",
             "|---|---|---|---|---|---|---|"]
    for panel, r in rows.items():
        q = r["ratio_to_paper"]
        f = lambda v: "-" if v is None else f"{v:.2f}"
        ratio.append(f"| {panel} | {f(r.get('p_star_pa'))} | {r.get('steps', '-')} | {f(q['optimized_mae'])} | "
                     f"{f(q['optimized_max'])} | {f(q['verification_mae'])} | {f(q['verification_max'])} |")
    return "# Table 1: accuracy of the test panels\n\n" + head + "\n".join(lines) + "\n" + notes + "\n".join(ratio) + "\n"


def build(results: Path, panels) -> dict:
    rows = {}
    for panel in panels:
        m = read_metrics(_find(results, panel))
        opt = to_paper_axes(m["optimized"])
        ver = to_paper_axes(m["verification"]) if m.get("verification") else None
        sim = PAPER["simulated"][panel]
        ratio = lambda b, k: None if b is None else b["total"][f"{k}_mm"] / sim["total"][f"{k}_mm"]
        rows[panel] = dict(paper_simulated=sim, paper_scanned=PAPER["scanned"][panel], optimized=opt,
                           verification=ver, p_star_pa=m.get("p_star_pa"), steps=m.get("steps"),
                           ratio_to_paper=dict(optimized_mae=ratio(opt, "mae"), optimized_max=ratio(opt, "max"),
                                               verification_mae=ratio(ver, "mae"), verification_max=ratio(ver, "max")))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="example:\n  python experiments/reproduce_table1.py --panels TP1 --out out/table1")
    ap.add_argument("--out", type=Path, default=None,
                    help="output folder (default benchmarks/results/table1; with --from-results: DIR)")
    ap.add_argument("--from-results", type=Path, metavar="DIR", help="read DIR/<panel>/metrics.json instead of designing")
    ap.add_argument("--panels", nargs="+", default=None, choices=PANELS,
                    help="panels to design (default: all four; with --from-results: those found in DIR)")
    ap.add_argument("--configs", type=Path, default=HERE / "configs", help="folder of tp<i>.toml")
    ap.add_argument("--max-steps", type=int, help="override design.max_steps")
    ap.add_argument("--design", action="append", default=[], metavar="KEY=VALUE",
                    help="override a DesignOptions field for every panel (VALUE in TOML syntax; a bare word is a "
                         "string), e.g. --design rounds=1 --design trust_radius=0.002")
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--no-compile-cache", action="store_true",
                    help="do not use JAX's persistent compilation cache (flexmold_jax/compilation_cache.py)")
    args = ap.parse_args(argv)
    if args.out is None:
        args.out = args.from_results if args.from_results is not None else DEFAULT_OUT
    if args.from_results is None and not args.no_compile_cache:
        from flexmold_jax import enable_compilation_cache
        enable_compilation_cache(keep_existing=True)

    from flexmold_jax.config import ConfigError
    from flexmold_jax.output import write_json

    try:
        results = args.from_results
        if results is None:
            import dataclasses

            from flexmold_jax.experiment import design_overrides, load_design_config, run_design
            results = args.out
            for panel in args.panels or PANELS:
                cfg = load_design_config(args.configs / f"{panel.lower()}.toml")
                overrides = design_overrides(args.design, cfg.design)
                if args.max_steps is not None:
                    overrides["max_steps"] = args.max_steps
                cfg = dataclasses.replace(cfg, design=dataclasses.replace(cfg.design, **overrides))
                print(f"designing {panel} -> {results / panel}", flush=True)
                s = run_design(cfg, results / panel, figures=not args.no_figures)
                print(f"{panel}: p* = {s['p_star_pa']:.1f} Pa, {s['steps']} steps, {s['seconds']:.0f} s", flush=True)
        panels = (args.panels or present(results)) if args.from_results is not None else present(results)
        if not panels:
            raise FileNotFoundError(f"no <panel>/metrics.json in {results}")
        rows = build(results, panels)
    except (ConfigError, ValueError, OSError) as err:
        print(f"reproduce_table1: error: {err}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    where = Path(results).resolve()
    where = where.relative_to(ROOT) if where.is_relative_to(ROOT) else where
    write_json(args.out / "table1.json", dict(panels=rows, results=str(where), paper=PAPER,
                                              axes="paper (x, y, z) = ours (x, z, y); z / y vertical",
                                              percent="error / spatial diagonal of the panel bounding box"))
    md = markdown(rows)
    (args.out / "table1.md").write_text(md)
    print(md)
    print(f"wrote {args.out / 'table1.md'}, {args.out / 'table1.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
