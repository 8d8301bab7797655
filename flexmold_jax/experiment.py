"""Experiment configurations (TOML) and the runs behind ``flexmold design`` / ``flexmold facade``.

A *design* config names one target panel, the machine and the design options::

    [panel]                 # exactly one of name / file
    name = "TP1"            # a library panel (flexmold panels), or
    # file = "panel.obj"    # a mesh / .json / .npz / .3dm panel (relative to the config file)

    [machine]               # the MachineScene fields except supports (the design makes those)
    pressure = -1000.0      # first deflation pressure, Pa; p* is then optimised within design.p_bounds
    [machine.membrane]
    edge = 0.01
    coarse_edge = 0.03
    [machine.material]      # E, nu, h, rho;  also [machine.schedule], [machine.contact]

    [design]                # DesignOptions fields; left out: the recommended settings
    rounds = 5
    [design.weingarten]     # WeingartenOptions fields
    [design.search]         # MachineSearchOptions fields (the machine search between rounds)
    [design.ablation]       # Ablations fields (variants kept for ablations)

    [out]
    dir = "out/tp1"         # default output folder (--out overrides)
    figures = true

A *facade* config has ``panels = ["P1", ...]`` (default: the nine facade
panels), ``workers`` and the same ``[machine]``, ``[design]``, ``[out]``
tables, shared by every panel.

Everything is read strictly (:func:`flexmold_jax.config.from_dict`): unknown
keys and bad values are :class:`~flexmold_jax.config.ConfigError` naming the key
path, e.g. ``tp1.toml.design.smoothing: smoothing and curve_smoothing must be >= 0``.
"""
from __future__ import annotations

import dataclasses
import math
import os
import platform
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .config import ConfigError, from_dict, read_toml
from .design import DesignOptions, design_mold
from .geometry import panels
from .geometry.io import load_panel
from .machine.scene import ContactConfig, MachineScene, MaterialConfig, MembraneConfig, Schedule, square_supports
from .output import write_design, write_json

__all__ = ["PanelConfig", "MachineConfig", "OutConfig", "DesignConfig", "FacadeConfig", "load_design_config",
           "design_overrides", "load_facade_config", "config_kind", "design_options_from_dict", "run_design",
           "design_panel_task", "run_facade", "summarize_design", "facade_markdown", "facade_panel_names"]


def facade_panel_names() -> tuple[str, ...]:
    """The nine facade panels P1..P9 of the library."""
    return tuple(n for n in panels.names() if n.startswith("P"))


# -- config dataclasses ------------------------------------------------------------------------------

@dataclass(frozen=True)
class PanelConfig:
    """The target panel: a library panel ``name`` or a panel ``file``, exactly one.

    Attributes:
        name: a library panel ("TP1".."TP4", "P1".."P9").
        file: a mesh (.obj/.ply/.stl/.vtu/...), control-point (.json/.npz) or .3dm file;
            relative paths are taken relative to the config file.
        label: name used in outputs (default: the library name or the file's stem).
    """

    name: str | None = None
    file: str | None = None
    label: str | None = None

    def __post_init__(self):
        if (self.name is None) == (self.file is None):
            raise ValueError("give exactly one of panel.name (a library panel) or panel.file (a panel file)")
        if self.name is not None and self.name not in panels.names():
            raise ValueError(f"unknown panel {self.name!r}, expected one of {panels.names()}")

    @property
    def title(self) -> str:
        return self.label or self.name or Path(self.file).stem

    def load(self):
        """The :class:`~flexmold_jax.geometry.panels.Panel` (ValueError/OSError on an unreadable file)."""
        if self.name is not None:
            return panels.get(self.name)
        path = Path(self.file)
        if not path.is_file():
            raise FileNotFoundError(f"panel file not found: {path}")
        try:
            return load_panel(path, name=self.title)
        except ImportError as err:  # e.g. .3dm without rhino3dm
            raise ValueError(f"{path}: {err}") from None


