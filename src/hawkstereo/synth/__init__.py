"""Synthetic orchard stereo with exact ground truth, rendered by Mitsuba 3 on the CPU.

Modules:

- `textures`: procedural bark, leaf, grass/soil, board and sky bitmaps (numpy only).
- `camera`: the OAK-D rig (pinhole, baseline, 1280x800 / 640x400 binning) and the sensor model
  (exposure, full well, shot and read noise, 8-bit quantisation).
- `scene`: orchard layouts (seeded, orderly or disorderly), the three lightings, and the
  Mitsuba scene dictionaries.
- `render`: radiance and depth renders of a stereo rig pose; z-depth from Mitsuba's depth AOV.
- `orchard`: writes stereo pairs in the dataset layout (`hawkstereo synth orchard`).
- `sequence`: hovering, yawing UAV sequences with poses, IMU and trunk positions
  (`hawkstereo synth sequence`).
- `cli`: the click commands.

Mitsuba is imported lazily through `require_mitsuba()`; nothing else in hawkstereo needs it.
"""

from __future__ import annotations

from hawkstereo.errors import HawkStereoError

_VARIANT = "scalar_rgb"


def require_mitsuba():
    """Import Mitsuba 3 with the CPU ``scalar_rgb`` variant, or raise a HawkStereoError."""
    try:
        import mitsuba as mi
    except ImportError as exc:
        raise HawkStereoError(
            "synthetic scenes need Mitsuba 3, which is not installed; "
            "install the 'synth' extra: pip install 'hawkstereo[synth]'"
        ) from exc
    if mi.variant() != _VARIANT:
        try:
            mi.set_variant(_VARIANT)
        except Exception as exc:  # pragma: no cover - depends on the wheel
            raise HawkStereoError(
                f"Mitsuba {mi.__version__} lacks the '{_VARIANT}' variant needed for CPU rendering; "
                "reinstall the 'synth' extra (pip install 'hawkstereo[synth]')"
            ) from exc
        mi.set_log_level(mi.LogLevel.Error)
    return mi
