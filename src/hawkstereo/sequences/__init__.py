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
    (
        "hawkstereo folder",
        "hawkstereo.sequences.folder:is_folder_sequence",
        "hawkstereo.sequences.folder:read_folder_sequence",
    ),
    ("karlsruhe", "hawkstereo.sequences.karlsruhe:is_karlsruhe", "hawkstereo.sequences.karlsruhe:read_karlsruhe"),
    ("euroc", "hawkstereo.sequences.euroc:is_euroc", "hawkstereo.sequences.euroc:read_euroc"),
    ("rosbag", "hawkstereo.sequences.rosbag:is_bag", "hawkstereo.sequences.rosbag:read_bag"),
    ("video", "hawkstereo.sequences.video:is_video", "hawkstereo.sequences.video:read_video"),
)


def _load(spec: str):
    import importlib

    module, _, attr = spec.partition(":")
    return getattr(importlib.import_module(module), attr)


def open_sequence(path: str | Path, **options) -> StereoSequence:
    """The sequence stored at ``path``, whichever known layout it has. ``options`` (those not None)
    go to the reader, e.g. a bag's ``left_topic``; a reader that takes none of them is an error."""
    import inspect

    root = Path(path)
    if not root.exists():  # bags and videos are files, the other layouts folders
        raise HawkStereoError(f"sequence not found: {root}")
    options = {k: v for k, v in options.items() if v is not None}
    for name, detect, read in LAYOUTS:
        if _load(detect)(root):
            reader = _load(read)
            unknown = sorted(set(options) - set(inspect.signature(reader).parameters))
            if unknown:
                raise HawkStereoError(f"{root} is a {name} sequence, which takes no option {', '.join(unknown)}")
            return reader(root, **options)
    raise HawkStereoError(
        f"{root}: no known sequence layout; expected left/ + right/ + calib.txt (docs/map.md), "
        "a Karlsruhe folder (images/I1_*.png, calib.txt, insdata.txt), EuRoC (mav0/cam0, mav0/cam1), "
        "a ROS bag (.bag, .mcap, a ROS 2 bag folder) or a side-by-side stereo video"
    )


__all__ = ["ImuSamples", "StereoSequence", "open_sequence", "LAYOUTS"]
