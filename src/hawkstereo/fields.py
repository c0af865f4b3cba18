"""Fields of the files the tool reads, validated with the file and the field named (issue 20, class 4).

A reader that hands a file's value straight to numpy ends in an internal error on a bad value
(``np.asarray("abc", float)``: ValueError; ``int(float("inf"))``: OverflowError; a list where an object
was expected: AttributeError). These helpers turn each such value into one `HawkStereoError` naming the
file, the field and what was expected: exit 2, one line.
"""

from __future__ import annotations

import json
import math
import numbers
from pathlib import Path

import numpy as np

from hawkstereo.errors import HawkStereoError


def _show(value) -> str:
    text = json.dumps(value, default=repr) if not isinstance(value, np.ndarray) else repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _strict_constant(name: str):
    raise ValueError(f"{name} is not a number JSON allows")


def read_json(path: Path, kind: type | None = dict):
    """A JSON file whose top level is ``kind`` (an object by default); NaN / Infinity are refused."""
    path = Path(path)
    try:
        value = json.loads(path.read_text(), parse_constant=_strict_constant)
    except FileNotFoundError:
        raise HawkStereoError(f"file not found: {path}") from None
    except (json.JSONDecodeError, ValueError, RecursionError, UnicodeDecodeError) as exc:
        raise HawkStereoError(f"{path} is not valid JSON ({exc}); fix or remove it") from None
    except OSError as exc:
        raise HawkStereoError(f"cannot read {path}: {exc.strerror or exc}") from None
    if kind is not None and not isinstance(value, kind):
        expected = {dict: "an object ({...})", list: "a list ([...])"}.get(kind, kind.__name__)
        raise HawkStereoError(f"{path} must hold {expected}, it holds a {type(value).__name__}; fix or remove it")
    return value


def json_line(line: str) -> dict | None:
    """One JSON-lines record (an object), or None for a line that is not one (cut short, NaN, Infinity)."""
    try:
        value = json.loads(line, parse_constant=_strict_constant)
    except (ValueError, RecursionError):
        return None
    return value if isinstance(value, dict) else None


def numbers_array(value, where: str, shape: tuple | None = None, *, any_layout: bool = False) -> np.ndarray:
    """Finite float64 numbers of a nested list (a matrix, a vector) of ``shape``; strings are refused.

    ``any_layout`` takes the right count of numbers in any layout (OpenCV writes a vector as 3x1 or 1x3, a
    matrix may come flat) and returns it in ``shape``.
    """

    def numeric(item) -> bool:
        if isinstance(item, (list, tuple)):
            return all(numeric(i) for i in item)
        return isinstance(item, numbers.Real) and not isinstance(item, bool)

    if isinstance(value, np.ndarray) and value.dtype.kind in "iuf":
        array = value.astype(np.float64)
    elif numeric(value):
        try:
            array = np.asarray(value, dtype=np.float64)
        except (ValueError, OverflowError):  # ragged rows
            raise HawkStereoError(f"{where} must be rows of equal length, got {_show(value)}") from None
    else:
        raise HawkStereoError(f"{where} must be numbers, got {_show(value)}")
    if any_layout and shape is not None and array.size == math.prod(shape):
        array = array.reshape(shape)
    if shape is not None and array.shape != tuple(shape):
        raise HawkStereoError(f"{where} must have shape {tuple(shape)}, got {array.shape} ({_show(value)})")
    if not np.isfinite(array).all():
        raise HawkStereoError(f"{where} holds a non-finite value (NaN or infinity)")
    return array


def whole_number(value, where: str, minimum: int = 1) -> int:
    """A whole number >= ``minimum`` (an image size, an index); NaN, infinity, 2.5 and '3' are refused."""
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value != int(value) or value < minimum:
        raise HawkStereoError(f"{where} must be a whole number >= {minimum}, got {_show(value)}")
    return int(value)


def times_ns(seconds_or_ns, where: str, scale: float = 1.0) -> np.ndarray:
    """Frame times as int64 nanoseconds (``scale`` 1e9 for seconds), finite and within int64."""
    values = numbers_array(seconds_or_ns, where) * scale
    if values.ndim != 1:
        raise HawkStereoError(f"{where} must be a list of times, got shape {values.shape}")
    if np.abs(values).max(initial=0) >= 2**63:
        raise HawkStereoError(f"{where} holds a time beyond the int64 nanosecond range (year 2262)")
    return np.round(values).astype(np.int64)


def load_array(path: Path, what: str, shape: tuple | None = None) -> np.ndarray:
    """A real-number 2-D array of an .npy file (never unpickled), of ``shape`` when given, as float32."""
    path = Path(path)
    try:
        array = np.load(path, allow_pickle=False)  # a data file must never run code
    except FileNotFoundError:
        raise HawkStereoError(f"{what} {path} not found") from None
    except (ValueError, OSError, EOFError) as exc:  # object arrays, garbage, a cut file
        raise HawkStereoError(f"{what} {path} is not a numeric .npy array ({exc}); regenerate it") from None
    if not isinstance(array, np.ndarray) or array.dtype.kind not in "iuf" or array.ndim != 2:
        raise HawkStereoError(
            f"{what} {path} must be a 2-D array of numbers, got {getattr(array, 'dtype', '?')} "
            f"{getattr(array, 'shape', '?')}; regenerate it"
        )
    if shape is not None and array.shape != tuple(shape):
        raise HawkStereoError(f"{what} {path} is {array.shape}, the images {tuple(shape)}; regenerate it")
    return array.astype(np.float32)


# A calibration is a few kB (Kalibr 1 kB, OpenCV stereo 3 kB, OAK-D dump 20 kB); larger is no calibration.
MAX_CALIBRATION_BYTES = 1 << 20


def check_file_size(path: Path, limit: int = MAX_CALIBRATION_BYTES, what: str = "calibration") -> None:
    """Refuse a file over ``limit`` bytes before anything parses it (a YAML or JSON bomb, a wrong file)."""
    try:
        size = Path(path).stat().st_size
    except OSError:
        return  # the reader names the missing or unreadable file
    if size > limit:
        raise HawkStereoError(
            f"{what} {path} is {size / 1e6:.1f} MB, more than a {what} file holds ({limit / 1e6:.1f} MB at most); "
            "pass the right file"
        )


def load_yaml(text: str, path: Path):
    """``yaml.safe_load`` without aliases: an alias bomb (a billion laughs) expands a kB file into GB and
    ran 40 s into 'out of memory'; calibration files never need anchors, so any alias is refused."""
    import yaml

    class NoAliases(yaml.SafeLoader):
        def compose_node(self, parent, index):
            if self.check_event(yaml.AliasEvent):
                event = self.peek_event()
                raise HawkStereoError(
                    f"calibration {path} uses a YAML alias (*{event.anchor}, line {event.start_mark.line + 1}); "
                    "calibration files need none and aliases can expand without bound: write the values out"
                )
            return super().compose_node(parent, index)

    return yaml.load(text, Loader=NoAliases)  # noqa: S506 - a SafeLoader subclass
