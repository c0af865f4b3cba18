"""HEHDR: adaptive HDR before stereo matching.

Two enhancers, both ``fn(left uint8 HxW, right uint8 HxW, **params) -> (left, right)``:

- ``hehdr_paper``: the paper's illumination-reflectance method as rebuilt in
  the project brief (``../shared/docs/method.md``, section 4), every constant a parameter.
- ``hehdr`` (registry name ``hehdr``): the variant that actually stabilises matching; design and
  measurements in ``docs/hehdr.md``. Its parameters are one validated `HehdrParams`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from hawkstereo.errors import HawkStereoError
from hawkstereo.imageio import to_uint8
from hawkstereo.params import check, positive, replace_checked

# The paper's illumination Gaussian, sigma as a fraction of the width: 30 px at 640 px (method.md section 4).
PAPER_SIGMA_FRAC = 0.047
# tone="linear" spreads the 1st-99th percentile span over this many sd: the span of a normal distribution
# between those percentiles, 2 x 2.3263 (2 * scipy.stats.norm.ppf(0.99) = 4.6527), so it meets the gauss target.
LINEAR_SPAN_SD = 4.653
# eps is set in log units^2. Local variances in the linear domain (v / 255) are those of the log domain times
# the squared slope ratio of the two maps, ((v + log_offset) / 255)^2: 0.02 is that ratio at grey level 32
# (log_offset 4), so the linear eps smooths the darks as the log eps does.
LINEAR_EPS_SCALE = 0.02


def check_grey_views(left: np.ndarray, right: np.ndarray) -> None:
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
    sigma_frac: float = PAPER_SIGMA_FRAC,
    delta: float = 0.5,
    beta: float = 1.0,
    threshold: float = 0.5,
    eps: float = 1e-3,
    stats: Literal["per_image", "shared"] = "per_image",
    illum_region: Literal["under", "all"] = "under",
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
    check_grey_views(left, right)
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


Illumination = Literal["guided", "gaussian", "none"]
Domain = Literal["log", "linear"]
ToneTarget = Literal["gauss", "uniform", "linear"]


# (field, test, what it must be): checked once, when the parameters are made
_RANGES = (
    ("alpha", lambda v: 0 <= v <= 1, "a fraction in [0, 1] (the share of the illumination taken out)"),
    ("radius", lambda v: v is None or positive(v), "None or a positive radius in px"),
    ("radius_frac", positive, "a positive fraction of the width"),
    ("eps", positive, "positive (log units squared)"),
    ("sigma", lambda v: v is None or positive(v), "None or a positive sigma in px"),
    ("log_offset", positive, "positive (log(v + log_offset) must be finite at v = 0)"),
    ("sd", positive, "a positive standard deviation in grey levels"),
    ("knots", lambda v: v >= 2, "at least 2"),
    ("tail", lambda v: 0 <= v < 50, "a percentage in [0, 50)"),
    ("sample_step", lambda v: v >= 1, "at least 1"),
    ("clip_frac", lambda v: 0 < v <= 1, "a fraction in (0, 1]"),
)


@dataclass(frozen=True)
class HehdrParams:
    """Parameters of `hehdr` (what each step does: `hehdr` and docs/hehdr.md), validated when made."""

    clip_match: bool = True  # both views clip the same fraction of pixels (`match_clipping`)
    alpha: float = 0.5  # share of the illumination taken out: x = s - alpha L
    illum: Illumination = "guided"  # illumination estimate: edge-preserving guided filter, one Gaussian, none
    radius: float | None = None  # guided-filter radius, px; None: radius_frac x width
    radius_frac: float = 1.0 / 12.0
    eps: float = 0.01  # guided-filter eps, log units squared (rescaled for the linear domain)
    sigma: float | None = None  # Gaussian illumination sigma, px; None: PAPER_SIGMA_FRAC x width
    domain: Domain = "log"  # s = log(v + log_offset), or v / 255
    log_offset: float = 4.0
    tone: ToneTarget = "gauss"  # tone-map target: normal, uniform (HE-like), or a linear stretch
    sd: float = 60.0  # target standard deviation, grey levels
    knots: int = 17  # quantiles of the tone curve
    tail: float = 0.5  # percent left out at each end of the tone curve (clipped)
    sample_step: int = 2  # histogram on every sample_step-th pixel in x and y
    keep_clipped: bool = True  # clipped pixels stay one flat level above (below) all others
    clip_frac: float = 0.005  # ... when at least this fraction of the view is clipped

    def __post_init__(self) -> None:
        check(self, "hehdr", _RANGES)

    @classmethod
    def resolve(cls, params: HehdrParams | None = None, overrides: dict | None = None) -> HehdrParams:
        """``params`` (default: the defaults) with the keyword ``overrides`` applied (and validated)."""
        base = cls() if params is None else params
        if not isinstance(base, cls):
            raise HawkStereoError(f"hehdr: params must be a HehdrParams, got {type(base).__name__}")
        return replace_checked(base, "hehdr", overrides) if overrides else base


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


@functools.lru_cache(maxsize=16)
def _knot_percents(knots: int, tail: float) -> np.ndarray:
    p = np.linspace(tail, 100.0 - tail, knots)
    p.flags.writeable = False  # shared by every call (cached)
    return p


@functools.lru_cache(maxsize=16)
def _normal_knots(knots: int, tail: float) -> np.ndarray:
    """Standard normal quantiles at the knot percentages (``scipy.stats.norm.ppf``)."""
    # The standard library's NormalDist.inv_cdf (Wichura's AS241) agrees with scipy's ndtri within 1.4e-15
    # (tests/test_library_equivalence.py); scipy.special's import was the first call's 0.25 s stall.
    from statistics import NormalDist

    z = np.array([NormalDist().inv_cdf(float(q)) for q in _knot_percents(knots, tail) / 100.0])
    z.flags.writeable = False
    return z


def _tone_map(
    x: np.ndarray, tone: ToneTarget, knots: int, sd: float, tail: float, sample_step: int = 1, bins: int = 16384
) -> np.ndarray:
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
        curve = 128.0 + sd * LINEAR_SPAN_SD * (levels - mid) / max(hi - lo, 1e-9)
    else:
        p = _knot_percents(knots, tail)
        # a tiny ramp keeps the knots strictly increasing where quantiles tie (np.interp needs that)
        q = np.maximum.accumulate(quantiles(p) + np.arange(knots) * 1e-7)
        target = 128.0 + sd * _normal_knots(knots, tail) if tone == "gauss" else p / 100.0 * 255.0
        curve = np.interp(levels, q, target)
    lut = np.clip(curve + 0.5, 0, 255).astype(np.uint8)
    return np.take(lut, idx)


def match_clipping(
    left: np.ndarray, right: np.ndarray, high: int = 254, low: int = 1, min_frac: float = 0.005
) -> tuple[np.ndarray, np.ndarray]:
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


def _to_domain(view: np.ndarray, p: HehdrParams) -> np.ndarray:
    if p.domain == "log":
        return cv2.LUT(view, _log_lut(float(p.log_offset)))
    return view.astype(np.float32) * np.float32(1.0 / 255.0)


def _illumination(s: np.ndarray, p: HehdrParams) -> np.ndarray:
    width = s.shape[1]
    if p.illum == "guided":
        rad = float(p.radius) if p.radius is not None else max(2.0, p.radius_frac * width)
        eps = p.eps if p.domain == "log" else p.eps * LINEAR_EPS_SCALE
        return fast_guided_filter(s, int(round(rad)), eps)
    sig = float(p.sigma) if p.sigma is not None else PAPER_SIGMA_FRAC * width
    return cv2.GaussianBlur(s, (0, 0), sig, borderType=cv2.BORDER_REFLECT)


def _flatten_clipped(view: np.ndarray, x: np.ndarray, clip_frac: float) -> None:
    """Clipped pixels carry no texture: keep them one flat level at the top (bottom) of ``x``, in place,
    rather than letting the illumination estimate paint a gradient into them."""
    vmin, vmax, _, _ = cv2.minMaxLoc(view)
    hist = cv2.calcHist([view], [0], None, [256], [0, 256]).ravel()
    for level, top in ((int(vmax), True), (int(vmin), False)):
        frac = float(hist[level]) / view.size
        if clip_frac <= frac < 1.0:
            clipped = view == level
            lo, hi, _, _ = cv2.minMaxLoc(x, mask=np.logical_not(clipped).view(np.uint8))
            x[clipped] = hi if top else lo


def hehdr_view(view: np.ndarray, params: HehdrParams | None = None) -> np.ndarray:
    """One view of `hehdr`: its own illumination, taken out partly, then robust tone normalisation."""
    p = HehdrParams() if params is None else params
    s = _to_domain(view, p)
    if p.alpha and p.illum != "none":
        s = cv2.addWeighted(s, 1.0, _illumination(s, p), -float(p.alpha), 0.0)
        if p.keep_clipped:
            _flatten_clipped(view, s, p.clip_frac)
    return _tone_map(s, p.tone, int(p.knots), float(p.sd), float(p.tail), int(p.sample_step))


def hehdr(
    left: np.ndarray, right: np.ndarray, params: HehdrParams | None = None, **overrides
) -> tuple[np.ndarray, np.ndarray]:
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

    ``params``: a `HehdrParams` (default: its defaults); keyword ``overrides`` replace its fields, so
    ``hehdr(l, r, alpha=1.0)`` and ``hehdr(l, r, HehdrParams(alpha=1.0))`` are the same call.
    Inputs are never modified; returns two new uint8 arrays of the input shape.
    """
    p = HehdrParams.resolve(params, overrides)
    check_grey_views(left, right)
    if left.shape != right.shape:
        raise HawkStereoError(f"hehdr: views differ in size {left.shape} vs {right.shape}")
    a, b = match_clipping(left, right) if p.clip_match else (left, right)
    return hehdr_view(a, p), hehdr_view(b, p)
