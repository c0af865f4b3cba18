"""Composition of the stages by name: enhance -> upscale -> match -> native grid -> depth."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from hawkstereo import checks
from hawkstereo.calib import StereoCalibration
from hawkstereo.enhance import ENHANCERS
from hawkstereo.errors import HawkStereoError
from hawkstereo.imageio import to_grey, to_uint8
from hawkstereo.stereo import MATCHERS
from hawkstereo.types import Disparity
from hawkstereo.upscale import UPSCALERS


@dataclass
class PipelineResult:
    disparity: Disparity  # native grid
    disparity_fine: Disparity  # the grid matching ran on
    depth_m: np.ndarray  # native grid, float32 metres, NaN invalid
    calib: StereoCalibration  # native
    timings_s: dict = field(default_factory=dict)
    config: dict = field(default_factory=dict)
    # Degenerate input found by the checks ({"check": name, "message": text}); docs/reliability.md
    warnings: list = field(default_factory=list)


def prepare_pair(left: np.ndarray, right: np.ndarray, calib: StereoCalibration | None = None):
    """Grey uint8 views of one size, matching the calibration's image size when it has one."""
    left, right = to_uint8(to_grey(np.asarray(left))), to_uint8(to_grey(np.asarray(right)))
    if left.ndim != 2 or right.ndim != 2 or left.size == 0 or right.size == 0:
        raise HawkStereoError(f"expected two grey or colour images, got arrays of shape {left.shape} and {right.shape}")
    if left.shape != right.shape:
        raise HawkStereoError(
            f"left and right views differ in size ({left.shape[1]}x{left.shape[0]} vs "
            f"{right.shape[1]}x{right.shape[0]}); pass a rectified pair of one size"
        )
    if calib is not None and calib.size and calib.size != (left.shape[1], left.shape[0]):
        raise HawkStereoError(
            f"calibration is for {calib.width}x{calib.height} images but the pair is "
            f"{left.shape[1]}x{left.shape[0]}; use the calibration of these images"
        )
    return left, right


def vertical_offset_px(left: np.ndarray, right: np.ndarray, max_features: int = 1500) -> tuple[float, int]:
    """Median |dy| of cross-checked ORB matches between the views, and the number of matches.

    A rectified pair has corresponding points on the same row, so the median is ~0 px.
    """
    orb = cv2.ORB_create(nfeatures=max_features)
    # Equalise first so an exposure difference between the views does not starve the matcher.
    kp1, des1 = orb.detectAndCompute(cv2.equalizeHist(left), None)
    kp2, des2 = orb.detectAndCompute(cv2.equalizeHist(right), None)
    if des1 is None or des2 is None:
        return 0.0, 0
    matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(des1, des2)
    matches = [m for m in matches if m.distance < 40]
    if len(matches) < 12:
        return 0.0, len(matches)
    dy = np.array([kp1[m.queryIdx].pt[1] - kp2[m.trainIdx].pt[1] for m in matches])
    return float(np.median(np.abs(dy))), len(matches)


def check_rectified(left: np.ndarray, right: np.ndarray, tolerance_px: float | None = None) -> None:
    tolerance = tolerance_px if tolerance_px is not None else max(2.0, 0.005 * left.shape[0])
    offset, n = vertical_offset_px(left, right)
    if n >= 12 and offset > tolerance:
        raise HawkStereoError(
            f"the pair does not look rectified: matched features are {offset:.1f} px apart vertically "
            f"(median of {n}, tolerance {tolerance:.1f} px); rectify it first (cv2.stereoRectify)"
        )


