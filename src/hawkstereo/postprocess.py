"""Disparity post-processing that DepthAI and RealSense users expect (``--postprocess``, issue 9 part 8).

Each works on the native-grid disparity (float32 px, NaN invalid), after matching and before the
reliability checks, depth and uncertainty (`hawkstereo.pipeline.run_pipeline`):

- ``none``: the matcher's map as it is (the default; docs/postprocess.md has the measurement);
- ``wls``: OpenCV's weighted-least-squares disparity filter (``cv2.ximgproc``), guided by the left view
  and the right view's disparity from ``createRightMatcher``; classic OpenCV matchers only (bm, sgbm,
  sgbm-3way, sgbm-hh, sgbm-hh4), since it needs the left matcher object and both views' x16 maps;
  its output is dense wherever the filter spreads a value;
- ``median``: a 5x5 median over the valid pixels of each window; invalid pixels stay invalid;
- ``fill``: row-wise hole filling as RealSense's "farthest from around": each invalid pixel takes the
  smaller disparity (the background) of the nearest valid pixels left and right of it in its row.

And one across frames, for a still rig (a hovering UAV, a robot stopped at a tree): `temporal_filter`,
RealSense's temporal filter without persistence, called frame after frame on the native disparity.
"""

from __future__ import annotations

import cv2
import numpy as np

from hawkstereo.errors import HawkStereoError

POSTPROCESSORS = ("none", "wls", "median", "fill")
TEMPORAL_ALPHA = 0.4  # RealSense's default: the weight of the newest frame
TEMPORAL_DELTA_PX = 1.0  # a larger change is an edge or motion: the newest frame's value is taken as it is
CLASSIC_MATCHERS = ("bm", "sgbm", "sgbm-3way", "sgbm-hh", "sgbm-hh4")
MEDIAN_KSIZE = 5
WLS_LAMBDA = 8000.0  # OpenCV's sample defaults
WLS_SIGMA_COLOR = 1.5


def check_name(name: str | None) -> str:
    name = "none" if name is None else name
    if name not in POSTPROCESSORS:
        raise HawkStereoError(f"unknown postprocess {name!r}; known: {', '.join(POSTPROCESSORS)}")
    return name


def check_supported(name: str, matcher: str) -> None:
    """Refuse, before any stage runs, a post-processor the matcher cannot feed."""
    if name == "wls" and matcher not in CLASSIC_MATCHERS:
        raise HawkStereoError(
            f"--postprocess wls needs a classic OpenCV matcher ({', '.join(CLASSIC_MATCHERS)}) for the right "
            f"view's disparity; matcher '{matcher}' has none: use --postprocess median or fill, or --matcher sgbm-3way"
        )


def median_valid(disp: np.ndarray, ksize: int = MEDIAN_KSIZE) -> np.ndarray:
    """Median of the valid pixels in each ``ksize`` window, at valid pixels; NaN stays NaN."""
    d = np.asarray(disp, np.float32)
    valid = np.isfinite(d)
    if not valid.any():
        return d.copy()
    filled = np.where(valid, d, 0).astype(np.float32)
    out = cv2.medianBlur(filled, ksize) if ksize in (3, 5) else filled
    n_valid = cv2.boxFilter(
        valid.astype(np.float32), -1, (ksize, ksize), normalize=False, borderType=cv2.BORDER_CONSTANT
    )
    partial = valid & (n_valid < ksize * ksize - 0.5)  # a window with invalid pixels (or the border)
    if ksize not in (3, 5):
        partial = valid
    if partial.any():
        r = ksize // 2
        padded = np.pad(np.where(valid, d, np.nan), r, constant_values=np.nan)
        windows = np.lib.stride_tricks.sliding_window_view(padded, (ksize, ksize))
        ys, xs = np.nonzero(partial)
        out[ys, xs] = np.nanmedian(windows[ys, xs].reshape(len(ys), -1), axis=1)
    out[~valid] = np.nan
    return out.astype(np.float32)


