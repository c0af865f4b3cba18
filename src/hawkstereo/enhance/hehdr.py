"""HEHDR: adaptive HDR before stereo matching.

Two enhancers, both ``fn(left uint8 HxW, right uint8 HxW, **params) -> (left, right)``:

- ``hehdr_paper``: the paper's illumination-reflectance method as rebuilt in
  the project brief (``../shared/docs/method.md``, section 4), every constant a parameter.
- ``hehdr`` (registry name ``hehdr``): the variant that actually stabilises matching; design and
  measurements in ``docs/hehdr.md``.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from hawkstereo.errors import HawkStereoError
from hawkstereo.imageio import to_uint8


def _check_pair(left: np.ndarray, right: np.ndarray) -> None:
    for name, view in (("left", left), ("right", right)):
        if not isinstance(view, np.ndarray) or view.dtype != np.uint8 or view.ndim != 2:
            raise HawkStereoError(
                f"HEHDR takes grey uint8 HxW views; {name} is "
                f"{getattr(view, 'dtype', type(view))} {getattr(view, 'shape', '')}"
            )


def _nor(x: np.ndarray, lo: float | None = None, hi: float | None = None) -> np.ndarray:
    """Min-max normalisation to [0, 1] (bounds given, or those of ``x``)."""
    lo = float(x.min()) if lo is None else lo
    hi = float(x.max()) if hi is None else hi
    if hi - lo < 1e-12:
        return np.zeros_like(x)
    return np.clip((x - lo) / (hi - lo), 0.0, 1.0)



# ----------------------------------------------------------------------------- the paper's form


def tanh_kernel(i: np.ndarray, alpha: float) -> np.ndarray:
    """``h(I) = tanh(alpha I) / tanh(alpha)``: h(0) = 0, h(1) = 1, mid-tones raised most (alpha > 0)."""
    if abs(alpha) < 1e-6:
        return np.asarray(i, dtype=np.float32).copy()
    return (np.tanh(alpha * i) / np.tanh(alpha)).astype(np.float32)


def reflectance_gamma(r_n: np.ndarray, illum: np.ndarray, mean_i: float, delta: float) -> np.ndarray:
    """2-D gamma of Liu et al. 2016 on the normalised reflectance, where the illumination is above
    its mean: ``R' = R_n ** (delta ** ((meanI - I) / meanI))``. With ``delta < 1`` the exponent is
    above 1 there, so bright (over-exposed) reflectance is lowered; elsewhere ``R' = R_n``."""
    mean_i = max(float(mean_i), 1e-6)
    exponent = np.power(np.float32(delta), (mean_i - illum) / mean_i).astype(np.float32)
    over = illum > mean_i
    out = r_n.copy()
    out[over] = np.power(r_n[over], exponent[over])
    return out


