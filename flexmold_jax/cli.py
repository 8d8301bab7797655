"""The ``flexmold`` command line (thin layer: parse, call the library, report).

    flexmold simulate [CONFIG] [--out DIR] [--edge M] [--pressure PA]
    flexmold design CONFIG [--out DIR] [--resume] [--max-steps N]
    flexmold facade CONFIG [--out DIR] [--scheduler ADDRESS] [--workers N] [--resume]
    flexmold panels [NAME ...] [--check PANEL_OR_FILE ...] [--json] [--out DIR]
    flexmold bench [--quick] [--out DIR]

``simulate`` without CONFIG runs the default example: the paper's 660 x 880 mm
silicone membrane, clamped at its edge, under uniform suction, solved to
equilibrium; with a machine-scene TOML (:func:`flexmold_jax.config.load_scene`)
it runs the machine (inflate, deflate onto the supports). ``design`` and
``facade`` read experiment configs (:mod:`flexmold_jax.experiment`). User
mistakes (missing or unreadable config, unknown key, bad value, unknown panel,
unreadable panel file) end with a one-line ``flexmold: error: ...`` and exit
code 2; a run that fails numerically ends with exit code 1 (set
``FLEXMOLD_DEBUG=1`` for the traceback). ``simulate``, ``design`` and ``facade``
turn on JAX's persistent compilation cache (:mod:`flexmold_jax.compilation_cache`;
``flexmold --no-compile-cache COMMAND ...`` runs without it).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from .compilation_cache import enable_compilation_cache

__all__ = ["main", "build_parser"]

ROOT = Path(__file__).resolve().parents[1]
CACHED_COMMANDS = ("simulate", "design", "facade")  # bench measures compilation; panels compiles little


class UsageError(ValueError):
    """A user mistake that is not a config error (bad option value, missing folder...)."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``flexmold: error: ... (see `flexmold X --help`)``, exit 2."""

    def error(self, message):
        print(f"flexmold: error: {message} (see `{self.prog} --help`)", file=sys.stderr)
        raise SystemExit(2)


def _one_line(err) -> str:
    text = str(err) or type(err).__name__
    return " ".join(text.split())


# -- simulate -----------------------------------------------------------------------------------------

def _simulate_default(args) -> int:
    from . import Material, rectangle_by_edge, solve_equilibrium
    from .output import write_json, write_membrane

    edge = 0.02 if args.edge is None else args.edge
    pressure = -600.0 if args.pressure is None else args.pressure
    if not edge > 0 or not np.isfinite(pressure):
        raise UsageError("--edge must be positive and --pressure finite")
    mesh = rectangle_by_edge(0.66, 0.88, edge, pattern="alternating")
    mat = Material()
    sol = solve_equilibrium(mesh, mat, mesh.V_rest, mesh.boundary_vertex, p=pressure, g=9.81,
                            progress=True)
    out = Path(args.out or "out/example")
    disp = sol.x - mesh.V_rest
    pdata = {"pinned": mesh.boundary_vertex, "displacement": disp, "height": sol.x[:, 1]}
    write_membrane(out / "membrane.vtu", sol.x, mesh.F, pdata)
    write_membrane(out / "membrane.ply", sol.x, mesh.F, pdata)
    summary = dict(status=sol.status.name, converged=sol.converged, iterations=sol.iterations,
                   residual_n=sol.residual, energy_j=sol.energy, pressure_pa=pressure,
                   n_vertices=mesh.n_vertices, n_faces=mesh.n_faces, mean_edge_m=mesh.mean_edge_length,
                   min_height_m=float(sol.x[:, 1].min()), timings_s=sol.timings, stats=sol.stats)
    write_json(out / "summary.json", summary)
    print(f"membrane {mesh.n_vertices} vertices, p = {pressure:g} Pa: {sol.summary()}")
    print(f"centre sag {-sol.x[:, 1].min() * 1e3:.2f} mm; wrote {out}/membrane.vtu, membrane.ply, summary.json")
    return 0 if sol.converged else 1


