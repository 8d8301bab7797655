"""The accepted range of every numeric option, declared on its dataclass field and checked on construction.

A config dataclass declares each number with :func:`number`, giving the interval in the usual
notation (``(`` ``)`` open, ``[`` ``]`` closed) and the unit::

    width: float = number(0.66, "(0, 5]", "m")

:func:`check_fields`, called first in the class's ``__post_init__``, refuses a value of the wrong
type, NaN, an infinity or a value outside its interval with a :class:`FieldError` that names the
field and the interval (``width must be a number in (0, 5] m, found inf``);
:func:`flexmold_jax.config.from_dict` puts the file and table in front
(``scene.toml.membrane.width: ...``). Arrays (tuples of numbers, nested) are checked entry by
entry. ``None`` passes where the field is optional, and so do the words a field also accepts
(``h0 = "search"``); what several fields must satisfy together stays in the class's own checks.
Traced JAX values are not checked (they have no value yet).
"""
from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass

import jax
import numpy as np

__all__ = ["Interval", "FieldError", "number", "check_fields", "check_value", "field_ranges"]


class FieldError(ValueError):
    """A value outside its field's range: ``name`` (the field, ``[i]`` for an array entry) and ``problem``."""

    def __init__(self, name: str, problem: str):
        self.name, self.problem = name, problem
        super().__init__(f"{name} {problem}")


@dataclass(frozen=True)
class Interval:
    """An interval of accepted values (finite ones only, whatever the bounds), with its unit.

    Attributes:
        lo, hi: the bounds (``-inf`` / ``inf`` for none).
        lo_closed, hi_closed: whether the bounds themselves are accepted.
        unit: the unit shown in messages ("m", "Pa", ...; "" for none).
        integer: whole numbers only.
        optional: ``None`` is accepted (the option is off).
        words: strings the field accepts besides numbers (checked by the class).
    """

    lo: float
    hi: float
    lo_closed: bool
    hi_closed: bool
    unit: str = ""
    integer: bool = False
    optional: bool = False
    words: tuple[str, ...] = ()

    @classmethod
    def parse(cls, text: str, unit: str = "", **kw) -> "Interval":
        """``"(0, 5]"`` -> Interval(0, 5, False, True); ``inf`` and ``-inf`` stand for no bound."""
        text = text.strip()
        if text[0] not in "([" or text[-1] not in ")]" or text.count(",") != 1:
            raise ValueError(f"not an interval: {text!r}")
        lo, hi = (float(s) for s in text[1:-1].split(","))
        return cls(lo, hi, text[0] == "[", text[-1] == "]", unit, **kw)

    def __contains__(self, v) -> bool:
        return ((self.lo < v or (self.lo_closed and v == self.lo))
                and (v < self.hi or (self.hi_closed and v == self.hi)))

    def __str__(self) -> str:
        fmt = lambda b: "inf" if b == math.inf else "-inf" if b == -math.inf else f"{b:g}"
        text = f"{'[' if self.lo_closed else '('}{fmt(self.lo)}, {fmt(self.hi)}{']' if self.hi_closed else ')'}"
        return f"{text} {self.unit}" if self.unit else text

    def describe(self) -> str:
        """What the field accepts, in words: ``a number in (0, 5] m``, ``a whole number in [1, 100]``."""
        kind = "a whole number" if self.integer else "a number"
        extra = [repr(w) for w in self.words] + (["none"] if self.optional else [])
        return f"{kind} in {self}" + (f" (or {', '.join(extra)})" if extra else "")


def number(default, interval: str, unit: str = "", *, integer: bool = False, optional: bool | None = None,
           words: tuple[str, ...] = (), **kw):
    """A dataclass field with an accepted :class:`Interval` (``optional``: default None accepts None)."""
    rng = Interval.parse(interval, unit, integer=integer, optional=default is None if optional is None else optional,
                         words=tuple(words))
    return dataclasses.field(default=default, metadata={"range": rng}, **kw)


def _refuse(name, value, rng: Interval):
    shown = value if not isinstance(value, (np.ndarray, np.generic)) else np.asarray(value).tolist()
    raise FieldError(name, f"must be {rng.describe()}, found {shown!r}")


def _all_inside(value, rng: Interval) -> bool:
    """Whether ``value``, a regular array of plain numbers (no booleans, no strings), lies in ``rng``."""
    try:
        arr = np.asarray(value)
    except ValueError:  # ragged
        return False
    if arr.dtype.kind not in ("f", "i", "u") or (rng.integer and arr.dtype.kind == "f"):
        return False
    lo_ok = arr >= rng.lo if rng.lo_closed else arr > rng.lo
    hi_ok = arr <= rng.hi if rng.hi_closed else arr < rng.hi
    return bool(np.all(np.isfinite(arr) & lo_ok & hi_ok))


def check_value(name: str, value, rng: Interval):
    """Refuse ``value`` with a :class:`FieldError` naming ``name`` unless it lies in ``rng`` (arrays: every entry)."""
    if value is None:
        if not rng.optional:
            _refuse(name, value, rng)
        return
    if isinstance(value, str):
        if value not in rng.words:
            _refuse(name, value, rng)
        return
    if isinstance(value, jax.core.Tracer):
        return
    if isinstance(value, (tuple, list)) or (isinstance(value, np.ndarray) and value.ndim > 0):
        if not _all_inside(value, rng):  # the common case at array speed; else find and name the entry
            for i, v in enumerate(value):
                check_value(f"{name}[{i}]", v, rng)
        return
    if hasattr(value, "shape") and getattr(value, "shape", None) == () and not isinstance(value, numbers.Number):
        value = np.asarray(value).item()  # a concrete 0-d array
    kind = numbers.Integral if rng.integer else numbers.Real
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, kind) or not math.isfinite(value) \
            or value not in rng:
        _refuse(name, value, rng)


def check_fields(obj) -> None:
    """Check every field of dataclass ``obj`` declared with :func:`number` (see the module docstring)."""
    for f in dataclasses.fields(obj):
        rng = f.metadata.get("range")
        if rng is not None:
            check_value(f.name, getattr(obj, f.name), rng)


def field_ranges(cls) -> dict:
    """{field name: :class:`Interval`} of the numeric fields of dataclass ``cls``."""
    return {f.name: f.metadata["range"] for f in dataclasses.fields(cls) if "range" in f.metadata}