def _paper_decompose(s: np.ndarray, sigma: float, eps: float):
    illum = cv2.GaussianBlur(s, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
    refl = s / (illum + eps)
    return illum, refl


def hehdr_paper(
    left: np.ndarray,
    right: np.ndarray,
    *,
    sigma: float | None = None,
    sigma_frac: float = 0.047,
    delta: float = 0.5,
    beta: float = 1.0,
    threshold: float = 0.5,
    eps: float = 1e-3,
    stats: str = "per_image",
    illum_region: str = "under",
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's HEHDR as rebuilt in method.md section 4 (literal form).

    1. ``S`` in [0, 1]; illumination ``I = Gaussian_sigma(S)`` (``sigma`` in px, default
       ``sigma_frac * width``: 30 px at 640 px), reflectance ``R = S / (I + eps)``.
    2. Over-exposed areas (``I > meanI``): ``R' = R_n ** (delta ** ((meanI - I) / meanI))``,
       ``R_n = Nor(R)``; elsewhere ``R' = R_n``.
    3. Under-exposed image (``meanI < threshold``): ``alpha = beta (threshold - meanI) / threshold``,
       ``h(I) = tanh(alpha I) / tanh(alpha)`` on the areas ``I <= meanI`` (``illum_region="under"``)
       or on all of ``I`` (``"all"``); ``I' = Nor(h(I))``. When ``meanI >= threshold``, ``I' = Nor(I)``.
    4. Output ``Nor(I' R')``.

    ``stats="per_image"``: meanI and the min-max bounds of each view are its own;
    ``"shared"``: both views use the statistics of the two views together.
    """
    _check_pair(left, right)
    if stats not in ("per_image", "shared"):
        raise HawkStereoError(f"hehdr-paper: stats must be 'per_image' or 'shared', got {stats!r}")
    if illum_region not in ("under", "all"):
        raise HawkStereoError(f"hehdr-paper: illum_region must be 'under' or 'all', got {illum_region!r}")
    views = [v.astype(np.float32) / 255.0 for v in (left, right)]
    sig = float(sigma) if sigma is not None else max(sigma_frac * left.shape[1], 0.5)
    parts = [_paper_decompose(s, sig, eps) for s in views]

    def bounds(arrays):
        return float(min(a.min() for a in arrays)), float(max(a.max() for a in arrays))

    if stats == "shared":
        mean_all = float(np.mean([p[0].mean() for p in parts]))
        r_lo, r_hi = bounds([p[1] for p in parts])
        means = [mean_all, mean_all]
        r_bounds = [(r_lo, r_hi)] * 2
    else:
        means = [float(p[0].mean()) for p in parts]
        r_bounds = [(float(p[1].min()), float(p[1].max())) for p in parts]

    products = []
    for (illum, refl), mean_i, (r_lo, r_hi) in zip(parts, means, r_bounds):
        r_n = _nor(refl, r_lo, r_hi)
        r_adj = reflectance_gamma(r_n, illum, mean_i, delta)
        if mean_i < threshold and beta > 0:
            alpha = beta * (threshold - mean_i) / threshold
            lifted = tanh_kernel(illum, alpha)
            i_adj = np.where(illum <= mean_i, lifted, illum) if illum_region == "under" else lifted
        else:
            i_adj = illum
        products.append((i_adj, r_adj))

    if stats == "shared":
        i_lo, i_hi = bounds([p[0] for p in products])
        products = [(_nor(i, i_lo, i_hi), r) for i, r in products]
        outs = [i * r for i, r in products]
        o_lo, o_hi = bounds(outs)
        return tuple(to_uint8(_nor(o, o_lo, o_hi)) for o in outs)  # type: ignore[return-value]
    outs = [_nor(_nor(i) * r) for i, r in products]
    return to_uint8(outs[0]), to_uint8(outs[1])


# ----------------------------------------------------------------------------- the improved form

@functools.lru_cache(maxsize=8)
def _log_lut(offset: float) -> np.ndarray:
    return np.log(np.arange(256, dtype=np.float64) + offset).astype(np.float32)


def fast_guided_filter(image: np.ndarray, radius: int, eps: float, subsample: int = 4) -> np.ndarray:
    """Self-guided edge-preserving smoothing (He & Sun 2015's fast guided filter).

    The linear coefficients ``a, b`` of the guided filter (He et al. 2013) are computed on a
    ``subsample``-times smaller copy, box-averaged, upsampled, and applied at full resolution,
    so edges stay as sharp as in the full image: ``q = a I + b``.
    """
    h, w = image.shape
    s = max(1, int(subsample))
    hs, ws = max(1, h // s), max(1, w // s)
    small = cv2.resize(image, (ws, hs), interpolation=cv2.INTER_AREA) if s > 1 else image
    r = max(1, int(round(radius / s)))
    ksize = (2 * r + 1, 2 * r + 1)

    def box(x):
        return cv2.boxFilter(x, -1, ksize, borderType=cv2.BORDER_REFLECT)

    mean = box(small)
    var = box(cv2.multiply(small, small)) - cv2.multiply(mean, mean)
    a = var / (var + np.float32(eps))
    b = mean - a * mean
    a, b = box(a), box(b)
    if s > 1:
        a = cv2.resize(a, (w, h), interpolation=cv2.INTER_LINEAR)
        b = cv2.resize(b, (w, h), interpolation=cv2.INTER_LINEAR)
    return cv2.add(cv2.multiply(a, image), b)


def _normal_quantiles(p: np.ndarray) -> np.ndarray:
    from statistics import NormalDist

    nd = NormalDist()
    return np.array([nd.inv_cdf(float(q)) for q in p], dtype=np.float64)


def _tone_map(x: np.ndarray, tone: str, knots: int, sd: float, tail: float, sample_step: int = 1,
              bins: int = 16384) -> np.ndarray:
    """Robust per-view normalisation of ``x`` onto one fixed target, returned as uint8.

    ``x`` is quantised into ``bins`` levels over its range; its histogram gives the quantiles.
    ``gauss``/``uniform``: piecewise-linear map through ``knots`` quantiles of ``x`` (from ``tail``
    to ``100 - tail`` percent) onto the same quantiles of the target (normal with mean 128 and
    standard deviation ``sd``, or uniform on [0, 255]): histogram specification with a smooth,
    monotone curve, constant beyond the outer knots (the tails clip). ``linear``: the
    1st-99th percentile span mapped linearly onto 128 +- 2.33 sd.
    """
    idx = cv2.normalize(x, None, 0, bins - 1, cv2.NORM_MINMAX, dtype=cv2.CV_16U)
    sample = idx[::sample_step, ::sample_step] if sample_step > 1 else idx
    hist = cv2.calcHist([sample], [0], None, [bins], [0, bins]).ravel().astype(np.float64)
    if np.count_nonzero(hist) < 2:
        return np.full(x.shape, 128, np.uint8)
    cdf = np.cumsum(hist)
    cdf /= cdf[-1]
    levels = np.arange(bins, dtype=np.float64) + 0.5  # bin centres

    def quantiles(p):  # p in percent -> positions in bin units
        return np.interp(np.asarray(p) / 100.0, np.concatenate([[0.0], cdf]), np.arange(bins + 1, dtype=np.float64))

    if tone == "linear":
        lo, mid, hi = quantiles([1.0, 50.0, 99.0])
        curve = 128.0 + sd * 4.653 * (levels - mid) / max(hi - lo, 1e-9)
    else:
        p = np.linspace(tail, 100.0 - tail, knots)
        q = np.maximum.accumulate(quantiles(p) + np.arange(knots) * 1e-7)
        if tone == "gauss":
            target = 128.0 + sd * _normal_quantiles(p / 100.0)
        elif tone == "uniform":
            target = p / 100.0 * 255.0
        else:
            raise HawkStereoError(f"hehdr: tone must be 'gauss', 'uniform' or 'linear', got {tone!r}")
        curve = np.interp(levels, q, target)
    lut = np.clip(curve + 0.5, 0, 255).astype(np.uint8)
    return np.take(lut, idx)


def match_clipping(left: np.ndarray, right: np.ndarray, high: int = 254, low: int = 1,
                   min_frac: float = 0.005) -> tuple[np.ndarray, np.ndarray]:
    """Make both views clip the same fraction of pixels at white (and at black).

    A view that saturates a fraction ``f`` of its pixels has lost the texture there; the other
    view still has it, and high-contrast texture against a flat patch is the costliest mismatch
    for a matcher. Where one view clips at least ``min_frac`` more than the other, the other is
    clipped at its own ``1 - f`` quantile, so both views are flat in the same places (the scene
    parts are the same, their ranks in each view agree). Views are never changed when neither
    clips; new arrays are returned, inputs untouched.
    """
    views = [left, right]
    for side in ("high", "low"):
        fracs = [float(np.mean(v >= high)) if side == "high" else float(np.mean(v <= low)) for v in views]
        f = max(fracs)
        if f < min_frac:
            continue
        out = []
        for v, fv in zip(views, fracs):
            if f - fv < min_frac:
                out.append(v)
            elif side == "high":
                t = np.uint8(np.clip(np.percentile(v, 100.0 * (1.0 - f)), 0, 255))
                out.append(np.minimum(v, t))
            else:
                t = np.uint8(np.clip(np.percentile(v, 100.0 * f), 0, 255))
                out.append(np.maximum(v, t))
        views = out
    return views[0], views[1]


def hehdr_view(
    view: np.ndarray,
    *,
    alpha: float = 0.5,
    illum: str = "guided",
    radius: float | None = None,
    radius_frac: float = 1.0 / 12.0,
    eps: float = 0.01,
    sigma: float | None = None,
    domain: str = "log",
    log_offset: float = 4.0,
    tone: str = "gauss",
    sd: float = 60.0,
    knots: int = 17,
    tail: float = 0.5,
    sample_step: int = 2,
    keep_clipped: bool = True,
    clip_frac: float = 0.005,
) -> np.ndarray:
    """One view of `hehdr`: its own illumination, taken out partly, then robust tone normalisation."""
    if domain == "log":
        s = cv2.LUT(view, _log_lut(float(log_offset)))
    elif domain == "linear":
        s = view.astype(np.float32) * np.float32(1.0 / 255.0)
    else:
        raise HawkStereoError(f"hehdr: domain must be 'log' or 'linear', got {domain!r}")
    if alpha and illum != "none":
        width = view.shape[1]
        if illum == "guided":
            rad = float(radius) if radius is not None else max(2.0, radius_frac * width)
            # eps is given for the log domain (natural-log units squared); rescale for linear.
            e = eps if domain == "log" else eps * 0.02
            light = fast_guided_filter(s, int(round(rad)), e)
        elif illum == "gaussian":
            sig = float(sigma) if sigma is not None else 0.047 * width
            light = cv2.GaussianBlur(s, (0, 0), sig, borderType=cv2.BORDER_REFLECT)
        else:
            raise HawkStereoError(f"hehdr: illum must be 'guided', 'gaussian' or 'none', got {illum!r}")
        x = cv2.addWeighted(s, 1.0, light, -float(alpha), 0.0)
        if keep_clipped:
            # Clipped pixels carry no texture: keep them one flat level at the top (bottom),
            # rather than letting the illumination estimate paint a gradient into them.
            vmin, vmax, _, _ = cv2.minMaxLoc(view)
            hist = cv2.calcHist([view], [0], None, [256], [0, 256]).ravel()
            for level, top in ((int(vmax), True), (int(vmin), False)):
                frac = float(hist[level]) / view.size
                if clip_frac <= frac < 1.0:
                    clipped = view == level
                    lo, hi, _, _ = cv2.minMaxLoc(x, mask=np.logical_not(clipped).view(np.uint8))
                    x[clipped] = hi if top else lo
        s = x
    return _tone_map(s, tone, int(knots), float(sd), float(tail), int(sample_step))


def hehdr(left: np.ndarray, right: np.ndarray, *, clip_match: bool = True, **view_params) -> tuple[np.ndarray, np.ndarray]:
    """HEHDR, improved: each view adapts to its own illumination (design and numbers: docs/hehdr.md).

    1. ``clip_match``: both views clip the same fraction of pixels (`match_clipping`).
    2. Per view, in the log domain ``s = log(v + log_offset)`` (v in 0..255; ``domain="linear"``
       uses v / 255): illumination ``L`` = edge-preserving self-guided filter of ``s`` (radius
       ``radius`` px, default ``radius_frac`` x width; ``eps`` in log units squared;
       ``illum="gaussian"``: one Gaussian of ``sigma`` px, default 0.047 x width, as in the paper;
       ``illum="none"``: no illumination step), and ``x = s - alpha L``: the illumination is
       compressed (alpha = 1 would remove it).
    3. ``keep_clipped``: pixels at the view's extreme value (at least ``clip_frac`` of the view)
       become one flat level above (below) all others.
    4. Per view, robust tone normalisation of ``x`` onto one fixed target for both views
       (``tone="gauss"``: normal, mean 128, sd ``sd``, via ``knots`` quantiles from ``tail`` % to
       ``100 - tail`` %; ``"uniform"``; ``"linear"``), which matches the two views' statistics
       without either seeing the other.

    ``view_params`` are the keyword parameters of `hehdr_view` (defaults there), applied to each view.
    Inputs are never modified; returns two new uint8 arrays of the input shape.
    """
    _check_pair(left, right)
    if left.shape != right.shape:
        raise HawkStereoError(f"hehdr: views differ in size {left.shape} vs {right.shape}")
    a, b = match_clipping(left, right) if clip_match else (left, right)
    return hehdr_view(a, **view_params), hehdr_view(b, **view_params)
