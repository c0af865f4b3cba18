"""Multi-scale Retinex (MSR; Jobson, Rahman & Woodell 1997), a classic baseline for HEHDR.

Per view: ``R = sum_i w_i [log(S + 1) - log(G_sigma_i * (S + 1))]`` with equal weights and
the usual scales 15, 80, 250 px (given for a 640 px wide image and scaled with the width), then a
robust stretch of the ``low``-``high`` percentile range of ``R`` to 0..255 (the common
"gain/offset with clipping" output stage). Large Gaussians run on a down-sampled copy
(smoothing at sigma >= 4 px loses nothing at a quarter of the resolution), so MSR costs a few
milliseconds.
"""

from __future__ import annotations

import cv2
import numpy as np

from hawkstereo.errors import HawkStereoError

_LOG1P = np.log1p(np.arange(256, dtype=np.float64)).astype(np.float32)


def _blur(image: np.ndarray, sigma: float) -> np.ndarray:
    h, w = image.shape
    factor = int(max(1, min(8, sigma // 4)))
    if factor == 1:
        return cv2.GaussianBlur(image, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
    small = cv2.resize(image, (max(1, w // factor), max(1, h // factor)), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), sigma / factor, borderType=cv2.BORDER_REFLECT)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def msr_view(
    view: np.ndarray,
    *,
    sigmas=(15.0, 80.0, 250.0),
    reference_width: float = 640.0,
    low: float = 1.0,
    high: float = 99.0,
) -> np.ndarray:
    if not isinstance(view, np.ndarray) or view.dtype != np.uint8 or view.ndim != 2:
        raise HawkStereoError(f"retinex takes grey uint8 HxW views, got {getattr(view, 'dtype', type(view))}")
    log_s = cv2.LUT(view, _LOG1P)
    scale = view.shape[1] / float(reference_width)
    sigmas = [float(s) for s in sigmas]
    if not sigmas or min(sigmas) <= 0:
        raise HawkStereoError(f"retinex: sigmas must be positive, got {sigmas}")
    lin = cv2.LUT(view, (np.arange(256, dtype=np.float32) + 1.0))
    r = np.zeros(view.shape, np.float32)
    for sigma in sigmas:
        surround = _blur(lin, max(0.5, sigma * scale))
        r += log_s - np.log(surround)
    r /= len(sigmas)
    lo, hi = np.percentile(r[::2, ::2], [low, high])
    if hi - lo < 1e-9:
        return np.full(view.shape, 128, np.uint8)
    out = (r - np.float32(lo)) * np.float32(255.0 / (hi - lo))
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def msr(
    left: np.ndarray,
    right: np.ndarray,
    *,
    sigmas=(15.0, 80.0, 250.0),
    reference_width: float = 640.0,
    low: float = 1.0,
    high: float = 99.0,
):
    """Pair enhancer: MSR on each view on its own."""
    kw = dict(sigmas=sigmas, reference_width=reference_width, low=low, high=high)
    return msr_view(left, **kw), msr_view(right, **kw)
