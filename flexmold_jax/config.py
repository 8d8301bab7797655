"""Typed configuration: TOML files (``tomllib``) read into frozen dataclasses, and machine scenes from TOML.

:func:`from_dict` walks a dataclass's type hints: nested dataclasses are tables,
``tuple[...]``/``list[...]`` are arrays, ``Literal[...]`` restricts strings.
Unknown keys and values of the wrong type are rejected with a message that
names the key path; each number's accepted range is declared on its field
(:mod:`flexmold_jax.ranges`) and checked with the dataclass's other checks in its
``__post_init__``, reported with the same path. :func:`check_mesh_size` refuses a
membrane too fine or too large to mesh before it is meshed.
"""
from __future__ import annotations

import dataclasses
import tomllib
import types
import typing
from pathlib import Path

from .machine.scene import MachineScene, MembraneConfig, SquareBoards
from .ranges import FieldError

__all__ = ["ConfigError", "MAX_VERTICES", "from_dict", "load_toml", "read_toml", "load_scene", "check_mesh_size"]

MAX_VERTICES = 100_000
"""The largest membrane mesh, in estimated vertices, that :func:`check_mesh_size` lets through unless told
otherwise (the default mesh has 5,607); ``flexmold --max-vertices N`` raises it."""


class ConfigError(ValueError):
    """A configuration that cannot be used; the message names the offending key."""


def read_toml(path) -> dict:
    """The table of a TOML file; a missing, unreadable or malformed file is a :class:`ConfigError`."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"config is a folder, not a TOML file: {path}")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except PermissionError:
        raise ConfigError(f"cannot read config {path}: permission denied") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a TOML file (it is not UTF-8 text)") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: invalid TOML: {err}") from None


def load_toml(cls, path):
    """Read a TOML file into dataclass ``cls`` (see :func:`from_dict`)."""
    return from_dict(cls, read_toml(path), where=Path(path).name)


def from_dict(cls, data, where: str = "config"):
    """Build dataclass ``cls`` from a plain dict, strictly."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a table, found {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; expected some of {sorted(fields)}")
    kwargs = {name: _convert(hints[name], value, f"{where}.{name}") for name, value in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except FieldError as err:
        raise ConfigError(f"{where}.{err.name}: {err.problem}") from None
    except (ValueError, TypeError) as err:
        raise ConfigError(f"{where}: {err}") from None


def _convert(tp, value, where):
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, where)
            except ConfigError as err:
                errors.append(str(err))
        if len(errors) == 1:
            raise ConfigError(errors[0])
        raise ConfigError(f"{where}: {value!r} matches none of: " + "; ".join(e.split(": ", 1)[-1] for e in errors))
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, where)
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{where}: expected one of {list(args)}, found {value!r}")
        return value
    if origin in (tuple, list):
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected an array, found {value!r}")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(f"{where}: expected {len(args)} entries, found {len(value)}")
            items = [_convert(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value))]
        else:
            item = args[0] if args else typing.Any
            items = [_convert(item, v, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, found {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, found {value!r}")
        return value
    if tp in (str, bool):
        if not isinstance(value, tp):
            raise ConfigError(f"{where}: expected a {tp.__name__}, found {value!r}")
        return value
    if tp is typing.Any:
        return value
    raise ConfigError(f"{where}: unsupported config type {tp}")


def load_scene(path) -> MachineScene:
    """Read a :class:`~flexmold_jax.machine.MachineScene` from TOML (unknown keys and bad values are errors).

    Supports are given as ``[[supports]]`` tables with ``points = [[x, y, z], ...]``
    and optional ``radius``; or leave ``supports`` out and give ``[square]`` with
    the keywords of :func:`~flexmold_jax.machine.square_supports`.
    """
    path = Path(path)
    data = read_toml(path)
    square = data.pop("square", None)
    if square is not None:
        if "supports" in data:
            raise ConfigError(f"{path.name}: give either [square] or [[supports]], not both")
        data["supports"] = [dict(points=[list(p) for p in s.points], radius=s.radius)
                            for s in from_dict(SquareBoards, square, f"{path.name}.square").supports()]
    if not data.get("supports"):
        raise ConfigError(f"{path.name}: a machine scene needs its supports: [[supports]] tables with "
                          f"points = [[x, y, z], ...], or a [square] table (docs/cli.md, \"Configs\")")
    return from_dict(MachineScene, data, where=path.name)


def check_mesh_size(membrane: MembraneConfig, where: str, max_vertices: int | None = MAX_VERTICES):
    """Refuse, before meshing, a membrane whose mesh would have more than ``max_vertices`` vertices
    (:meth:`~flexmold_jax.machine.MembraneConfig.vertex_estimate`; None: no limit). ``where`` names
    the config table in the message."""
    n = membrane.vertex_estimate()
    if max_vertices is not None and n > max_vertices:
        m = membrane
        rows = f", strip rows {m.band_edge:g} m apart" if m.band_edge else ""
        raise ConfigError(f"{where}: the membrane would have about {n:,} vertices ({m.width:g} x {m.depth:g} m at "
                          f"edge {m.edge:g} m{rows}), more than the limit of {max_vertices:,}: use a coarser mesh, or "
                          f"raise the limit with --max-vertices")
