"""Stages registered by name, imported lazily.

Each registry maps a name to "module:function". Nothing is imported until a name is asked
for, so a missing optional dependency (torch, mitsuba) only breaks the stage that needs it.
A name declared in ``factories`` (name -> what its argument is, e.g. ``{"onnx": "PATH"}``) must
carry an argument after a colon, e.g. ``onnx:/path/model.onnx``, and its target is a factory called
with it; every other name is the stage itself and refuses an argument, so ``sgbm:7`` or ``onnx:``
is a clear error instead of a stage called with the wrong arguments.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

from hawkstereo.errors import HawkStereoError


class Registry:
    def __init__(self, kind: str, entries: dict[str, str], factories: dict[str, str] | None = None):
        self.kind = kind
        self._entries = dict(entries)
        self._factories = dict(factories or {})

    def names(self) -> list[str]:
        return sorted(self._entries)

    def get(self, spec: str) -> Callable[..., Any]:
        """Return the callable for ``spec`` ("name" or "name:argument")."""
        if not isinstance(spec, str):
            raise HawkStereoError(f"{self.kind} must be a name, got {spec!r}; known: {', '.join(self.names())}")
        name, colon, arg = spec.strip().partition(":")
        if name not in self._entries:
            known = ", ".join(self.names())
            raise HawkStereoError(f"unknown {self.kind} {spec!r}; known: {known}")
        if name in self._factories and not arg.strip():
            what = self._factories[name]
            raise HawkStereoError(f"{self.kind} {name!r} needs a {what}: write {name}:{what}")
        if name not in self._factories and colon:
            raise HawkStereoError(f"{self.kind} {name!r} takes no argument, got {spec!r}; use {name!r}")
        module_name, _, attr = self._entries[name].partition(":")
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:  # optional dependency missing
            raise HawkStereoError(
                f"{self.kind} '{name}' needs a missing package ({exc.name}); "
                "install the matching extra, e.g. pip install 'hawkstereo[train]'"
            ) from exc
        fn = getattr(module, attr)
        if name in self._factories:
            return fn(arg.strip())
        return fn