@dataclass(frozen=True)
class MachineConfig:
    """The machine of a design: :class:`~flexmold_jax.machine.MachineScene` without supports.

    Same fields and defaults as MachineScene (``panel_half_size`` is set by the
    design from the posed panel). ``pressure`` is the first deflation's pressure;
    the design then optimises p* within ``design.p_bounds``.
    """

    membrane: MembraneConfig = field(default_factory=MembraneConfig)
    material: MaterialConfig = field(default_factory=MaterialConfig)
    schedule: Schedule = field(default_factory=Schedule)
    contact: ContactConfig = field(default_factory=ContactConfig)
    pressure: float = -1000.0
    gravity: float = 9.81
    panel_weight: float = 0.0
    box_depth: float = 0.3
    max_support_height: float = 0.15
    bending: bool = True
    tol: float = 1e-9

    def __post_init__(self):
        if not (math.isfinite(self.pressure) and self.pressure < 0):
            raise ValueError(f"pressure must be a finite suction pressure (< 0), Pa, found {self.pressure}")
        for name in ("gravity", "panel_weight"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, found {v}")
        if not (self.box_depth > 0 and math.isfinite(self.max_support_height)
                and self.max_support_height > -self.box_depth):
            raise ValueError(f"need box_depth > 0 and max_support_height > -box_depth, found "
                             f"{self.box_depth}, {self.max_support_height}")
        if not self.tol > 0:
            raise ValueError(f"tol must be positive, found {self.tol}")
        self.scene()  # anything else MachineScene checks

    def placeholder_supports(self):
        """Four square supports that fit this machine (the design replaces them)."""
        m = self.membrane
        half = min(0.13, 0.25 * min(m.width, m.depth))
        height = min(0.05, self.max_support_height)
        return square_supports(half=half, height=height, corner_gap=min(0.015, half / 4))

    def scene(self, supports=None) -> MachineScene:
        """The :class:`MachineScene` with ``supports`` (default: :meth:`placeholder_supports`)."""
        kw = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        return MachineScene(supports=tuple(supports) if supports is not None else self.placeholder_supports(), **kw)


@dataclass(frozen=True)
class OutConfig:
    """Output options: ``dir`` (default output folder; ``--out`` overrides), ``figures`` (PNG figures)."""

    dir: str | None = None
    figures: bool = True


@dataclass(frozen=True)
class DesignConfig:
    """One panel's design: ``panel``, ``machine``, ``design`` (a :class:`DesignOptions`), ``out``.

    ``source`` is the config file it was read from (None when built in code).
    """

    panel: PanelConfig
    machine: MachineConfig = field(default_factory=MachineConfig)
    design: DesignOptions = field(default_factory=DesignOptions)
    out: OutConfig = field(default_factory=OutConfig)
    source: str | None = None

    def scene(self) -> MachineScene:
        return self.machine.scene()


@dataclass(frozen=True)
class FacadeConfig:
    """A facade: ``panels`` (library names, default P1..P9) designed with shared machine/design options.

    ``workers``: dask workers of the default LocalCluster (``--workers`` overrides).
    """

    panels: tuple[str, ...] = field(default_factory=facade_panel_names)
    machine: MachineConfig = field(default_factory=MachineConfig)
    design: DesignOptions = field(default_factory=DesignOptions)
    out: OutConfig = field(default_factory=OutConfig)
    workers: int = 1
    source: str | None = None

    def __post_init__(self):
        check_panel_names(self.panels)
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1:
            raise ValueError(f"workers must be an integer >= 1, found {self.workers!r}")

    def panel_config(self, name: str) -> DesignConfig:
        return DesignConfig(PanelConfig(name=name), self.machine, self.design, self.out, self.source)


def check_panel_names(names):
    known = panels.names()
    if not names:
        raise ValueError("panels must name at least one panel")
    bad = [n for n in names if n not in known]
    if bad:
        raise ValueError(f"unknown panel(s) {bad}, expected some of {known}")
    if len(set(names)) != len(names):
        raise ValueError(f"panels repeat a name: {list(names)}")


# -- reading ---------------------------------------------------------------------------------------

def design_options_from_dict(data, where: str = "design") -> DesignOptions:
    """A :class:`~flexmold_jax.design.DesignOptions` from a table, strictly (unknown keys and bad
    values are :class:`ConfigError` naming the key path)."""
    return from_dict(DesignOptions, data, where)


def _table(data, key, where, required=False):
    if key not in data:
        if required:
            raise ConfigError(f"{where}: missing [{key}] table")
        return None
    value = data[key]
    if not isinstance(value, dict):
        raise ConfigError(f"{where}.{key}: expected a table, found {value!r}")
    return value


def _common(data, where):
    machine = _table(data, "machine", where)
    design = _table(data, "design", where)
    out = _table(data, "out", where)
    return dict(machine=MachineConfig() if machine is None else from_dict(MachineConfig, machine, f"{where}.machine"),
                design=DesignOptions() if design is None else design_options_from_dict(design, f"{where}.design"),
                out=OutConfig() if out is None else from_dict(OutConfig, out, f"{where}.out"))


def config_kind(data: dict) -> str:
    """"design" ([panel]), "facade" (panels = [...] or workers) or "scene" ([[supports]] / [square])."""
    if "panel" in data:
        return "design"
    if "panels" in data or "workers" in data:
        return "facade"
    if "supports" in data or "square" in data:
        return "scene"
    return "unknown"


def _read(path, expect):
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"config is a folder, not a TOML file: {path}")
    try:
        data = read_toml(path)
    except (PermissionError, IsADirectoryError, UnicodeDecodeError) as err:
        raise ConfigError(f"cannot read config {path}: {err}") from None
    kind = config_kind(data)
    if kind != expect and kind != "unknown":
        hint = {"design": "flexmold design", "facade": "flexmold facade", "scene": "flexmold simulate"}[kind]
        raise ConfigError(f"{path.name} is a {kind} config, not a {expect} config (run it with `{hint}`)")
    return path, data