def _simulate_scene(args) -> int:
    import dataclasses

    from .config import ConfigError, load_scene, read_toml
    from .experiment import config_kind
    from .machine import deflate, height_at
    from .output import write_deflation
    from .output import write_json

    path = Path(args.config)
    kind = config_kind(read_toml(path)) if path.is_file() else "scene"
    if kind in ("design", "facade"):
        raise ConfigError(f"{path.name} is a {kind} config, not a machine scene (run it with `flexmold {kind}`)")
    scene = load_scene(path)
    if args.edge is not None:
        m = scene.membrane
        coarse = None if m.coarse_edge is None else max(m.coarse_edge, args.edge)
        band = None if m.band_edge is None else min(m.band_edge, args.edge)
        scene = dataclasses.replace(scene, membrane=dataclasses.replace(m, edge=args.edge, coarse_edge=coarse,
                                                                        band_edge=band))
    if args.pressure is not None and not np.isfinite(args.pressure):
        raise UsageError("--pressure must be finite")
    out = Path(args.out or Path("out") / path.stem)
    mesh = scene.mesh
    print(f"scene {path.name}: {mesh.n_vertices} vertices, {len(scene.supports)} supports, "
          f"p = {scene.pressure if args.pressure is None else args.pressure:g} Pa")
    res = deflate(scene, p=args.pressure, progress=True)
    files = [p.name for p in write_deflation(scene, res, out)]
    x = res.x
    centre = float(height_at(x, mesh.F, np.zeros((1, 2)))[0])
    per_support = {str(i): int(np.sum(res.contact_curve == i)) for i in range(len(scene.supports))}
    sol = res.solution
    summary = dict(config=str(path), status=sol.status.name, converged=bool(sol.converged),
                   pressure_pa=float(res.pressure), inflate_pressure_pa=float(res.inflate_pressure),
                   n_vertices=mesh.n_vertices, n_faces=mesh.n_faces, mean_edge_m=mesh.mean_edge_length,
                   n_contact_vertices=int(res.contact.sum()), contact_vertices_per_support=per_support,
                   n_load_steps=len(res.steps), min_height_m=float(x[:, 1].min()), centre_height_m=centre,
                   timings_s=res.timings)
    files.append(write_json(out / "summary.json", summary).name)
    print(f"p = {res.pressure:g} Pa: {int(res.contact.sum())} contact vertices, centre height {centre * 1e3:.2f} mm, "
          f"{len(res.steps)} load steps, {res.timings.get('total', float('nan')):.1f} s")
    print(f"wrote {out}/" + ", ".join(files))
    return 0 if sol.converged else 1


def _simulate(args) -> int:
    return _simulate_default(args) if args.config is None else _simulate_scene(args)


# -- design / facade ---------------------------------------------------------------------------------

def _with_max_steps(cfg, max_steps):
    import dataclasses
    if max_steps is None:
        return cfg
    if max_steps < 0:
        raise UsageError(f"--max-steps must be >= 0, found {max_steps}")
    return dataclasses.replace(cfg, design=dataclasses.replace(cfg.design, max_steps=max_steps))


def _metric_line(summary) -> str:
    m = summary.get("metrics") or {}
    parts = []
    for key, label in (("initial", "initial"), ("optimized", "optimised"), ("verification", "verification")):
        v = m.get(key)
        if v:
            parts.append(f"{label} MAE {v['mae_mm']:.3f} / MAX {v['max_mm']:.3f} mm")
    return "; ".join(parts)


