"""Input limits and result checks of the pipeline (docs/reliability.md).

Two kinds of check live here, both applied by `pipeline.run_pipeline` to every matcher:

- **limits, before any stage runs**: the smallest image the matcher and its disparity range can take,
  the number of pixels matched (``max_megapixels``), OpenCV's own ceiling and a memory estimate, so a
  pair that would end in an OpenCV assertion, a segmentation fault or swapping is refused in one line;
- **degenerate input, after matching**: pixels without texture are invalid (SGBM keeps disparity 0
  where every cost is equal), a disparity map the two views do not agree with is dropped whole (a
  learned matcher answers densely on noise), and swapped or identical views are reported as warnings.

Thresholds were measured on every real pair in ``../shared/data`` (numbers in docs/reliability.md).
"""

from __future__ import annotations

import math
import os

import cv2
import numpy as np

from hawkstereo.calib import StereoCalibration
from hawkstereo.errors import HawkStereoError
from hawkstereo.types import Disparity

MIN_SIDE = 16  # px; below this even feature detection (ORB's pyramid) fails inside OpenCV
DEFAULT_MAX_MEGAPIXELS = 40.0  # pixels matched per view (after upscaling)
# OpenCV's speckle filter indexes a buffer of 9 bytes per pixel with an int: past 2^31 / 9 pixels
# (about 238 MP) it writes out of bounds (the segmentation fault of a 20000x20000 pair).
OPENCV_MAX_PIXELS = 200e6
# Measured peak memory of `hawkstereo depth` besides the matcher: images, disparity, depth, the
# point cloud and its float64 Open3D copy (111 bytes per pixel on 3 and 12 MP pairs).
PIPELINE_BYTES_PER_PIXEL = 120.0
FINE_BYTES_PER_PIXEL = 24.0  # upscaled views and the fine-grid disparity

TEXTURE_WINDOW = 7  # px, native grid
TEXTURE_MIN_STD = 0.25  # grey levels: a 7x7 window where nearly every pixel has the same value
AGREEMENT_WINDOW = 11  # px, zero-mean normalised cross-correlation window
AGREEMENT_MIN_ZNCC = 0.5
AGREEMENT_MIN_FRACTION = 0.15  # of valid pixels; 36 real pairs (half resolution): HITNet 0.48-0.93, SGBM 0.66-0.97;
# sharp noise 0.01-0.06 (docs/verify.md)
IDENTICAL_MAX_MEAN_DIFF = 1.0  # grey levels; real pairs measured 12.8-54.9
SWAP_CHECK_WIDTH = 160  # px; the swap check matches a downscaled copy (320 before: docs/verify.md)
SWAP_MIN_FRACTION = 0.75  # negative share; 36 real pairs (160 px copy) 0.000-0.049, swapped 0.965-1.000
# a quarter of the clear disparities the wrong way: views of different scenes or times (docs/verify.md: real
# pairs as given at most 0.049, a view x0.4 0.039; 21 of 24 wrongly paired files above, noise 0.49-0.83)
MISMATCH_MIN_FRACTION = 0.25


def warning(check: str, message: str) -> dict:
    return {"check": check, "message": message}


# ---------------------------------------------------------------- limits


def available_memory_bytes() -> float | None:
    """MemAvailable from /proc/meminfo (Linux), else physical memory, else None (unknown)."""
    try:
        with open("/proc/meminfo") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def check_fovea(fovea_px, upscale: str) -> float | None:
    """The deep-fovea threshold: a positive finite number of native pixels, and only with an upscaler."""
    if fovea_px is None:
        return None
    try:
        value = float(fovea_px)
    except (TypeError, ValueError):
        value = float("nan")
    if not (math.isfinite(value) and value > 0):
        raise HawkStereoError(f"--fovea must be a positive number of pixels, got {fovea_px!r}")
    if upscale == "none":
        raise HawkStereoError(
            "--fovea needs --upscale (the deep fovea matches the upscaled pair); "
            "add e.g. --upscale bicubic or drop --fovea"
        )
    from hawkstereo.stereo.classic import COMMON

    high = next(s.high for s in COMMON if s.name == "num_disparities")
    if value + 4 > high:
        raise HawkStereoError(
            f"--fovea {value:g} px is too large: the deep fovea searches fovea + 4 px, more than the matchers' "
            f"{high:g} px; use a far-field threshold below {high - 4:g} px (typically 5-20)"
        )
    return value


