"""The ``flexmold`` command line: parse, check every value, call the library, report.

    flexmold simulate [CONFIG] [--out DIR] [--edge M] [--pressure PA] [--force] [--max-vertices N]
    flexmold design CONFIG [--out DIR] [--resume | --force] [--max-steps N] [--max-vertices N]
    flexmold facade CONFIG [--out DIR] [--scheduler ADDRESS] [--workers N] [--resume | --force]
    flexmold panels [NAME ...] [--check PANEL_OR_FILE ...] [--json] [--out DIR]
    flexmold bench [--quick] [--out DIR]
    flexmold serve [CONFIG] [--host HOST] [--port N] [--out DIR]

``simulate`` without CONFIG runs the default example: the paper's 660 x 880 mm
silicone membrane, clamped at its edge, under uniform suction, solved to
equilibrium; with a machine-scene TOML (:func:`flexmold_jax.config.load_scene`)
it runs the machine (inflate, deflate onto the supports). ``design`` and
``facade`` read experiment configs (:mod:`flexmold_jax.experiment`). User
mistakes (missing or unreadable config, unknown key, bad value, unknown panel,
unreadable panel file, a mesh too large, an output folder that cannot take the
results, a damaged checkpoint) end with a one-line ``flexmold: error: ...`` and
exit code 2 before any work; a run that fails numerically ends with exit code 1
(set ``FLEXMOLD_DEBUG=1`` for the traceback). ``simulate``, ``design``,
``facade`` and ``panels`` turn on JAX's persistent compilation cache
(:mod:`flexmold_jax.compilation_cache`;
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
CACHED_COMMANDS = ("simulate", "design", "facade", "serve", "panels")  # bench measures compilation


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


def _check_option(option: str, value, cls, name: str):
    """Refuse ``value`` of command-line ``option`` unless it lies in the range of field ``name`` of ``cls``."""
    from .ranges import FieldError, check_value, field_ranges
    try:
        check_value(option, value, field_ranges(cls)[name])
    except FieldError as err:
        raise UsageError(str(err)) from None


def _max_vertices(args):
    """The --max-vertices limit (None: no limit)."""
    if args.max_vertices is not None and args.max_vertices < 0:
        raise UsageError(f"--max-vertices must be a whole number >= 0 (0: no limit), found {args.max_vertices}")
    return None if args.max_vertices == 0 else args.max_vertices


def _out_folder(path, *, resume: bool = False, force: bool = False, again: str = "") -> Path:
    """The output folder ``path``, checked before any work: refused (naming --out) when it is a file,
    lies under a file, cannot be written, or holds files already without ``resume`` or ``force``."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: is a file, not a folder")
    parent = out
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise UsageError(f"--out {out}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"--out {out}: cannot write into {parent} (permission denied)")
    if out.is_dir() and not (resume or force) and any(out.iterdir()):
        raise UsageError(f"--out {out}: the folder holds files already; give --force to write into it{again}, "
                         "or choose another --out")
    return out


def _end_progress_bars():
    """Close the progress bars a failed or interrupted run left open, so that its message gets a line of its own."""
    from tqdm import tqdm
    for bar in list(getattr(tqdm, "_instances", ())):
        bar.close()


# -- simulate -----------------------------------------------------------------------------------------

def _simulate_default(args) -> int:
    from . import Material, rectangle_by_edge, solve_equilibrium
    from .output import write_json, write_membrane

    from .config import check_mesh_size
    from .machine import MachineScene, MembraneConfig

    edge = 0.02 if args.edge is None else args.edge
    pressure = -600.0 if args.pressure is None else args.pressure
    _check_option("--edge", edge, MembraneConfig, "edge")
    _check_option("--pressure", pressure, MachineScene, "pressure")
    try:  # the example's sheet: a uniform grid, as MembraneConfig describes it
        sheet = MembraneConfig(edge=edge, coarse_edge=None, band_edge=0)
    except ValueError as err:
        raise UsageError(f"--edge: {err}") from None
    check_mesh_size(sheet, "--edge", _max_vertices(args))
    out = _out_folder(args.out or "out/example", force=args.force)
    mesh = rectangle_by_edge(sheet.width, sheet.depth, edge, pattern="alternating")
    mat = Material()
    sol = solve_equilibrium(mesh, mat, mesh.V_rest, mesh.boundary_vertex, p=pressure, g=9.81,
                            progress=True)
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

    from .config import ConfigError, check_mesh_size, load_scene, read_toml
    from .experiment import config_kind
    from .machine import MachineScene, MembraneConfig, deflate, height_at
    from .output import write_deflation
    from .output import write_json

    path = Path(args.config)
    kind = config_kind(read_toml(path))
    if kind in ("design", "facade"):
        raise ConfigError(f"{path.name} is a {kind} config, not a machine scene (run it with `flexmold {kind}`)")
    scene = load_scene(path)
    if args.edge is not None:
        _check_option("--edge", args.edge, MembraneConfig, "edge")
        m = scene.membrane
        coarse = None if m.coarse_edge is None else max(m.coarse_edge, args.edge)
        band = None if m.band_edge is None else min(m.band_edge, args.edge)
        try:
            scene = dataclasses.replace(scene, membrane=dataclasses.replace(m, edge=args.edge, coarse_edge=coarse,
                                                                            band_edge=band))
        except ValueError as err:
            raise UsageError(f"--edge: {err}") from None
    if args.pressure is not None:
        _check_option("--pressure", args.pressure, MachineScene, "pressure")
    check_mesh_size(scene.membrane, f"{path.name}.membrane" if args.edge is None else "--edge", _max_vertices(args))
    out = _out_folder(args.out or Path("out") / path.stem, force=args.force)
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

    from .design import DesignOptions
    if max_steps is None:
        return cfg
    _check_option("--max-steps", max_steps, DesignOptions, "max_steps")
    return dataclasses.replace(cfg, design=dataclasses.replace(cfg.design, max_steps=max_steps))


def _design(args) -> int:
    from .config import check_mesh_size
    from .design.checkpoint import load_checkpoint
    from .experiment import load_design_config, run_design
    from .output import metric_line

    cfg = _with_max_steps(load_design_config(args.config), args.max_steps)
    check_mesh_size(cfg.machine.membrane, f"{Path(args.config).name}.machine.membrane", _max_vertices(args))
    out = _out_folder(args.out or cfg.out.dir or Path("out") / Path(args.config).stem, resume=args.resume,
                      force=args.force, again=", --resume to continue the design checkpointed there")
    if args.resume:
        ck = out / "checkpoint.npz"
        load_checkpoint(ck)  # a damaged or foreign checkpoint is refused before anything runs
        print(f"resuming from {ck}" if ck.is_file() else f"no checkpoint at {ck}: starting from scratch")
    panel = cfg.panel.load()  # an unreadable panel file is a user error before anything runs
    print(f"designing {cfg.panel.title} (about {cfg.machine.membrane.vertex_estimate():,} membrane vertices, "
          f"max {cfg.design.max_steps} steps) -> {out}")
    summary = run_design(cfg, out, resume=args.resume, progress=not args.quiet,
                         figures=False if args.no_figures else None, panel=panel)
    print(f"{summary['panel']}: p* = {summary['p_star_pa']:.1f} Pa, {summary['steps']} steps, "
          f"{summary['seconds']:.1f} s; {metric_line(summary)}")
    print(f"wrote {out}/ ({len(summary['files']) + 1} files: metrics.json, run.json, ...)")
    return 0


def _facade(args) -> int:
    import dataclasses

    from .config import check_mesh_size
    from .experiment import FacadeConfig, check_panel_names, load_facade_config
    from .facade import run_facade
    from .output.facade import facade_verdict

    cfg = load_facade_config(args.config)
    if args.panels:
        check_panel_names(args.panels)
        cfg = dataclasses.replace(cfg, panels=tuple(args.panels))
    cfg = _with_max_steps(cfg, args.max_steps)
    if args.workers is not None:
        _check_option("--workers", args.workers, FacadeConfig, "workers")
    check_mesh_size(cfg.machine.membrane, f"{Path(args.config).name}.machine.membrane", _max_vertices(args))
    out = _out_folder(args.out or cfg.out.dir or Path("out") / Path(args.config).stem, resume=args.skip_existing,
                      force=args.force, again=", --resume to finish the facade designed there")
    where = args.scheduler or f"LocalCluster({args.workers or cfg.workers} workers"
    where += "" if args.scheduler else (", threads)" if args.threads else ", processes)")
    print(f"facade: {len(cfg.panels)} panels {list(cfg.panels)} on {where} -> {out}")
    record = run_facade(cfg, out, workers=args.workers, scheduler=args.scheduler, processes=not args.threads,
                        figures=False if args.no_figures else None, progress=not args.quiet,
                        skip_existing=args.skip_existing)
    print((out / "facade.md").read_text())
    print(f"wrote {out}/facade.json, facade.md, assembled.png and one folder per panel")
    print(facade_verdict(record))
    return 1 if record["n_failed"] else 0


# -- panels / bench ---------------------------------------------------------------------------------

def _panels(args) -> int:
    from .geometry import panels
    from .output import panels_table, write_json, write_text

    if args.check:
        return _check_panels(args)
    out = None if args.out is None else _out_folder(args.out, force=True)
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
    table = panels_table(rows)
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print(table, end="")
    if out is not None:
        write_json(out / "panels.json", {"panels": rows})
        write_text(out / "panels.md", table)
        print(f"wrote {out}/panels.json, panels.md", file=sys.stderr if args.json else sys.stdout)
    return 0


def _check_panels(args) -> int:
    """``flexmold panels --check``: the quick report of :func:`flexmold_jax.design.screen.check_panel`."""
    from .design.screen import check_panel
    from .experiment import PanelConfig
    from .geometry import panels
    from .machine import default_scene
    from .output import checks_table, write_json, write_text

    out = None if args.out is None else _out_folder(args.out, force=True)
    loaded = []
    for item in args.check:
        try:
            cfg = PanelConfig(name=item) if item in panels.names() else PanelConfig(file=item)
            loaded.append(cfg.load())
        except (ValueError, OSError) as err:
            text = str(err)  # most name the file already
            raise UsageError(f"--check {text}" if text.startswith(item) else f"--check {item}: {text}") from None
    scene = default_scene()
    rows = [check_panel(p, scene).as_dict() for p in loaded]
    table = checks_table(rows)
    print(json.dumps(rows, indent=2) if args.json else table, end="\n" if args.json else "")
    if out is not None:
        write_json(out / "checks.json", {"panels": rows})
        write_text(out / "checks.md", table)
        print(f"wrote {out}/checks.json, checks.md", file=sys.stderr if args.json else sys.stdout)
    return 0 if all(r["fits"] for r in rows) else 1


BENCH_SCRIPTS = ("forward", "gradient", "weingarten", "resolution", "element_hessian")
DEFAULT_BENCH = ("forward", "gradient", "weingarten", "resolution")


def _bench_quick(args, out: Path) -> dict:
    import jax

    from . import Material, rectangle_by_edge, solve_equilibrium

    from .machine import MembraneConfig

    edge = args.edge
    _check_option("--edge", edge, MembraneConfig, "edge")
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

    out = _out_folder(args.out or "out/bench", force=True)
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


def _serve(args) -> int:
    import importlib.util

    missing = [m for m in ("ghhops_server", "flask", "rhino3dm") if importlib.util.find_spec(m) is None]
    if missing:
        raise UsageError(f"serve needs the optional packages {missing}: pip install \"flexmold_jax[hops]\"")
    from .serve import serve

    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port must lie in [0, 65535], found {args.port}")
    serve(args.config, host=args.host, port=args.port, out=args.out)
    return 0


# -- parser -----------------------------------------------------------------------------------------

def _sub(sub, name, help, epilog, run):
    p = sub.add_parser(name, help=help, description=help, epilog=epilog,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.set_defaults(run=run)
    return p


def _run_options(p, again: str):
    """--force and --max-vertices of the commands that compute (simulate, design, facade)."""
    from .config import MAX_VERTICES
    p.add_argument("--force", action="store_true",
                   help=f"write into an --out folder that holds files already{again}")
    p.add_argument("--max-vertices", type=int, default=MAX_VERTICES, metavar="N",
                   help=f"refuse a membrane mesh estimated above N vertices (default {MAX_VERTICES:,}; 0: no limit)")


DESCRIPTION = """\
Design and simulate the flexible mold for freeform facade panels (Rist et al., ACM TOG 2024): a
silicone membrane sucked onto four support boards, whose deflated shape is the mold. `design`
finds the boards, the pressure p* and the panel's pose for one panel and verifies them on the
simulated machine; `simulate` runs the machine once; `panels --check` says, before any
simulation, whether the machine can make a panel.

Every value of a config (TOML, docs/cli.md) and of the options is checked before any work
starts: a mistake ends with one line `flexmold: error: ...` and exit code 2, and nothing is
written. A run that fails numerically ends with exit code 1 (FLEXMOLD_DEBUG=1 shows the
traceback)."""


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="flexmold", description=DESCRIPTION,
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
               "A scene TOML holds the machine: [[supports]] points = [[x, y, z], ...] (or [square]), pressure,\n"
               "gravity, [membrane], [material], [schedule], [contact]; docs/cli.md, \"Configs\", lists every key\n"
               "and its accepted range.",
               _simulate)
    sim.add_argument("config", nargs="?", metavar="CONFIG", help="machine scene TOML (default: the clamped example)")
    sim.add_argument("--out", help="output folder (default: out/example, or out/<CONFIG stem>)")
    sim.add_argument("--edge", type=float, help="mesh edge length, m (default 0.02; with CONFIG: overrides membrane.edge)")
    sim.add_argument("--pressure", type=float, help="suction pressure, Pa, below 0 (default -600; with CONFIG: "
                                                    "overrides the scene's)")
    _run_options(sim, "")

    des = _sub(sub, "design", "design the supports, p* and pose for one panel (paper Sec. 4-5)",
               "examples:\n  flexmold design experiments/configs/default.toml --out out/default\n"
               "  flexmold design experiments/configs/tp1.toml --out out/tp1 --resume\n\n"
               "Writes metrics.json, membrane.vtu/.ply, verification.vtu, target.vtu, curves.csv/.dxf,\n"
               "machine.json, figures, run.json (config + summary) and checkpoint.npz into OUT.",
               _design)
    des.add_argument("config", metavar="CONFIG", help="design config TOML (docs/cli.md, \"Configs\")")
    des.add_argument("--out", help="output folder (default: [out] dir of the config, else out/<CONFIG stem>)")
    des.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.npz")
    des.add_argument("--max-steps", type=int, help="override design.max_steps")
    des.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    des.add_argument("--quiet", action="store_true", help="no progress bars")
    _run_options(des, " (--resume continues the design checkpointed there)")

    fac = _sub(sub, "facade", "design every facade panel in parallel (dask.distributed)",
               "examples:\n  flexmold facade experiments/configs/facade.toml --out out/facade --workers 2\n"
               "  flexmold facade experiments/configs/facade.toml --scheduler tcp://10.0.0.5:8786\n"
               "  flexmold facade experiments/configs/facade.toml --panels P5 P8 --max-steps 4\n\n"
               "Each panel's outputs go to OUT/<panel>/; OUT/facade.json and OUT/facade.md hold the per-panel\n"
               "metrics, p*, times, the worker count and the wall time (compare --workers 1 and 2).",
               _facade)
    fac.add_argument("config", metavar="CONFIG", help="facade config TOML (docs/cli.md, \"Configs\")")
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
    _run_options(fac, " (--resume finishes the facade designed there)")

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

    srv = _sub(sub, "serve", "a Hops server for Grasshopper: check, design and simulate panels (flexmold_jax.serve)",
               "examples:\n  flexmold serve                                    # the recommended settings, port 5000\n"
               "  flexmold serve experiments/configs/default.toml   # that config's machine and design options\n\n"
               "In Grasshopper, point a Hops component at http://127.0.0.1:5000/check, /design or /simulate\n"
               "(docs/interop.md). Needs the optional extra: pip install \"flexmold_jax[hops]\".",
               _serve)
    srv.add_argument("config", nargs="?", metavar="CONFIG",
                     help="design config TOML whose [machine] and [design] tables every request uses")
    srv.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1, this machine only)")
    srv.add_argument("--port", type=int, default=5000, help="port (default 5000)")
    srv.add_argument("--out", help="also write each design's files into OUT/design-N")
    return parser


def main(argv=None) -> int:
    from .config import ConfigError
    from .solve.linear import blas_threads_from_env

    debug = os.environ.get("FLEXMOLD_DEBUG", "") not in ("", "0")
    try:
        blas_threads_from_env()
    except ValueError as err:
        print(f"flexmold: error: {err}", file=sys.stderr)
        return 2
    args = build_parser().parse_args(argv)
    try:
        if args.command in CACHED_COMMANDS and not args.no_compile_cache:
            enable_compilation_cache(keep_existing=True)
        return args.run(args)
    except (ConfigError, ValueError, OSError) as err:
        if debug:
            raise
        _end_progress_bars()
        print(f"flexmold: error: {_one_line(err)}", file=sys.stderr)
        return 2
    except RuntimeError as err:  # DeflationError, EquilibriumError: the run failed, not the input
        if debug:
            raise
        _end_progress_bars()
        print(f"flexmold: error: {type(err).__name__}: {_one_line(err)} (FLEXMOLD_DEBUG=1 shows the traceback)",
              file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        _end_progress_bars()
        print("flexmold: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