def load_design_config(path) -> DesignConfig:
    """Read a design config (see the module docstring); errors are :class:`ConfigError` naming the key."""
    path, data = _read(path, "design")
    where = path.name
    allowed = {"panel", "machine", "design", "out"}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; expected some of {sorted(allowed)}")
    panel = from_dict(PanelConfig, _table(data, "panel", where, required=True), f"{where}.panel")
    if panel.file is not None and not Path(panel.file).is_absolute():
        panel = dataclasses.replace(panel, file=str(path.parent / panel.file))
    if panel.file is not None and not Path(panel.file).is_file():
        raise ConfigError(f"{where}.panel.file: no such file: {panel.file}")
    return DesignConfig(panel=panel, source=str(path), **_common(data, where))


def load_facade_config(path) -> FacadeConfig:
    """Read a facade config: ``panels``, ``workers``, ``[machine]``, ``[design]``, ``[out]``."""
    path, data = _read(path, "facade")
    where = path.name
    allowed = {"panels", "workers", "machine", "design", "out"}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; expected some of {sorted(allowed)}")
    top = from_dict(_FacadeTop, {k: data[k] for k in ("panels", "workers") if k in data}, where)
    kw = {k: v for k, v in dataclasses.asdict(top).items() if v is not None}
    if "panels" in kw:
        kw["panels"] = tuple(kw["panels"])
    try:
        return FacadeConfig(source=str(path), **kw, **_common(data, where))
    except ValueError as err:
        raise ConfigError(f"{where}: {err}") from None


@dataclass(frozen=True)
class _FacadeTop:
    panels: tuple[str, ...] | None = None
    workers: int | None = None


# -- running ---------------------------------------------------------------------------------------

def _short(m: dict | None) -> dict | None:
    if not m:
        return None
    keys = ("mae_mm", "max_mm", "rms_mm", "mape_pct", "rmax_pct", "boundary_mae_mm")
    out = {k: m.get(k) for k in keys}
    for a in ("x", "y", "z"):
        if isinstance(m.get(a), dict):
            out[a] = {k: m[a].get(k) for k in ("mae_mm", "max_mm")}
    return out


def summarize_design(design, label: str, seconds: float | None = None) -> dict:
    """A small JSON-able summary of a :class:`~flexmold_jax.design.DesignResult`."""
    metrics = dict(design.metrics)
    return dict(panel=label, p_star_pa=float(design.p_star), h0_m=float(design.h0), h0_eq7_m=float(design.h0_eq7),
                h0_search=list(design.h0_search),
                steps=max(len(design.history) - 1, 0), rounds=len(design.rounds), chosen_round=int(design.chosen_round),
                final_D=float(design.history[-1]["D"]) if design.history else None,
                pose=dict(R=np.asarray(design.R).tolist(), t=np.asarray(design.t).tolist()),
                metrics={k: _short(v) for k, v in metrics.items()},
                timings_s={k: float(v) for k, v in design.timings.items()},
                seconds=seconds)


