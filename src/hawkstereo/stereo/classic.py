"""OpenCV block matching (BM) and semi-global matching (SGBM, four modes).

Parameters are data (`ParamSpec`): the CLI's ``--param`` help, ``hawkstereo params`` and
docs/matchers.md are generated from the tables below. Values are given for the native grid;
`resolve_params` scales each by how it is measured (pixels: eta; areas: eta squared), so a
matcher can never be left at its native disparity range after upsampling.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from hawkstereo.calib import StereoCalibration
from hawkstereo.errors import HawkStereoError


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: float | None  # None: derived from the calibration / image size
    low: float
    high: float
    unit: str  # "px" scales with eta, "px2" with eta squared, "" does not scale
    help: str


COMMON = [
    ParamSpec(
        "num_disparities",
        None,
        1,
        1024,
        "px",
        "disparity search range; default: the calibration's max disparity, else width/8; rounded up to 16",
    ),
    ParamSpec("min_disparity", 0, -512, 512, "px", "smallest disparity searched"),
    ParamSpec("speckle_window", 100, 0, 10000, "px2", "largest blob (pixels) removed as speckle; 0 disables"),
    ParamSpec("speckle_range", 2, 0, 64, "px", "disparity variation allowed inside one blob"),
    ParamSpec("disp12_max_diff", 1, -1, 64, "px", "left-right consistency tolerance; -1 disables"),
    ParamSpec("uniqueness_ratio", 10, 0, 100, "", "percent margin the best cost must win by"),
]
BM_PARAMS = COMMON + [
    ParamSpec("block_size", 15, 5, 255, "px", "matching window side (odd)"),
    ParamSpec("texture_threshold", 10, 0, 10000, "", "minimum window texture to accept a match"),
    ParamSpec("pre_filter_cap", 31, 1, 63, "", "clip of the prefiltered image"),
]
SGBM_PARAMS = COMMON + [
    ParamSpec("block_size", 5, 1, 255, "px", "matching window side (odd)"),
    ParamSpec("p1_per_area", 8, 0, 1000, "", "P1 = p1_per_area * block_size^2 (small disparity change penalty)"),
    ParamSpec("p2_per_area", 32, 0, 4000, "", "P2 = p2_per_area * block_size^2 (large disparity change penalty)"),
    ParamSpec("pre_filter_cap", 63, 1, 63, "", "clip of the x-derivative prefilter"),
]
PARAM_TABLES = {"bm": BM_PARAMS, "sgbm": SGBM_PARAMS}


def _odd(value: float) -> int:
    n = max(1, int(round(value)))
    return n if n % 2 else n + 1


def resolve_params(specs, params: dict | None, calib: StereoCalibration, eta: float, width: int) -> dict:
    """Native-grid parameters (defaults + user values) -> values for a grid scaled by eta."""
    params = dict(params or {})
    known = {s.name: s for s in specs}
    unknown = sorted(set(params) - set(known))
    if unknown:
        raise HawkStereoError(f"unknown matcher parameter(s) {unknown}; known: {sorted(known)}")
    out = {}
    for spec in specs:
        value = params.get(spec.name, spec.default)
        derived = None
        if value is None and spec.name == "num_disparities":
            if calib.max_disparity:
                derived = "the calibration's vmax/ndisp"
                native_max = calib.max_disparity / eta
            else:
                derived = f"the default, image width {width / eta:g} / 8, as the calibration gives no vmax/ndisp"
                native_max = width / eta / 8.0
            value = native_max - float(params.get("min_disparity", 0))
        value = float(value)
        if not (spec.low <= value <= spec.high):
            if derived:  # the user never set num_disparities: say where it came from and what to do
                raise HawkStereoError(
                    f"the disparity range {value:g} px ({derived}) is outside what the matcher searches "
                    f"[{spec.low:g}, {spec.high:g}] px; set the calibration's vmax/ndisp or pass "
                    f"--param num_disparities=N"
                )
            raise HawkStereoError(f"matcher parameter {spec.name}={value:g} is outside [{spec.low:g}, {spec.high:g}]")
        out[spec.name] = value * (eta if spec.unit == "px" else eta**2 if spec.unit == "px2" else 1.0)
    out["num_disparities"] = int(16 * math.ceil(out["num_disparities"] / 16.0))
    out["min_disparity"] = int(math.floor(out["min_disparity"]))
    out["block_size"] = _odd(out["block_size"])
    return out


# Peak extra memory of one compute call, measured with OpenCV 4.14 on 2000x1500 pairs (ru_maxrss):
# SGBM/3WAY keep a few cost rows (W x D) and ~8 bytes per pixel; HH/HH4 keep the whole W x H x D
# cost volume twice at 2 bytes (about 3.5-3.9 bytes per pixel and disparity); BM ~5-7 bytes per pixel.
_MEMORY_MODEL = {  # family -> (bytes per pixel, bytes per pixel-disparity, bytes per row-disparity)
    "bm": (8.0, 0.0, 0.0),
    "sgbm": (12.0, 0.0, 64.0),
    "hh": (12.0, 4.0, 0.0),
}


def matcher_limits(
    family: str, shape: tuple[int, int], params: dict | None, calib: StereoCalibration, eta: float = 1.0
) -> dict:
    """What one classic match of a ``shape`` (H, W) grid needs: the smallest size and the memory.

    ``family``: "bm", "sgbm" (SGBM, 3WAY) or "hh" (HH, HH4). Returns ``min_width``, ``min_height``,
    ``bytes`` and the resolved ``num_disparities`` / ``block_size``; raises on bad parameters.
    """
    h, w = shape
    specs = BM_PARAMS if family == "bm" else SGBM_PARAMS
    p = resolve_params(specs, params, calib, eta, w)
    block = max(5, p["block_size"]) if family == "bm" else p["block_size"]
    # OpenCV's SGBM needs W >= D + block/2 + 1 and BM min(W, H) > block; ask for one full window of
    # columns beyond the searched range, so at least some pixels can get a disparity at all.
    min_width = p["num_disparities"] + max(p["min_disparity"], 0) + block + 1
    min_height = block + 1
    per_px, per_px_d, per_row_d = _MEMORY_MODEL[family]
    d = p["num_disparities"]
    nbytes = per_px * w * h + per_px_d * w * h * d + per_row_d * w * d
    return {
        "min_width": min_width,
        "min_height": min_height,
        "bytes": nbytes,
        "num_disparities": d,
        "block_size": block,
    }


def _check_limits(family: str, left: np.ndarray, params, calib, eta) -> None:
    """Refuse, in the project's words, what OpenCV would refuse with an assertion (or worse)."""
    need = matcher_limits(family, left.shape, params, calib, eta)
    h, w = left.shape
    if w < need["min_width"] or h < need["min_height"]:
        raise HawkStereoError(
            f"the images ({w}x{h} px on the matching grid) are too small for {family.upper()} with "
            f"{need['num_disparities']} disparities and a {need['block_size']} px window: they need at least "
            f"{need['min_width']}x{need['min_height']} px; use larger images or a smaller range "
            "(--param num_disparities=N, the calibration's ndisp/vmax)"
        )


