"""Stages registered by name, imported lazily.

Each registry maps a name to "module:function". Nothing is imported until a name is asked
for, so a missing optional dependency (torch, mitsuba) only breaks the stage that needs it.
A name may carry an argument after a colon, e.g. ``onnx:/path/model.onnx``; the factory is
then called with that argument.
"""

from __future__ import annotations

import importlib
from typing import Any, Callable

from hawkstereo.errors import HawkStereoError


class Registry:
    def __init__(self, kind: str, entries: dict[str, str]):
        self.kind = kind
        self._entries = dict(entries)

    def names(self) -> list[str]:
        return sorted(self._entries)

    def register(self, name: str, target: str) -> None:
        self._entries[name] = target

    def get(self, spec: str) -> Callable[..., Any]:
        """Return the callable for ``spec`` ("name" or "name:argument")."""
        name, _, arg = spec.partition(":")
        if name not in self._entries:
            known = ", ".join(self.names())
            raise HawkStereoError(f"unknown {self.kind} '{spec}'; known: {known}")
        module_name, _, attr = self._entries[name].partition(":")
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:  # optional dependency missing
            raise HawkStereoError(
                f"{self.kind} '{name}' needs a missing package ({exc.name}); "
                "install the matching extra, e.g. pip install 'hawkstereo[train]'"
            ) from exc
        fn = getattr(module, attr)
        if arg:
            return fn(arg)
        return fn