def design_overrides(items, design) -> dict:
    """``["key=value", ...]`` -> {field: value} for the DesignOptions ``design`` (values parsed as TOML;
    an inline table such as ``search={steps=4}`` changes those fields of a nested options table)."""
    names = {f.name for f in dataclasses.fields(design)}
    out = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or key not in names:
            raise ValueError(f"--design {item!r}: expected KEY=VALUE with KEY one of {sorted(names)}")
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text  # a bare word: a string
        current = getattr(design, key)
        if isinstance(value, dict) and dataclasses.is_dataclass(current):
            value = from_dict(type(current), {**_config_record(current), **value}, f"--design {key}")
        out[key] = tuple(value) if isinstance(value, list) else value
    return out


def _config_record(config) -> dict:
    def conv(v):
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (list, tuple)):
            return [conv(x) for x in v]
        return v
    return conv(config)


def run_design(config: DesignConfig, out_dir, *, resume: bool = False, progress: bool = True,
               figures: bool | None = None, panel=None) -> dict:
    """Design ``config``'s panel and write everything to ``out_dir``; returns :func:`summarize_design` + files.

    ``resume``: continue from ``out_dir/checkpoint.npz``.
    ``panel``: the loaded panel, if the caller has it already (default: ``config.panel.load()``).
    """
    out = Path(out_dir)
    panel = config.panel.load() if panel is None else panel
    options = dataclasses.replace(config.design, progress=progress)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    design = design_mold(panel, config.scene(), options, checkpoint=out / "checkpoint.npz", resume=bool(resume))
    seconds = time.perf_counter() - t0
    written = write_design(design, out, figures=config.out.figures if figures is None else figures)
    files = {k: str(v) for k, v in written.items()}
    summary = summarize_design(design, config.panel.title, seconds)
    summary["out"] = str(out)
    summary["files"] = files
    summary["host"] = dict(node=platform.node(), pid=os.getpid(), cpus=os.cpu_count())
    write_json(out / "run.json", dict(summary, config=_config_record(config), resumed=bool(resume)))
    return summary


def design_panel_task(config: DesignConfig, out_dir: str, figures: bool = True) -> dict:
    """One facade task (runs on a dask worker): design a panel, write OUT/<panel>/, return its summary.

    Failures come back as ``{"panel": ..., "error": "..."}`` so one panel does not stop the facade.
    """
    t0 = time.perf_counter()
    try:
        return run_design(config, out_dir, progress=False, figures=figures)
    except Exception as err:  # reported per panel in facade.json / facade.md
        return dict(panel=config.panel.title, error=f"{type(err).__name__}: {err}", seconds=time.perf_counter() - t0,
                    out=str(out_dir), host=dict(node=platform.node(), pid=os.getpid()))