def _design(args) -> int:
    from .experiment import load_design_config, run_design

    cfg = _with_max_steps(load_design_config(args.config), args.max_steps)
    out = Path(args.out or cfg.out.dir or Path("out") / Path(args.config).stem)
    if args.resume:
        ck = out / "checkpoint.npz"
        print(f"resuming from {ck}" if ck.is_file() else f"no checkpoint at {ck}: starting from scratch")
    panel = cfg.panel.load()  # an unreadable panel file is a user error before anything runs
    print(f"designing {cfg.panel.title} ({cfg.machine.scene().mesh.n_vertices} membrane vertices, "
          f"max {cfg.design.max_steps} steps) -> {out}")
    summary = run_design(cfg, out, resume=args.resume, progress=not args.quiet,
                         figures=False if args.no_figures else None, panel=panel)
    print(f"{summary['panel']}: p* = {summary['p_star_pa']:.1f} Pa, {summary['steps']} steps, "
          f"{summary['seconds']:.1f} s; {_metric_line(summary)}")
    print(f"wrote {out}/ ({len(summary['files']) + 1} files: metrics.json, run.json, ...)")
    return 0


def _facade(args) -> int:
    import dataclasses

    from .experiment import check_panel_names, load_facade_config, run_facade

    cfg = load_facade_config(args.config)
    if args.panels:
        check_panel_names(args.panels)
        cfg = dataclasses.replace(cfg, panels=tuple(args.panels))
    cfg = _with_max_steps(cfg, args.max_steps)
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be >= 1, found {args.workers}")
    out = Path(args.out or cfg.out.dir or Path("out") / Path(args.config).stem)
    where = args.scheduler or f"LocalCluster({args.workers or cfg.workers} workers"
    where += "" if args.scheduler else (", threads)" if args.threads else ", processes)")
    print(f"facade: {len(cfg.panels)} panels {list(cfg.panels)} on {where} -> {out}")
    record = run_facade(cfg, out, workers=args.workers, scheduler=args.scheduler, processes=not args.threads,
                        figures=False if args.no_figures else None, progress=not args.quiet,
                        skip_existing=args.skip_existing)
    print((out / "facade.md").read_text())
    print(f"wrote {out}/facade.json, facade.md and one folder per panel")
    return 1 if record["n_failed"] else 0


# -- panels / bench ---------------------------------------------------------------------------------

def _panels(args) -> int:
    from .geometry import panels
    from .output import write_json

    if args.check:
        return _check_panels(args)
    names = args.names or panels.names()
    try:
        from .experiment import check_panel_names
        check_panel_names(names)
    except ValueError as err:
        raise UsageError(str(err)) from None
    rows = panels.summary(names)
    for r in rows:
        key = r["name"] if r["name"] in panels.PAPER_K_RANGES else "facade"
        r["paper_K_range"] = list(panels.PAPER_K_RANGES.get(key, (None, None)))
        r["description"] = panels.get(r["name"]).description
    header = "| panel | K min [1/m^2] | K max [1/m^2] | int abs(K) dA [sr] | H min [1/m] | H max [1/m] | paper K range |"
    lines = [header, "|---|---|---|---|---|---|---|"]
    for r in rows:
        lo, hi = r["paper_K_range"]
        scope = "" if r["name"] in panels.PAPER_K_RANGES else "facade "
        lines.append(f"| {r['name']} | {r['K_min']:.3f} | {r['K_max']:.3f} | {r['gauss_image_area']:.4f} | "
                     f"{r['H_min']:.3f} | {r['H_max']:.3f} | {scope}[{lo}, {hi}] |")
    table = "\n".join(lines) + "\n"
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print(table, end="")
    if args.out:
        out = Path(args.out)
        write_json(out / "panels.json", {"panels": rows})
        (out / "panels.md").write_text(table)
        print(f"wrote {out}/panels.json, panels.md", file=sys.stderr if args.json else sys.stdout)
    return 0