def check_limits(
    shape: tuple[int, int],
    calib: StereoCalibration,
    upscale: str,
    match_fn,
    params: dict | None,
    fovea_px: float | None,
    max_megapixels: float | None = DEFAULT_MAX_MEGAPIXELS,
    memory_limit_bytes: float | None = None,
) -> dict:
    """Refuse, before any stage runs, a pair the chosen stages cannot take; return the estimate.

    ``upscale`` "none" matches the native grid, any other upscaler the x2 grid (the upscaler contract).
    """
    h, w = shape
    if h < MIN_SIDE or w < MIN_SIDE:
        raise HawkStereoError(f"the images are {w}x{h} px; hawkstereo needs at least {MIN_SIDE}x{MIN_SIDE} px")
    eta = 1.0 if upscale == "none" else 2.0
    fine_pixels = h * w * eta * eta
    matched = f"{w}x{h} px ({h * w / 1e6:.1f} MP)" + (
        f", {fine_pixels / 1e6:.1f} MP per view after the x2 --upscale" if eta != 1.0 else ""
    )
    if max_megapixels is not None and fine_pixels > max_megapixels * 1e6:
        raise HawkStereoError(
            f"the pair is {matched}, more than --max-megapixels {max_megapixels:g}; downscale the images"
            + (", drop --upscale" if eta != 1.0 else "")
            + " or raise --max-megapixels"
        )
    family = getattr(match_fn, "limits_family", None)
    if family is not None and fine_pixels > OPENCV_MAX_PIXELS:
        raise HawkStereoError(
            f"the pair is {matched}; OpenCV's matchers fail past {OPENCV_MAX_PIXELS / 1e6:.0f} MP per view "
            "(its speckle filter overflows); downscale the images"
        )
    estimate = PIPELINE_BYTES_PER_PIXEL * h * w + (FINE_BYTES_PER_PIXEL * fine_pixels if eta != 1.0 else 0.0)
    if family is not None:
        from hawkstereo.stereo.classic import matcher_limits

        grids = [(eta, params)]
        if fovea_px is not None and eta != 1.0:  # native full range, then the fine grid's small range
            deep = {k: v for k, v in (params or {}).items() if k not in ("num_disparities", "min_disparity")}
            grids = [(1.0, params), (eta, {**deep, "num_disparities": fovea_px + 4.0})]
        need_bytes = 0.0
        for grid_eta, grid_params in grids:
            grid_shape = (int(round(h * grid_eta)), int(round(w * grid_eta)))
            calib_g = calib.scaled(grid_eta) if grid_eta != 1.0 else calib
            need = matcher_limits(family, grid_shape, grid_params, calib_g, grid_eta)
            if grid_shape[1] < need["min_width"] or grid_shape[0] < need["min_height"]:
                native_w = math.ceil(need["min_width"] / grid_eta)
                native_h = math.ceil(need["min_height"] / grid_eta)
                raise HawkStereoError(
                    f"the images ({w}x{h} px) are too small for this matcher: {need['num_disparities']} "
                    f"disparities and a {need['block_size']} px window need at least {native_w}x{native_h} px; "
                    "use larger images or a smaller disparity range (--param num_disparities=N, or the "
                    "calibration's ndisp/vmax)"
                )
            need_bytes = max(need_bytes, need["bytes"])
        estimate += need_bytes
    limit = memory_limit_bytes if memory_limit_bytes is not None else _default_memory_limit()
    if limit is not None and estimate > limit:
        raise HawkStereoError(
            f"the pair is {matched} and needs about {estimate / 1e9:.1f} GB of memory, more than the "
            f"{limit / 1e9:.1f} GB available; downscale the images, narrow the disparity range"
            + (" or use sgbm instead of an HH mode" if family == "hh" else "")
        )
    return {"estimated_bytes": estimate, "matched_pixels": fine_pixels}


def _default_memory_limit() -> float | None:
    available = available_memory_bytes()
    return None if available is None else 0.9 * available


# ---------------------------------------------------------------- degenerate input


def local_std(view: np.ndarray, window: int) -> np.ndarray:
    """Standard deviation of grey values in a window around each pixel (box filters)."""
    f = view.astype(np.float32)
    mean = cv2.boxFilter(f, cv2.CV_32F, (window, window), borderType=cv2.BORDER_REFLECT)
    mean_sq = cv2.boxFilter(f * f, cv2.CV_32F, (window, window), borderType=cv2.BORDER_REFLECT)
    return np.sqrt(np.maximum(mean_sq - mean * mean, 0.0))


def textureless(view: np.ndarray, window: int = TEXTURE_WINDOW, min_std: float = TEXTURE_MIN_STD) -> np.ndarray:
    """True where the view has (almost) no texture: no matcher can find a disparity there.

    On Motorcycle this marks 0.02 % of the pixels (SGBM bad-3 +0.02 points), on the other real GT pairs
    none; on an all-black or all-white view, every pixel.
    """
    return local_std(view, window) < min_std


