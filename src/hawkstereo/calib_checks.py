"""Is a calibration plausible? Units and typos that validation lets through (issue 20, class 2).

Every field of a calibration may be finite and positive and still be wrong by a unit: a Middlebury
``baseline`` written in metres where the format wants millimetres, a stereodemo ``baseline_meters`` in
millimetres, an OpenCV ``T`` from a board measured in millimetres, an OAK-D translation in metres where
the dump holds centimetres. Depth then comes out 1000x (or 100x) too far or too near, with no error.
The checks here run where every calibration is read (`calib._calibration`, `rectify._build`, the
loaders' common exit points) and warn with the value and the likely unit:

- the baseline of a stereo rig between `MIN_BASELINE_M` and `MAX_BASELINE_M`;
- fx and fy within `MAX_FOCAL_RATIO` of each other (square pixels);
- the principal point inside the image, when the image size is known.

A warning is a `CalibrationWarning`, issued through Python's ``warnings`` (library callers see it on
stderr; ``warnings.simplefilter("error", CalibrationWarning)`` refuses it). It is also a
`HawkStereoError`, so a refused one is a one-line bad-input error (exit 2): `refuse_warnings` is what
``--strict`` calls. The CLI shows each once as ``hawkstereo: warning: ...`` (`hawkstereo.warnlog`).
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from hawkstereo.errors import HawkStereoError

MIN_BASELINE_M = 0.01  # the smallest stereo rigs (phones, endoscopes) are a few cm
MAX_BASELINE_M = 2.0  # vehicle rigs are under 1 m (KITTI 0.54, Karlsruhe 0.57)
MAX_FOCAL_RATIO = 1.1  # fx/fy of real cameras: 1.000-1.003 on every calibration of ../shared/data
# value read x factor -> the unit that was likely meant, for a value that is `factor` times too large
_UNITS = ((1000.0, "millimetres", "metres"), (100.0, "centimetres", "metres"), (10.0, "millimetres", "centimetres"))


class CalibrationWarning(HawkStereoError, UserWarning):
    """An implausible calibration value: a warning, or a bad-input error when refused (``--strict``)."""

    def __init__(self, message: str, check: str = "calibration", detail: str = ""):
        super().__init__(message)
        self.check, self.detail = check, detail or message


def _metres(value: float) -> str:
    if value >= 1.0:
        return f"{value:.4g} m"
    if value >= 0.01:
        return f"{value * 100:.4g} cm"
    return f"{value * 1000:.4g} mm"


def baseline_problem(baseline_m: float) -> str | None:
    """A sentence naming the baseline and the likely unit mistake, or None when it is plausible."""
    if MIN_BASELINE_M <= baseline_m <= MAX_BASELINE_M:
        return None
    typical = math.sqrt(MIN_BASELINE_M * MAX_BASELINE_M)
    too_large = baseline_m > MAX_BASELINE_M
    guesses = []
    for factor, small, large in _UNITS:
        fixed = baseline_m / factor if too_large else baseline_m * factor
        if MIN_BASELINE_M <= fixed <= MAX_BASELINE_M:
            read_as = f"{small} given as {large}" if too_large else f"{large} given as {small}"
            guesses.append((abs(math.log(fixed / typical)), read_as, fixed))
    where = "above 2 m" if too_large else "below 1 cm"
    text = f"baseline {_metres(baseline_m)} is {where}, implausible for a stereo rig"
    if guesses:
        _, read_as, fixed = min(guesses)
        text += f": {read_as}? (that would be {_metres(fixed)})"
    return text + "; depth scales with it: check the calibration's units"


def focal_problem(fx: float, fy: float) -> str | None:
    ratio = max(fx, fy) / min(fx, fy)
    if ratio <= MAX_FOCAL_RATIO:
        return None
    return (
        f"fx {fx:.6g} and fy {fy:.6g} differ by a factor {ratio:.3g} (square pixels differ by under "
        f"{100 * (MAX_FOCAL_RATIO - 1):.0f} %): one of them is a typo, or the images were resized unevenly"
    )


def principal_point_problem(cx: float, cy: float, width, height) -> str | None:
    """The principal point outside the image (pixel centres at 0 .. width - 1); None when inside or unknown."""
    if not (width and height) or (-0.5 <= cx <= width - 0.5 and -0.5 <= cy <= height - 0.5):
        return None
    guess = ": a calibration of larger images?" if cx > width - 0.5 or cy > height - 0.5 else ""
    return f"principal point ({cx:.6g}, {cy:.6g}) lies outside the {width}x{height} image{guess}"


def problems(fx, fy, cx, cy, baseline_m, width=None, height=None) -> list[tuple[str, str]]:
    """(check, sentence) for each implausible value of a rectified calibration; [] when plausible."""
    found = [
        ("calibration-baseline", baseline_problem(float(baseline_m))),
        ("calibration-focal", focal_problem(float(fx), float(fy))),
        ("calibration-principal-point", principal_point_problem(float(cx), float(cy), width, height)),
    ]
    return [(check, text) for check, text in found if text]


def check_calibration(calib, source) -> list[CalibrationWarning]:
    """The warnings of a `StereoCalibration` (rectified frames)."""
    found = problems(calib.fx, calib.fy, calib.cx, calib.cy, calib.baseline_m, calib.width, calib.height)
    return [CalibrationWarning(f"calibration {source}: {text}", check, text) for check, text in found]


def check_raw(raw, source) -> list[CalibrationWarning]:
    """The warnings of a `RawStereoCalibration` (K of each camera, |T| as the baseline)."""
    width, height = raw.size
    # the baseline's sentence as the rectified calibration's, so the CLI shows it once for both
    found = [("calibration-baseline", baseline_problem(float(np.linalg.norm(raw.T))), f" (T = {raw.T.tolist()})")]
    for side, k in (("left", raw.K_left), ("right", raw.K_right)):
        found.append(("calibration-focal", focal_problem(k[0, 0], k[1, 1]), f" ({side} camera)"))
        found.append(
            ("calibration-principal-point", principal_point_problem(k[0, 2], k[1, 2], width, height), f" ({side})")
        )
    return [
        CalibrationWarning(f"calibration {source}: {text}{where}", check, text) for check, text, where in found if text
    ]


def built(kind, source, fields: dict):
    """``kind(**fields)`` (a StereoCalibration or RawStereoCalibration) with its validation naming the file,
    then `checked`: the one exit point of every calibration reader."""
    try:
        calibration = kind(**fields)
    except HawkStereoError as exc:
        raise HawkStereoError(f"calibration {source}: {str(exc).removeprefix('calibration ')}; fix the file") from None
    return checked(calibration, source, stacklevel=4)


def checked(calibration, source, stacklevel: int = 3):
    """``calibration`` unchanged, after warning about each implausible value (the loaders' exit point)."""
    raw = hasattr(calibration, "K_left")  # a RawStereoCalibration (no import: calib and rectify import this)
    found = (check_raw if raw else check_calibration)(calibration, source)
    for warning in found:
        warnings.warn(warning, stacklevel=stacklevel)
    return calibration


def image_warnings(calib, width: int, height: int) -> list[dict]:
    """Pipeline warnings (`checks.warning` dicts) for a calibration without an image size, used on images of
    this size: the check a loader could not make (the principal point inside the image)."""
    text = principal_point_problem(calib.cx, calib.cy, width, height)
    return [] if text is None else [{"check": "calibration-principal-point", "message": f"calibration: {text}"}]


def refuse_warnings() -> None:
    """From now on in this process an implausible calibration is an error, not a warning (``--strict``)."""
    warnings.simplefilter("error", CalibrationWarning)
