"""The warnings of one command: each shown once on stderr, all counted by kind in its last line.

A warning is ``{"check": kind, "message": text}`` (the pipeline's, `checks.warning`) or a Python
warning of category `calib_checks.CalibrationWarning` (a calibration read). ``cli.main`` opens a log for
the command (`capture`), the command `note`s what its results carry, and at its end ``cli.main`` prints
`count_line` (issue 20, class 3: warnings used to stay in ``frame.json`` / ``summary.json``).
"""

from __future__ import annotations

import sys
import threading
import warnings
from collections import Counter
from contextlib import contextmanager

_LOG: list[dict] | None = None  # the open log of this process's command; None outside the CLI
_STAGE = threading.local()  # the notes of the stages running in this thread (`stage_notes`)


def stage_note(check: str, message: str) -> None:
    """A stage's warning about its own result (e.g. a learned matcher run on a coarser grid than asked), for
    the pipeline to carry in its ``warnings`` (and so in summary.json); dropped outside `stage_notes`."""
    notes = getattr(_STAGE, "notes", None)
    if notes is not None and not any(n["check"] == check and n["message"] == message for n in notes):
        notes.append({"check": check, "message": message})


@contextmanager
def stage_notes():
    """Collect this thread's `stage_note`s (each once) into the yielded list while the block runs."""
    previous = getattr(_STAGE, "notes", None)
    _STAGE.notes = found = []
    try:
        yield found
    finally:
        _STAGE.notes = previous


def count_line(found) -> str | None:
    """'N warnings: 3 textureless, 1 calibration-baseline' (most frequent first), or None for none."""
    counts = Counter(w["check"] for w in found)
    if not counts:
        return None
    total = sum(counts.values())
    kinds = ", ".join(f"{n} {check}" for check, n in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])))
    return f"{total} warning{'s' if total > 1 else ''}: {kinds}"


def note(found, echo: bool | str = True) -> list[dict]:
    """Add warnings to the command's log; the dicts noted. ``echo``: True prints each, "first" only the
    first of each kind (a batch of 1000 dark frames: one line, and the count at the end), False none."""
    found = [dict(w) for w in found]
    shown = {w["check"] for w in (_LOG or [])}
    for w in found:
        if _LOG is not None:
            _LOG.append(w)
        if echo is True or (echo == "first" and w["check"] not in shown):
            print(f"hawkstereo: warning: {' '.join(str(w['message']).split())}", file=sys.stderr)
        shown.add(w["check"])
    return found


def frame_warnings(rows, key: str = "index") -> list[dict]:
    """The warnings of per-frame records (batch manifest rows, map.json frames), each message naming its frame.
    Rows hold ``warnings`` as dicts, or as messages with their kinds in ``warning_checks``."""
    found = []
    for row in rows:
        items = row.get("warnings") or []
        checks = row.get("warning_checks") or ["warning"] * len(items)
        for item, check in zip(items, checks):
            w = item if isinstance(item, dict) else {"check": check, "message": item}
            label = f"frame {row.get(key)}" if key in ("index", "frame") else str(row.get(key))
            found.append({"check": w["check"], "message": f"{label}: {w['message']}"})
    return found


def logged() -> list[dict]:
    return list(_LOG or [])


@contextmanager
def capture():
    """The command's log: calibration warnings are shown once each (a file read twice warns once)."""
    from hawkstereo.calib_checks import CalibrationWarning

    global _LOG
    previous, _LOG = _LOG, []
    seen = set()
    shown = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if not issubclass(category, CalibrationWarning):
            return shown(message, category, filename, lineno, file, line)
        key = (message.check, message.detail)
        if key not in seen:
            seen.add(key)
            note([{"check": message.check, "message": str(message)}])

    with warnings.catch_warnings():
        warnings.simplefilter("always", CalibrationWarning)  # deduplicated above, by value not by line
        warnings.showwarning = show
        try:
            yield _LOG
        finally:
            _LOG = previous