def _check_panels(args) -> int:
    """``flexmold panels --check``: the quick report of :func:`flexmold_jax.design.screen.check_panel`."""
    from .design.screen import check_panel
    from .experiment import PanelConfig
    from .geometry import panels
    from .machine import default_scene
    from .output import write_json

    loaded = []
    for item in args.check:
        try:
            cfg = PanelConfig(name=item) if item in panels.names() else PanelConfig(file=item)
            loaded.append(cfg.load())
        except (ValueError, OSError) as err:
            raise UsageError(f"--check {item}: {err}") from None
    scene = default_scene()
    rows = [check_panel(p, scene).as_dict() for p in loaded]
    lines = ["| panel | K min / max [1/m^2] | H min / max [1/m] | Weingarten fit rms / max [mm] | h0 (Eq. 7) [mm] | "
             "supports reach x / z [mm] | fits |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        verdict = "yes" if r["fits"] else "no: " + "; ".join(r["problems"])
        lines.append(f"| {r['name']} | {r['K_min']:.2f} / {r['K_max']:.2f} | {r['H_min']:.2f} / {r['H_max']:.2f} | "
                     f"{r['weingarten_rms_mm']:.3f} / {r['weingarten_max_mm']:.3f} | {r['h0_mm']:.0f} "
                     f"({r['h0_eq7_mm']:.0f}) | {r['supports_extent_mm'][0]:.0f} / {r['supports_extent_mm'][1]:.0f} | "
                     f"{verdict} |")
    table = "\n".join(lines) + "\n"
    print(json.dumps(rows, indent=2) if args.json else table, end="\n" if args.json else "")
    if args.out:
        out = Path(args.out)
        write_json(out / "checks.json", {"panels": rows})
        (out / "checks.md").write_text(table)
        print(f"wrote {out}/checks.json, checks.md", file=sys.stderr if args.json else sys.stdout)
    return 0 if all(r["fits"] for r in rows) else 1


BENCH_SCRIPTS = ("forward", "gradient", "weingarten", "resolution", "element_hessian")
DEFAULT_BENCH = ("forward", "gradient", "weingarten", "resolution")


def _bench_quick(args, out: Path) -> dict:
    import jax

    from . import Material, rectangle_by_edge, solve_equilibrium

    edge = args.edge
    if not edge > 0:
        raise UsageError(f"--edge must be positive, found {edge}")
    mesh = rectangle_by_edge(0.66, 0.88, edge, pattern="alternating")
    mat = Material()
    runs = []
    for label in ("first (with compilation)", "second (compiled)"):
        t = time.perf_counter()
        sol = solve_equilibrium(mesh, mat, mesh.V_rest, mesh.boundary_vertex, p=-600.0, g=9.81)
        runs.append(dict(run=label, seconds=time.perf_counter() - t, iterations=sol.iterations,
                         converged=bool(sol.converged), residual_n=sol.residual, timings_s=sol.timings))
        print(f"forward solve, {mesh.n_vertices} vertices, {label}: {runs[-1]['seconds']:.2f} s, "
              f"{sol.iterations} Newton iterations ({sol.status.name})")
    return dict(kind="quick", case="clamped 660 x 880 mm membrane, p = -600 Pa, gravity", edge_m=edge,
                n_vertices=mesh.n_vertices, runs=runs, jax=jax.__version__,
                devices=[str(d) for d in jax.devices()], cpus=os.cpu_count())


def _bench(args) -> int:
    from tqdm.auto import tqdm

    from .output import write_json

    out = Path(args.out or "out/bench")
    if args.quick:
        record = _bench_quick(args, out)
        write_json(out / "bench_quick.json", record)
        print(f"wrote {out}/bench_quick.json")
        return 0
    folder = ROOT / "benchmarks"
    if not folder.is_dir():
        raise UsageError(f"benchmark scripts not found in {folder} (run from a source checkout, or use --quick)")
    names = args.only or list(DEFAULT_BENCH)
    unknown = [n for n in names if n not in BENCH_SCRIPTS]
    if unknown:
        raise UsageError(f"unknown benchmark(s) {unknown}, expected some of {list(BENCH_SCRIPTS)}")
    rows = []
    for name in tqdm(names, desc="benchmarks", unit="script"):
        cmd = [sys.executable, str(folder / f"{name}.py")]
        result = out / f"{name}.json"
        if name == "element_hessian":  # no --out: it merges into benchmarks/results/element_hessian.json
            result = folder / "results" / "element_hessian.json"
        else:
            cmd += ["--out", str(result)]
        t = time.perf_counter()
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        rows.append(dict(script=name, command=cmd, returncode=proc.returncode, seconds=time.perf_counter() - t,
                         result=str(result), stdout_tail=proc.stdout[-4000:], stderr_tail=proc.stderr[-4000:]))
        tqdm.write(f"{name}: exit {proc.returncode}, {rows[-1]['seconds']:.1f} s -> {result}")
    write_json(out / "bench.json", dict(kind="scripts", runs=rows, cpus=os.cpu_count()))
    print(f"wrote {out}/bench.json")
    return 0 if all(r["returncode"] == 0 for r in rows) else 1


# -- parser -----------------------------------------------------------------------------------------

def _sub(sub, name, help, epilog, run):
    p = sub.add_parser(name, help=help, description=help, epilog=epilog,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.set_defaults(run=run)
    return p


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="flexmold", description=__doc__.split("\n\n")[0],
                     formatter_class=argparse.RawDescriptionHelpFormatter,
                     epilog="examples:\n  flexmold simulate --out out/example --edge 0.02\n"
                            "  flexmold design experiments/configs/default.toml --out out/default\n"
                            "  flexmold facade experiments/configs/facade.toml --workers 2\n"
                            "  flexmold panels --json\n  flexmold bench --quick")
    parser.add_argument("--no-compile-cache", action="store_true",
                        help="do not use JAX's persistent compilation cache (FLEXMOLD_JAX_CACHE, default "
                             "~/.cache/flexmold_jax/jax) for simulate, design and facade")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)

    sim = _sub(sub, "simulate", "clamped membrane under suction (default example), or a machine scene TOML",
               "examples:\n  flexmold simulate --out out/example            # the default example\n"
               "  flexmold simulate scene.toml --out out/scene    # load_scene(scene.toml), inflate + deflate\n\n"
               "A scene TOML holds the MachineScene fields: [[supports]] points = [[x, y, z], ...] (or [square]),\n"
               "pressure, gravity, [membrane], [material], [schedule], [contact] (flexmold_jax/machine/scene.py).",
               _simulate)
    sim.add_argument("config", nargs="?", metavar="CONFIG", help="machine scene TOML (default: the clamped example)")
    sim.add_argument("--out", help="output folder (default: out/example, or out/<CONFIG stem>)")
    sim.add_argument("--edge", type=float, help="mesh edge length, m (default 0.02; with CONFIG: overrides membrane.edge)")
    sim.add_argument("--pressure", type=float, help="pressure, Pa (default -600; with CONFIG: overrides the scene's)")

    des = _sub(sub, "design", "design the supports, p* and pose for one panel (paper Sec. 4-5)",
               "examples:\n  flexmold design experiments/configs/default.toml --out out/default\n"
               "  flexmold design experiments/configs/tp1.toml --out out/tp1 --resume\n\n"
               "Writes metrics.json, membrane.vtu/.ply, verification.vtu, target.vtu, curves.csv/.dxf,\n"
               "machine.json, figures, run.json (config + summary) and checkpoint.npz into OUT.",
               _design)
    des.add_argument("config", metavar="CONFIG", help="design config TOML (see flexmold_jax/experiment.py)")
    des.add_argument("--out", help="output folder (default: [out] dir of the config, else out/<CONFIG stem>)")
    des.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.npz")
    des.add_argument("--max-steps", type=int, help="override design.max_steps")
    des.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    des.add_argument("--quiet", action="store_true", help="no progress bars")

    fac = _sub(sub, "facade", "design every facade panel in parallel (dask.distributed)",
               "examples:\n  flexmold facade experiments/configs/facade.toml --out out/facade --workers 2\n"
               "  flexmold facade experiments/configs/facade.toml --scheduler tcp://10.0.0.5:8786\n"
               "  flexmold facade experiments/configs/facade.toml --panels P5 P8 --max-steps 4\n\n"
               "Each panel's outputs go to OUT/<panel>/; OUT/facade.json and OUT/facade.md hold the per-panel\n"
               "metrics, p*, times, the worker count and the wall time (compare --workers 1 and 2).",
               _facade)
    fac.add_argument("config", metavar="CONFIG", help="facade config TOML")
    fac.add_argument("--out", help="output folder (default: [out] dir of the config, else out/<CONFIG stem>)")
    fac.add_argument("--scheduler", metavar="ADDRESS", help="dask scheduler address (default: a LocalCluster)")
    fac.add_argument("--workers", type=int, help="LocalCluster workers, one thread each (default: config's workers)")
    fac.add_argument("--threads", action="store_true", help="LocalCluster workers as threads, not processes")
    fac.add_argument("--panels", nargs="+", metavar="NAME", help="design only these panels")
    fac.add_argument("--max-steps", type=int, help="override design.max_steps")
    fac.add_argument("--resume", "--skip-existing", dest="skip_existing", action="store_true",
                     help="finish an interrupted run: reuse OUT/<panel>/run.json of the panels designed already")
    fac.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    fac.add_argument("--quiet", action="store_true", help="no progress bar")

    pan = _sub(sub, "panels", "list the library panels with their curvature (K min/max, int abs(K) dA), or check "
               "whether the machine can make a panel",
               "examples:\n  flexmold panels\n  flexmold panels --json\n  flexmold panels TP1 P8 --out out/panels\n"
               "  flexmold panels --check P1 P2 my_panel.ply --out out/checks\n\n"
               "--check reports, before any simulation, the panel's curvature, how well a Weingarten surface fits it\n"
               "(the design's start can be no closer) and whether the initial supports fit the default machine;\n"
               "exit code 1 when one does not.",
               _panels)
    pan.add_argument("names", nargs="*", metavar="NAME", help="panels to list (default: all)")
    pan.add_argument("--check", nargs="+", metavar="PANEL_OR_FILE", help="library panels or panel files to check")
    pan.add_argument("--json", action="store_true", help="print JSON instead of a table")
    pan.add_argument("--out", help="also write panels.json and panels.md into this folder")

    ben = _sub(sub, "bench", "run the benchmark scripts in benchmarks/ (or a quick forward-solve timing)",
               "examples:\n  flexmold bench --quick --out out/bench\n"
               "  flexmold bench --only forward weingarten --out out/bench\n\n"
               f"Scripts: {', '.join(BENCH_SCRIPTS)} (default: {', '.join(DEFAULT_BENCH)}; element_hessian\n"
               "merges into benchmarks/results/element_hessian.json). The full scripts take long (40k-vertex sheets).",
               _bench)
    ben.add_argument("--quick", action="store_true", help="one forward solve of the default example, timed twice")
    ben.add_argument("--only", nargs="+", metavar="NAME", help="benchmark scripts to run")
    ben.add_argument("--edge", type=float, default=0.02, help="--quick: mesh edge length, m (default 0.02)")
    ben.add_argument("--out", help="output folder (default: out/bench)")
    return parser


def main(argv=None) -> int:
    from .config import ConfigError

    args = build_parser().parse_args(argv)
    debug = os.environ.get("FLEXMOLD_DEBUG", "") not in ("", "0")
    try:
        if args.command in CACHED_COMMANDS and not args.no_compile_cache:
            enable_compilation_cache(keep_existing=True)
        return args.run(args)
    except (ConfigError, ValueError, OSError) as err:
        if debug:
            raise
        print(f"flexmold: error: {_one_line(err)}", file=sys.stderr)
        return 2
    except RuntimeError as err:  # DeflationError, EquilibriumError: the run failed, not the input
        if debug:
            raise
        print(f"flexmold: error: {type(err).__name__}: {_one_line(err)} (FLEXMOLD_DEBUG=1 shows the traceback)",
              file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("flexmold: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
