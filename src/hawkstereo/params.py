"""Typed parameter objects: frozen dataclasses checked once, and click options made from their fields.

A parameter object declares its modes as ``Literal[...]`` types and its numeric limits as a table of
``(field, test, what it must be)``; `check` (called from ``__post_init__``) refuses a bad value with one
line that names the field, the value and what is allowed. `click_options` turns the fields into
command-line options, so a CLI never re-types a default.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from collections.abc import Callable, Iterable
from typing import Literal, Union, get_args, get_origin

from hawkstereo.errors import HawkStereoError

Range = tuple[str, Callable[[object], bool], str]


def positive(value) -> bool:
    """A finite number above zero."""
    return value > 0 and math.isfinite(value)


def _union_args(hint) -> tuple:
    if get_origin(hint) in (Union, types.UnionType):
        return get_args(hint)
    return (hint,)


def literal_choices(hint) -> tuple | None:
    """The values of a ``Literal[...]`` (or ``Literal[...] | None``) type; None for any other type."""
    for arg in _union_args(hint):
        if get_origin(arg) is Literal:
            return get_args(arg)
    return None


@functools.cache
def _hints(cls) -> dict:
    return typing.get_type_hints(cls)


def check(obj, owner: str, ranges: Iterable[Range] = ()) -> None:
    """Refuse a ``Literal`` field outside its values, or a field that fails its test in ``ranges``."""
    hints = _hints(type(obj))
    for f in dataclasses.fields(obj):
        hint, value = hints[f.name], getattr(obj, f.name)
        allowed = literal_choices(hint)
        if allowed is None or value in allowed or (value is None and type(None) in _union_args(hint)):
            continue
        raise HawkStereoError(f"{owner}: {f.name} must be one of {', '.join(map(repr, allowed))}, got {value!r}")
    for name, ok, what in ranges:
        value = getattr(obj, name)
        try:
            good = bool(ok(value))
        except TypeError:  # a string or None where a number belongs
            good = False
        if not good:
            raise HawkStereoError(f"{owner}: {name} must be {what}, got {value!r}")


def replace_checked(obj, owner: str, overrides: dict):
    """``dataclasses.replace`` with a one-line error for a field ``obj`` does not have."""
    names = [f.name for f in dataclasses.fields(obj)]
    unknown = sorted(set(overrides) - set(names))
    if unknown:
        raise HawkStereoError(f"{owner}: unknown parameter(s) {', '.join(unknown)}; known: {', '.join(names)}")
    return dataclasses.replace(obj, **overrides)


def _option(f: dataclasses.Field, hint):
    """``(declarations, keyword arguments)`` of the click option for one field."""
    import click

    meta = f.metadata
    flag = "--" + f.name.replace("_", "-")
    decls = list(meta.get("flags", [flag])) + list(meta.get("aliases", []))
    kw: dict = {"help": meta.get("help"), "required": meta.get("required", False)}
    base = [a for a in _union_args(hint) if a is not type(None)][0]
    default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
    choices = literal_choices(hint)
    if base is bool:
        decls[0] = f"{decls[0]}/--no-{decls[0][2:]}"
        kw["default"] = default
    elif get_origin(base) in (list, tuple):
        kw.update(multiple=True, type=click.Path() if meta.get("path") else click.STRING, default=tuple(default))
    else:
        kind = click.Choice(choices) if choices else click.Path() if meta.get("path") else base
        kw.update(type=kind, default=default)
    # a required option has no default to show; nor has an empty list or None
    kw["show_default"] = not kw["required"] and default not in (None, [], ())
    return [*decls, f.name], kw


def click_options(cls, skip: Iterable[str] = ()):
    """Decorator adding one click option per field of the dataclass ``cls``, in field order.

    ``--field-name`` (or ``metadata["flags"]``, plus ``metadata["aliases"]``), type, default and help
    (``metadata["help"]``) come from the field: bool -> ``--name/--no-name``, ``Literal`` -> a choice,
    ``list`` -> a repeatable option, ``metadata["path"]`` -> a path. The command gets each value under
    the field's name.
    """
    import click

    hints = _hints(cls)
    fields = [f for f in dataclasses.fields(cls) if f.init and f.name not in set(skip)]

    def decorate(fn):
        for f in reversed(fields):
            decls, kw = _option(f, hints[f.name])
            fn = click.option(*decls, **kw)(fn)
        return fn

    return decorate