def agreement(
    left: np.ndarray,
    right: np.ndarray,
    disparity: np.ndarray,
    window: int = AGREEMENT_WINDOW,
    min_zncc: float = AGREEMENT_MIN_ZNCC,
    half: bool = True,
) -> float:
    """Fraction of valid pixels whose window in the left view correlates (ZNCC > ``min_zncc``) with the
    right view shifted by the disparity; NaN when no pixel is valid. Gain and offset do not matter.

    ``half``: on copies at half the resolution (views averaged 2x2, the disparity as the deep fovea maps its
    fine grid to the native one, the window halved), a quarter of the work; `hawkstereo bench verify`
    (docs/verify.md) measures both on every real pair, as given and swapped, and on noise."""
    if half and min(disparity.shape) >= 4 * window:
        h2, w2 = disparity.shape[0] // 2, disparity.shape[1] // 2
        left, right = (cv2.resize(v[: 2 * h2, : 2 * w2], (w2, h2), interpolation=cv2.INTER_AREA) for v in (left, right))
        disparity = Disparity(np.asarray(disparity[: 2 * h2, : 2 * w2], np.float32), 2.0).to_native().values
        window = window // 2 | 1
    valid = np.isfinite(disparity)
    if not valid.any():
        return float("nan")
    h, w = disparity.shape
    map_x = (np.arange(w, dtype=np.float32)[None, :] - np.nan_to_num(disparity, nan=0.0)).astype(np.float32)
    map_y = np.repeat(np.arange(h, dtype=np.float32)[:, None], w, axis=1)
    warped = cv2.remap(right.astype(np.float32), map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    a = left.astype(np.float32)

    def box(x):
        return cv2.boxFilter(x, cv2.CV_32F, (window, window))

    ma, mb = box(a), box(warped)
    cov = box(a * warped) - ma * mb
    var = (box(a * a) - ma * ma) * (box(warped * warped) - mb * mb)
    zncc = cov / np.sqrt(np.maximum(var, 1e-6))
    return float((zncc[valid] > min_zncc).mean())


def view_warnings(left: np.ndarray, right: np.ndarray, calib: StereoCalibration) -> list[dict]:
    """Identical or swapped views (grey uint8, native grid): warnings, not errors."""
    diff = float(cv2.absdiff(left, right).mean())
    if diff < IDENTICAL_MAX_MEAN_DIFF:
        return [
            warning(
                "identical-views",
                f"the left and right views are (nearly) identical (mean difference "
                f"{diff:.2f} grey levels): there is no parallax, so no depth; pass two views of the rig",
            )
        ]
    swapped = swap_fraction(left, right, calib)
    if swapped is not None and swapped > SWAP_MIN_FRACTION:
        return [
            warning(
                "swapped-views",
                f"the views look swapped: {100 * swapped:.0f} % of the disparities "
                "matched on a downscaled copy are negative; pass the left view first",
            )
        ]
    if swapped is not None and swapped > MISMATCH_MIN_FRACTION:
        # one scene seen at one time gives disparities of one sign; these point both ways
        return [
            warning(
                "mismatched-views",
                f"the views may not show one scene at one time: {100 * swapped:.0f} % of the disparities matched "
                "on a downscaled copy point the wrong way (real pairs: under 6 %); check that the files belong "
                "together and the cameras are synchronised, or that neither view is badly over-exposed",
            )
        ]
    return []


def swap_fraction(
    left: np.ndarray, right: np.ndarray, calib: StereoCalibration, width: int = SWAP_CHECK_WIDTH
) -> float | None:
    """Share of clearly negative disparities (right-of-left matches) among clearly non-zero ones,
    from SGBM over [-R, R) on a copy at most ``width`` px wide; None when it cannot tell.

    Both copies are histogram-equalised first: a view exposed 2.5x brighter (clipped) otherwise gave up to 0.76
    and a false "swapped" (docs/verify.md has the ranges of every kind of pair).
    """
    h, w = left.shape
    scale = min(1.0, width / w)
    if scale < 1.0:
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        left = cv2.resize(left, size, interpolation=cv2.INTER_AREA)
        right = cv2.resize(right, size, interpolation=cv2.INTER_AREA)
    left, right = cv2.equalizeHist(left), cv2.equalizeHist(right)
    max_d = (calib.max_disparity or w / 8.0) * scale
    r = 16 * math.ceil(max(16.0, max_d) / 16.0)
    if left.shape[1] < 2 * r + 16 or left.shape[0] < 16:
        return None
    sgbm = cv2.StereoSGBM_create(
        minDisparity=-r,
        numDisparities=2 * r,
        blockSize=5,
        P1=8 * 25,
        P2=32 * 25,
        disp12MaxDiff=1,
        uniquenessRatio=10,
        speckleWindowSize=50,
        speckleRange=2,
    )
    disp = sgbm.compute(left, right).astype(np.float32) / 16.0
    valid = disp >= -r
    valid[:, : 2 * r] = False  # columns OpenCV cannot search
    positive, negative = int((disp[valid] > 0.5).sum()), int((disp[valid] < -0.5).sum())
    if positive + negative < 0.02 * valid.size:
        return None
    return negative / (positive + negative)