def run_facade(config: FacadeConfig, out_dir, *, workers: int | None = None, scheduler: str | None = None,
               task=design_panel_task, processes: bool = True, figures: bool | None = None,
               progress: bool = True, skip_existing: bool = False) -> dict:
    """Design every facade panel in parallel with dask.distributed; write OUT/facade.json and OUT/facade.md.

    Args:
        workers: LocalCluster workers (default ``config.workers``), one thread each.
        scheduler: address of a running scheduler (``Client(address)``) instead of a LocalCluster.
        task: the per-panel function ``task(DesignConfig, out_dir, figures) -> dict``.
        processes: LocalCluster workers as processes (True) or threads in this process.
        skip_existing: reuse OUT/<panel>/run.json of panels already designed.
    """
    import json

    from dask.distributed import Client, LocalCluster, as_completed
    from tqdm.auto import tqdm

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n_workers = int(workers or config.workers)
    if n_workers < 1:
        raise ValueError(f"--workers must be >= 1, found {n_workers}")
    figs = config.out.figures if figures is None else figures
    results, todo = {}, []
    for name in config.panels:
        done = out / name / "run.json"
        if skip_existing and done.is_file():
            rec = json.loads(done.read_text())
            rec.pop("config", None)
            results[name] = dict(rec, reused=True)
        else:
            todo.append(name)
    t0 = time.perf_counter()
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=processes,
                               dashboard_address=None)
        client = Client(cluster)
    try:
        t_ready = time.perf_counter()
        n_live = len(client.scheduler_info().get("workers", {}))
        futures = {client.submit(task, config.panel_config(name), str(out / name), figs, key=f"design-{name}",
                                 pure=False): name for name in todo}
        bar = tqdm(total=len(futures), desc="facade", unit="panel", disable=not progress)
        for fut in as_completed(futures):
            name = futures[fut]
            try:
                results[name] = fut.result()
            except Exception as err:  # a worker died or the task raised
                results[name] = dict(panel=name, error=f"{type(err).__name__}: {err}")
            bar.update(1)
            bar.set_postfix_str(f"{name}: {_status(results[name])}")
        bar.close()
        wall = time.perf_counter() - t_ready
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    rows = [results[n] for n in config.panels]
    task_seconds = sum(float(r.get("seconds") or 0.0) for r in rows if not r.get("reused"))
    record = dict(panels=rows, workers=n_workers if not scheduler else n_live, scheduler=scheduler or "LocalCluster",
                  processes=processes if not scheduler else None, wall_s=wall,
                  startup_s=t_ready - t0, sum_task_s=task_seconds,
                  parallel_efficiency=(task_seconds / (wall * max(n_live if scheduler else n_workers, 1)))
                  if wall > 0 and todo else None,
                  n_failed=sum(1 for r in rows if r.get("error")), config=_config_record(config),
                  host=dict(node=platform.node(), cpus=os.cpu_count()))
    write_json(out / "facade.json", record)
    (out / "facade.md").write_text(facade_markdown(record))
    return record


def _status(r: dict) -> str:
    if r.get("error"):
        return "failed"
    m = (r.get("metrics") or {}).get("verification") or (r.get("metrics") or {}).get("optimized") or {}
    return f"MAE {m.get('mae_mm', float('nan')):.3f} mm"


def _fmt(v, spec=".3f"):
    return "-" if v is None else format(v, spec)


def facade_markdown(record: dict) -> str:
    """Markdown table of a facade run: MAE/MAX optimised vs verification, p*, time per panel."""
    lines = [f"# Facade: {len(record['panels'])} panels",
             "",
             f"workers: {record['workers']} ({record['scheduler']}), wall {record['wall_s']:.1f} s "
             f"(+ {record.get('startup_s', 0.0):.1f} s cluster start), sum of panel times {record['sum_task_s']:.1f} s"
             + (f", parallel efficiency {record['parallel_efficiency']:.2f} (sum / (wall x workers); the speed-up is "
                f"wall(1 worker) / wall(N): experiments/facade_speedup.py)" if record.get("parallel_efficiency") else ""),
             "",
             "| panel | MAE start [mm] | MAX start [mm] | MAE opt [mm] | MAX opt [mm] | MAE verif [mm] | MAX verif [mm] "
             "| p* [Pa] | h0 [mm] | rounds | steps | time [s] |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in record["panels"]:
        if r.get("error"):
            lines.append(f"| {r['panel']} | failed: {r['error'][:120].replace('|', '/')} | | | | | | | | | | "
                         f"{_fmt(r.get('seconds'), '.1f')} |")
            continue
        m = r.get("metrics") or {}
        i, o, v = m.get("initial") or {}, m.get("optimized") or {}, m.get("verification") or {}
        h0 = r.get("h0_m")
        lines.append(f"| {r['panel']} | {_fmt(i.get('mae_mm'))} | {_fmt(i.get('max_mm'))} | {_fmt(o.get('mae_mm'))} | "
                     f"{_fmt(o.get('max_mm'))} | {_fmt(v.get('mae_mm'))} | {_fmt(v.get('max_mm'))} | "
                     f"{_fmt(r.get('p_star_pa'), '.1f')} | {_fmt(None if h0 is None else 1e3 * h0, '.1f')} | "
                     f"{r.get('rounds', '-')} | {r.get('steps', '-')} | "
                     f"{_fmt(r.get('seconds'), '.1f')}{' (reused)' if r.get('reused') else ''} |")
    return "\n".join(lines) + "\n"