def _check_pair(left: np.ndarray, right: np.ndarray) -> None:
    if left.shape != right.shape or left.ndim != 2 or left.dtype != np.uint8 or right.dtype != np.uint8:
        raise HawkStereoError(f"matcher needs two uint8 grey images of one size, got {left.shape} and {right.shape}")


def _to_float(raw: np.ndarray, min_disparity: int) -> np.ndarray:
    """OpenCV's fixed-point (x16) disparity -> float pixels, invalid -> NaN."""
    disp = raw.astype(np.float32) / 16.0
    disp[raw < min_disparity * 16] = np.nan
    return disp


def create_matcher(name: str, left: np.ndarray, calib: StereoCalibration, eta: float = 1.0, params: dict | None = None):
    """The OpenCV matcher object behind a classic matcher name (bm, sgbm, sgbm-3way, sgbm-hh, sgbm-hh4)
    for views like ``left``, and its minimum disparity; raises on bad parameters or views too small."""
    if name == "bm":
        _check_limits("bm", left, params, calib, eta)
        p = resolve_params(BM_PARAMS, params, calib, eta, left.shape[1])
        bm = cv2.StereoBM_create(numDisparities=p["num_disparities"], blockSize=max(5, p["block_size"]))
        bm.setMinDisparity(p["min_disparity"])
        bm.setSpeckleWindowSize(int(p["speckle_window"]))
        bm.setSpeckleRange(int(math.ceil(p["speckle_range"])))
        bm.setDisp12MaxDiff(int(math.ceil(p["disp12_max_diff"])))
        bm.setUniquenessRatio(int(p["uniqueness_ratio"]))
        bm.setTextureThreshold(int(p["texture_threshold"]))
        bm.setPreFilterCap(int(p["pre_filter_cap"]))
        return bm, p["min_disparity"]
    if name not in SGBM_MODES:
        raise HawkStereoError(f"'{name}' is not a classic OpenCV matcher; known: bm, {', '.join(SGBM_MODES)}")
    mode = SGBM_MODES[name]
    _check_limits(
        "hh" if mode in (cv2.StereoSGBM_MODE_HH, cv2.StereoSGBM_MODE_HH4) else "sgbm", left, params, calib, eta
    )
    p = resolve_params(SGBM_PARAMS, params, calib, eta, left.shape[1])
    area = p["block_size"] ** 2
    sgbm = cv2.StereoSGBM_create(
        minDisparity=p["min_disparity"],
        numDisparities=p["num_disparities"],
        blockSize=p["block_size"],
        P1=int(p["p1_per_area"] * area),
        P2=int(p["p2_per_area"] * area),
        disp12MaxDiff=int(math.ceil(p["disp12_max_diff"])),
        preFilterCap=int(p["pre_filter_cap"]),
        uniquenessRatio=int(p["uniqueness_ratio"]),
        speckleWindowSize=int(p["speckle_window"]),
        speckleRange=int(math.ceil(p["speckle_range"])),
        mode=mode,
    )
    return sgbm, p["min_disparity"]