def fill_rows(disp: np.ndarray) -> np.ndarray:
    """Each invalid pixel gets the smaller (farther) of its row's nearest valid values left and right."""
    d = np.asarray(disp, np.float32)
    valid = np.isfinite(d)
    h, w = d.shape
    cols = np.arange(w)[None, :].repeat(h, 0)
    left_idx = np.maximum.accumulate(np.where(valid, cols, -1), axis=1)
    right_idx = np.minimum.accumulate(np.where(valid, cols, w)[:, ::-1], axis=1)[:, ::-1]
    rows = np.arange(h)[:, None].repeat(w, 1)
    left_val = np.where(left_idx >= 0, d[rows, np.clip(left_idx, 0, w - 1)], np.nan)
    right_val = np.where(right_idx < w, d[rows, np.clip(right_idx, 0, w - 1)], np.nan)
    out = np.fmin(left_val, right_val)  # fmin: NaN only where both sides have none
    out[valid] = d[valid]
    return out.astype(np.float32)


def wls(
    disp: np.ndarray,
    left: np.ndarray,
    right: np.ndarray,
    *,
    matcher: str,
    calib,
    params: dict | None = None,
    lam: float = WLS_LAMBDA,
    sigma_color: float = WLS_SIGMA_COLOR,
) -> np.ndarray:
    """OpenCV's WLS filter on ``disp`` (the left view's map on the grid of ``left``/``right``)."""
    from hawkstereo.stereo.classic import create_matcher

    check_supported("wls", matcher)
    if not hasattr(cv2, "ximgproc"):
        raise HawkStereoError("--postprocess wls needs cv2.ximgproc: pip install opencv-contrib-python-headless")
    d = np.asarray(disp, np.float32)
    if not np.isfinite(d).any():
        return d.copy()  # nothing to spread (e.g. the views disagree)
    left_matcher, min_disp = create_matcher(matcher, left, calib, 1.0, params)
    invalid16 = (min_disp - 1) * 16
    left16 = np.where(np.isfinite(d), np.round(d * 16), invalid16).astype(np.int16)
    right_matcher = cv2.ximgproc.createRightMatcher(left_matcher)
    right16 = right_matcher.compute(right, left)
    f = cv2.ximgproc.createDisparityWLSFilter(left_matcher)
    f.setLambda(lam)
    f.setSigmaColor(sigma_color)
    out16 = f.filter(left16, left, disparity_map_right=right16, right_view=right)
    out = out16.astype(np.float32) / 16.0
    out[out16 < min_disp * 16] = np.nan
    return out


def apply(
    name: str, disp: np.ndarray, left: np.ndarray, right: np.ndarray, *, matcher: str, calib, params: dict | None = None
) -> np.ndarray:
    """``name`` (`POSTPROCESSORS`) applied to ``disp``; ``left``/``right``: the views it was matched on."""
    name = check_name(name)
    if name == "none":
        return disp
    if name == "median":
        return median_valid(disp)
    if name == "fill":
        return fill_rows(disp)
    return wls(disp, left, right, matcher=matcher, calib=calib, params=params)


def temporal_filter(
    previous: np.ndarray | None, current: np.ndarray, alpha: float = TEMPORAL_ALPHA, delta_px: float = TEMPORAL_DELTA_PX
) -> np.ndarray:
    """One step of an exponential moving average over frames: ``alpha`` x current + (1 - alpha) x previous,
    where both are valid and differ by at most ``delta_px``; elsewhere the current value (NaN stays NaN, so
    no stale depth survives). Feed the result back as ``previous`` for the next frame; ``None`` starts.

    For a still rig only: a moving camera's pixels do not see the same surface twice (the map fuses those
    in 3D instead). Measured in the ranging benchmark (docs/ranging.md).
    """
    if not 0.0 < alpha <= 1.0:
        raise HawkStereoError(f"temporal filter alpha must be in (0, 1], got {alpha:g}")
    current = np.asarray(current, np.float32)
    if previous is None:
        return current.copy()
    if previous.shape != current.shape:
        raise HawkStereoError(f"temporal filter: frame of {current.shape} after {previous.shape}; one rig, one size")
    with np.errstate(invalid="ignore"):
        blend = np.isfinite(previous) & np.isfinite(current) & (np.abs(current - previous) <= delta_px)
    out = current.copy()
    out[blend] = alpha * current[blend] + (1.0 - alpha) * previous[blend]
    return out
