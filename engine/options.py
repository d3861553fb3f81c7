"""The options contract of every stage: defaults, choices and errors written once.

Every stage has one options dataclass (``SfMOptions``, ``BundleOptions``, ``DenseOptions``,
``MeshOptions``, ``TextureOptions``, ``OrthoOptions``, ``OrientOptions``, ``SurfaceOptions`` …)
whose fields hold the one table of its defaults, with the choices as :class:`enum.StrEnum`.
Its ``validate()`` checks every field and raises
``InputError("<owner>", None, "<field>", "<problem>")`` naming the field.  Front ends (the
``pglab`` argparse, the add-on's properties, the sample pipeline) take their defaults from
:func:`option_default` and their choices from :func:`choices`, never from copies.

This module is core (it imports only :mod:`engine.errors`): light enough for a parser.
"""
from __future__ import annotations

import dataclasses
import math
import numbers

from .errors import InputError

__all__ = ["option_default", "param_default", "choices", "options_error", "check", "enum_option", "is_real", "is_int",
           "check_positive", "check_int", "check_real", "range_text"]


def option_default(cls, name: str):
    """The default of field ``name`` of the dataclass ``cls`` (also for ``default_factory`` fields).

    Raises
    ------
    KeyError
        ``cls`` has no field ``name``, or the field has no default.
    """
    for f in dataclasses.fields(cls):
        if f.name == name:
            if f.default is not dataclasses.MISSING:
                return f.default
            if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
                return f.default_factory()  # type: ignore[misc]
            raise KeyError(f"{cls.__name__}.{name} has no default")
    raise KeyError(f"{cls.__name__} has no field {name!r}")


def choices(enum_cls) -> list[str]:
    """The values of a :class:`enum.StrEnum`, in definition order (argparse ``choices``, UI items)."""
    return [str(m.value) for m in enum_cls]


def options_error(owner: str, field: str, problem: str) -> InputError:
    """The error of a bad option: ``InputError("<owner>", None, field, problem)``.

    ``owner`` names the options object, e.g. ``"options"``, ``"dense options"``.
    """
    return InputError(f"<{owner}>", None, field, problem)


def check(cond, owner: str, field: str, problem: str) -> None:
    """Raise :func:`options_error` ``(owner, field, problem)`` unless ``cond``."""
    if not cond:
        raise options_error(owner, field, problem)


def enum_option(enum_cls, value, owner: str, field: str):
    """``enum_cls(value)`` (a member or its string), else the :func:`options_error` of ``field``
    listing the choices."""
    try:
        return enum_cls(value)
    except ValueError:
        raise options_error(owner, field, f"unknown value {value!r} (expected one of "
                                          f"{', '.join(choices(enum_cls))})") from None


def is_real(x) -> bool:
    """A real number that is not a bool (numpy scalars included)."""
    return isinstance(x, numbers.Real) and not isinstance(x, bool)


def is_int(x) -> bool:
    """An integer that is not a bool (numpy integers included)."""
    return isinstance(x, numbers.Integral) and not isinstance(x, bool)


def check_positive(value, owner: str, field: str, prefix: str = "") -> None:
    """A finite real number > 0, else the :func:`options_error` of ``field``."""
    check(is_real(value) and math.isfinite(value) and value > 0, owner, field,
          f"{prefix}expected a finite number > 0, got {value!r}")


def range_text(lo, hi, lo_open: bool = False, hi_open: bool = False) -> str:
    """``"≥ lo and < hi"`` (None: that end unbounded): the bounds of a value in messages."""
    parts = ([] if lo is None else [f"{'>' if lo_open else '≥'} {lo:g}"]) + \
        ([] if hi is None else [f"{'<' if hi_open else '≤'} {hi:g}"])
    return " and ".join(parts)


def check_int(obj, owner: str, name: str, lo: int, hi: int | None = None, none: bool = False) -> None:
    """The field ``name`` of ``obj`` is an integer in ``[lo, hi]`` (or None when ``none``), else
    the :func:`options_error` of ``name``."""
    v = getattr(obj, name)
    ok = (none and v is None) or (is_int(v) and v >= lo and (hi is None or v <= hi))
    check(ok, owner, name, f"{v!r}: must be an integer {range_text(lo, hi, False, False)}"
                           f"{' (or None)' if none else ''}")


def check_real(obj, owner: str, name: str, lo=None, hi=None, lo_open: bool = False, hi_open: bool = False,
               none: bool = False) -> None:
    """The field ``name`` of ``obj`` is a finite real number within the bounds (open or closed;
    None = unbounded), or None when ``none``; else the :func:`options_error` of ``name``."""
    v = getattr(obj, name)
    ok = (none and v is None) or (is_real(v) and math.isfinite(v)
                                  and (lo is None or (v > lo if lo_open else v >= lo))
                                  and (hi is None or (v < hi if hi_open else v <= hi)))
    rng = range_text(lo, hi, lo_open, hi_open)
    check(ok, owner, name, f"{v!r}: must be a finite number{' ' + rng if rng else ''}{' (or None)' if none else ''}")


def param_default(func, name: str):
    """The default of keyword parameter ``name`` of ``func`` (front ends of a stage function
    without an options dataclass take their defaults from here).

    Raises
    ------
    KeyError
        ``func`` has no parameter ``name``, or it has no default.
    """
    import inspect

    p = inspect.signature(func).parameters.get(name)
    if p is None:
        raise KeyError(f"{func.__qualname__} has no parameter {name!r}")
    if p.default is inspect.Parameter.empty:
        raise KeyError(f"{func.__qualname__}({name}) has no default")
    return p.default
