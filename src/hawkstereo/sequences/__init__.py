"""Readers of stereo recordings, one module per layout, all returning a `StereoSequence`.

`open_sequence(path)` detects the layout: the project's folder format (also what `hawkstereo synth
sequence` writes), KIT Karlsruhe, EuRoC MAV (ASL). Frames are read lazily, one pair at a time.
"""

from __future__ import annotations

from pathlib import Path

from hawkstereo.errors import HawkStereoError
from hawkstereo.sequences.base import ImuSamples, StereoSequence

# (name, detector, reader) in the order they are tried; modules import only when used
LAYOUTS = (
    ("hawkstereo folder", "hawkstereo.sequences.folder:is_folder_sequence", "hawkstereo.sequences.folder:read_folder_sequence"),
    ("karlsruhe", "hawkstereo.sequences.karlsruhe:is_karlsruhe", "hawkstereo.sequences.karlsruhe:read_karlsruhe"),
    ("euroc", "hawkstereo.sequences.euroc:is_euroc", "hawkstereo.sequences.euroc:read_euroc"),
)


def _load(spec: str):
    import importlib

    module, _, attr = spec.partition(":")
    return getattr(importlib.import_module(module), attr)


def open_sequence(path: str | Path) -> StereoSequence:
    """The sequence stored at ``path``, whichever known layout it has."""
    root = Path(path)
    if not root.is_dir():
        raise HawkStereoError(f"sequence folder not found: {root}")
    for _, detect, read in LAYOUTS:
        if _load(detect)(root):
            return _load(read)(root)
    raise HawkStereoError(
        f"{root}: no known sequence layout; expected left/ + right/ + calib.txt (docs/map.md), "
        "a Karlsruhe folder (images/I1_*.png, calib.txt, insdata.txt) or EuRoC (mav0/cam0, mav0/cam1)")


__all__ = ["ImuSamples", "StereoSequence", "open_sequence", "LAYOUTS"]
