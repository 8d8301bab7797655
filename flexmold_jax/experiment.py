"""Experiment configurations (TOML) and the run behind ``flexmold design`` (``flexmold facade``: :mod:`flexmold_jax.facade`).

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
panels), ``workers``, ``screen_limit``, the same ``[machine]``, ``[design]``,
``[out]`` tables, shared by every panel, and ``[seams]``
(:class:`~flexmold_jax.design.SeamOptions`: how neighbours are designed together).

Everything is read strictly (:func:`flexmold_jax.config.from_dict`): unknown
keys and bad values are :class:`~flexmold_jax.config.ConfigError` naming the key
path, e.g. ``tp1.toml.design.smoothing: smoothing and curve_smoothing must be >= 0``.
"""
from __future__ import annotations

import dataclasses
import os
import platform
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .config import ConfigError, from_dict, read_toml
from .design import DesignOptions, SeamOptions, design_mold
from .geometry import panels
from .geometry.io import load_panel
from .machine.scene import MachineScene
from .output import write_design, write_json
from .ranges import check_fields, number

__all__ = ["PanelConfig", "machine_from_dict", "OutConfig", "DesignConfig", "FacadeConfig", "load_design_config",
           "design_overrides", "load_facade_config", "config_kind", "design_options_from_dict", "run_design",
           "summarize_design", "config_record", "facade_panel_names"]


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
    machine: MachineScene = field(default_factory=MachineScene)
    design: DesignOptions = field(default_factory=DesignOptions)
    out: OutConfig = field(default_factory=OutConfig)
    source: str | None = None

    def scene(self) -> MachineScene:
        """The machine, without supports (the design makes them)."""
        return self.machine


@dataclass(frozen=True)
class FacadeConfig:
    """A facade: ``panels`` (library names, default P1..P9) designed with shared machine/design options.

    ``workers``: dask workers of the default LocalCluster (``--workers`` overrides).
    ``seams``: how neighbouring panels are designed together (:class:`~flexmold_jax.design.SeamOptions`).
    ``screen_limit``: the check before the designs flags a panel whose Weingarten fit (rms) is worse, m;
    on P1..P9 the verified MAE follows the fit (0.40 mm fit: 0.41 mm MAE; 0.28: 0.35; others 0.02-0.20: 0.06-0.22).
    """

    panels: tuple[str, ...] = field(default_factory=facade_panel_names)
    machine: MachineScene = field(default_factory=MachineScene)
    design: DesignOptions = field(default_factory=DesignOptions)
    out: OutConfig = field(default_factory=OutConfig)
    workers: int = number(1, "[1, 64]", integer=True)
    seams: SeamOptions = field(default_factory=SeamOptions)
    screen_limit: float = number(2.5e-4, "(0, 0.01)", "m")
    source: str | None = None

    def __post_init__(self):
        check_fields(self)
        check_panel_names(self.panels)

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


def machine_from_dict(data, where: str = "machine") -> MachineScene:
    """The machine of a design config's ``[machine]`` table: the :class:`~flexmold_jax.machine.MachineScene`
    fields but its supports and panel region, which the design makes (read strictly, as every table)."""
    made = sorted({"supports", "panel_half_size"} & set(data))
    if made:
        raise ConfigError(f"{where}: {made} cannot be given: the design makes the supports and places the panel")
    return from_dict(MachineScene, data, where)


def _common(data, where):
    machine = _table(data, "machine", where)
    design = _table(data, "design", where)
    out = _table(data, "out", where)
    return dict(machine=MachineScene() if machine is None else machine_from_dict(machine, f"{where}.machine"),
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
    data = read_toml(path)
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
    """Read a facade config: ``panels``, ``workers``, ``[machine]``, ``[design]``, ``[seams]``, ``[out]``."""
    path, data = _read(path, "facade")
    where = path.name
    allowed = {"panels", "workers", "screen_limit", "machine", "design", "out", "seams"}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; expected some of {sorted(allowed)}")
    top = from_dict(_FacadeTop, {k: data[k] for k in ("panels", "workers", "screen_limit") if k in data}, where)
    kw = {k: v for k, v in dataclasses.asdict(top).items() if v is not None}
    kw["seams"] = from_dict(SeamOptions, _table(data, "seams", where) or {}, f"{where}.seams")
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
    screen_limit: float | None = None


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
            value = from_dict(type(current), {**config_record(current), **value}, f"--design {key}")
        out[key] = tuple(value) if isinstance(value, list) else value
    return out


def config_record(config) -> dict:
    def conv(v):
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (list, tuple)):
            return [conv(x) for x in v]
        return v
    return conv(config)


def run_design(config: DesignConfig, out_dir, *, resume: bool = False, progress: bool = True,
               figures: bool | None = None, panel=None, design=None, annotate=None) -> dict:
    """Design ``config``'s panel and write everything to ``out_dir``; returns :func:`summarize_design` + files.

    ``resume``: continue from ``out_dir/checkpoint.npz``.
    ``panel``: the loaded panel, if the caller has it already (default: ``config.panel.load()``).
    ``design``: the design function, ``design(panel, scene, options, checkpoint=, resume=) -> DesignResult``
    (default :func:`~flexmold_jax.design.design_mold`; a facade's seam passes continue earlier designs).
    ``annotate``: ``annotate(DesignResult) -> dict`` of entries added to the summary (and run.json).
    """
    out = Path(out_dir)
    panel = config.panel.load() if panel is None else panel
    options = dataclasses.replace(config.design, progress=progress)  # the folder is made by its first file
    t0 = time.perf_counter()
    design = design_mold if design is None else design
    result = design(panel, config.scene(), options, checkpoint=out / "checkpoint.npz", resume=bool(resume))
    seconds = time.perf_counter() - t0
    written = write_design(result, out, figures=config.out.figures if figures is None else figures)
    files = {k: str(v) for k, v in written.items()}
    summary = summarize_design(result, config.panel.title, seconds)
    summary.update(annotate(result) if annotate is not None else {})
    summary["out"] = str(out)
    summary["files"] = files
    summary["host"] = dict(node=platform.node(), pid=os.getpid(), cpus=os.cpu_count())
    write_json(out / "run.json", dict(summary, config=config_record(config), resumed=bool(resume)))
    return summary