SGBM_MODES = {
    "sgbm": cv2.StereoSGBM_MODE_SGBM,
    "sgbm-3way": cv2.StereoSGBM_MODE_SGBM_3WAY,
    "sgbm-hh": cv2.StereoSGBM_MODE_HH,
    "sgbm-hh4": cv2.StereoSGBM_MODE_HH4,
}


def match_bm(left, right, *, calib: StereoCalibration, eta: float = 1.0, params: dict | None = None):
    _check_pair(left, right)
    bm, min_disparity = create_matcher("bm", left, calib, eta, params)
    return _to_float(bm.compute(left, right), min_disparity)


def _sgbm(left, right, calib, eta, params, mode):
    _check_pair(left, right)
    name = next(k for k, v in SGBM_MODES.items() if v == mode)
    sgbm, min_disparity = create_matcher(name, left, calib, eta, params)
    return _to_float(sgbm.compute(left, right), min_disparity)


def match_sgbm(left, right, *, calib, eta=1.0, params=None):
    return _sgbm(left, right, calib, eta, params, cv2.StereoSGBM_MODE_SGBM)


def match_sgbm_3way(left, right, *, calib, eta=1.0, params=None):
    return _sgbm(left, right, calib, eta, params, cv2.StereoSGBM_MODE_SGBM_3WAY)


def match_sgbm_hh(left, right, *, calib, eta=1.0, params=None):
    return _sgbm(left, right, calib, eta, params, cv2.StereoSGBM_MODE_HH)


def match_sgbm_hh4(left, right, *, calib, eta=1.0, params=None):
    return _sgbm(left, right, calib, eta, params, cv2.StereoSGBM_MODE_HH4)


def params_markdown() -> str:
    """The parameter tables as markdown (docs/matchers.md and ``hawkstereo params``)."""
    lines = []
    for family, specs in PARAM_TABLES.items():
        lines += [f"### {family}", "", "| name | default | range | scales with | help |", "|---|---|---|---|---|"]
        for s in specs:
            scale = {"px": "eta", "px2": "eta^2", "": "-"}[s.unit]
            default = "auto" if s.default is None else f"{s.default:g}"
            lines.append(f"| `{s.name}` | {default} | {s.low:g} .. {s.high:g} | {scale} | {s.help} |")
        lines.append("")
    return "\n".join(lines)


# The pipeline asks a matcher what it needs before the (slow) enhance and upscale stages run.
match_bm.limits_family = "bm"
match_sgbm.limits_family = match_sgbm_3way.limits_family = "sgbm"
match_sgbm_hh.limits_family = match_sgbm_hh4.limits_family = "hh"