def run_pipeline(
    left: np.ndarray,
    right: np.ndarray,
    calib: StereoCalibration,
    *,
    enhance: str = "none",
    upscale: str = "none",
    matcher: str = "sgbm",
    matcher_params: dict | None = None,
    enhance_params: dict | None = None,
    check_rectification: bool = False,
    fovea_px: float | None = None,
    verify: bool = True,
    max_megapixels: float | None = checks.DEFAULT_MAX_MEGAPIXELS,
) -> PipelineResult:
    """Run one rectified pair through the named stages; every stage is timed.

    ``fovea_px``: with an upscaler, match at the fine grid only where the native match finds
    disparities at most this large (the far field, where resolution pays) and keep the native
    match elsewhere; see `_foveated_match`.

    Before any stage runs, the pair is checked against what the stages can take (`checks.check_limits`:
    smallest size, ``max_megapixels`` matched per view, memory). After matching, pixels without texture
    are invalid for every matcher; with ``verify`` a disparity map the views do not agree with is
    dropped and identical or swapped views are reported in ``warnings`` (docs/reliability.md).
    """
    left, right = prepare_pair(left, right, calib)
    if calib.max_disparity is not None and calib.max_disparity > left.shape[1]:
        raise HawkStereoError(
            f"the calibration's largest disparity (vmax/ndisp) {calib.max_disparity:g} px exceeds the image width "
            f"{left.shape[1]} px; fix the calibration's disparity range or use the images it belongs to")
    if calib.size is None:
        calib = calib.with_image_size(left.shape[1], left.shape[0])
    fovea_px = checks.check_fovea(fovea_px, upscale)
    timings = {}

    def timed(stage, fn, *args, **kwargs):
        start = time.perf_counter()
        result = fn(*args, **kwargs)
        timings[stage] = time.perf_counter() - start
        return result

    enhance_fn, upscale_fn, match_fn = ENHANCERS.get(enhance), UPSCALERS.get(upscale), MATCHERS.get(matcher)
    checks.check_limits(left.shape, calib, upscale, match_fn, matcher_params, fovea_px, max_megapixels)
    if check_rectification:
        timed("check", check_rectified, left, right)
    e_left, e_right = timed("enhance", enhance_fn, left, right, **(enhance_params or {}))
    u_left, u_right, eta = timed("upscale", upscale_fn, e_left, e_right)
    fine_calib = calib.scaled(eta) if eta != 1.0 else calib
    if fovea_px is not None and eta != 1.0:
        fine, native = timed("match", _foveated_match, match_fn, (e_left, e_right), (u_left, u_right), calib,
                             fine_calib, eta, matcher_params, fovea_px)
    else:
        values = timed("match", match_fn, u_left, u_right, calib=fine_calib, eta=eta, params=matcher_params)
        values = np.asarray(values, dtype=np.float32)
        if values.shape != u_left.shape:
            raise HawkStereoError(f"matcher '{matcher}' returned a {values.shape} map for {u_left.shape} views")
        fine = Disparity(values, eta)
        native = fine.to_native(left.shape)
    start = time.perf_counter()
    fine, native, warnings = _checked(left, right, calib, fine, native, verify)
    timings["verify"] = time.perf_counter() - start
    depth = calib.depth_from_disparity(native.values)
    timings["total"] = sum(timings.values())
    config = {"enhance": enhance, "upscale": upscale, "matcher": matcher, "matcher_params": matcher_params or {},
              "fovea_px": fovea_px}
    return PipelineResult(native, fine, depth, calib, timings, config, warnings)


def _checked(left, right, calib, fine: Disparity, native: Disparity, verify: bool):
    """Invalidate what no matcher can know (textureless pixels, a map the views disagree with); warn."""
    warnings = []
    flat = checks.textureless(left)
    keep = ~flat
    if flat.mean() > 0.5:
        warnings.append(checks.warning("textureless", f"{100 * flat.mean():.0f} % of the left view has no texture "
                                       "(flat, black or saturated); those pixels get no depth"))
    if verify:
        warnings += checks.view_warnings(left, right, calib)
        agree = checks.agreement(left, right, np.where(keep, native.values, np.nan))
        if agree < checks.AGREEMENT_MIN_FRACTION:
            keep[:] = False
            warnings.append(checks.warning(
                "views-disagree", f"the views do not match under the computed disparities (only {100 * agree:.0f} % "
                "of the pixels correlate): the pair is not a stereo pair of one scene (noise, unrelated or "
                "swapped views); no depth is reported"))
    if not keep.all():
        native = Disparity(np.where(keep, native.values, np.nan).astype(np.float32), native.eta)
        if fine.eta == 1.0:
            fine = native
        else:
            fine_keep = cv2.resize(keep.astype(np.uint8), (fine.shape[1], fine.shape[0]),
                                   interpolation=cv2.INTER_NEAREST).astype(bool)
            fine = Disparity(np.where(fine_keep, fine.values, np.nan).astype(np.float32), fine.eta)
    if native.density == 0 and not any(w["check"] == "views-disagree" for w in warnings):
        warnings.append(checks.warning("no-disparity", "no pixel got a disparity: the result is empty"))
    return fine, native, warnings


def _foveated_match(match_fn, native_pair, fine_pair, calib, fine_calib, eta, params, fovea_px):
    """The hawk's two foveae: a shallow one at native resolution over the whole range, a deep one
    at the fine grid searched only over the far field's small disparities.

    Upscaling costs eta^2 more pixels and eta more disparities everywhere, but buys precision
    only where disparities are small (method.md section 5). Here the fine grid searches
    ``[0, eta * (fovea_px + 4)]`` only, and its result replaces the native one on pixels the
    native match put in the far field (disparity <= fovea_px).
    """
    coarse = np.asarray(match_fn(*native_pair, calib=calib, eta=1.0, params=params), np.float32)
    deep_params = {k: v for k, v in (params or {}).items() if k not in ("num_disparities", "min_disparity")}
    deep_params["num_disparities"] = fovea_px + 4.0
    deep = np.asarray(match_fn(*fine_pair, calib=fine_calib, eta=eta, params=deep_params), np.float32)
    fine = Disparity(deep, eta)
    deep_native = fine.to_native(coarse.shape).values
    far = np.isfinite(coarse) & (coarse <= fovea_px) & np.isfinite(deep_native) & (deep_native <= fovea_px + 2)
    return fine, Disparity(np.where(far, deep_native, coarse).astype(np.float32), 1.0)
