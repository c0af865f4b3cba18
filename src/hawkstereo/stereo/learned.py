"""Learned stereo matchers run with onnxruntime (the paper's PSMNet row, with HITNet here).

``onnx:PATH`` (registry ``MATCHERS``) loads any stereo network exported to ONNX whose inputs are
one of two layouts, told apart from the model's own input signature:

- **stacked grey** (HITNet's export): one input ``[1, 2, H, W]`` float, channel 0 the left view
  and channel 1 the right view, grey in [0, 1];
- **two inputs**: two inputs ``[1, C, H, W]`` (C = 1 grey or 3 RGB, grey replicated), left first,
  values in [0, 1].

The pair is resized to the network's input size (when the model fixes it; otherwise padded up to a
multiple of 32), the disparity output (any of ``[1, H, W]``, ``[1, 1, H, W]``, ``[1, H, W, 1]``) is
resized back to the input grid and **multiplied by ``width_in / width_model``**, because a
disparity is a horizontal distance in pixels of the grid it was computed on. Non-finite or
negative outputs become NaN (invalid).

``hitnet`` (registry name) is the HITNet model in ``../shared/data/stereo_models`` or where the
environment variable ``HAWKSTEREO_HITNET`` points.
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from hawkstereo.errors import HawkStereoError
from hawkstereo.onnxrt import onnx_session

HITNET_FILE = "hitnet_1x240x320_model_float32.onnx"
ENV_HITNET = "HAWKSTEREO_HITNET"
_LOCK = threading.Lock()


ENV_THREADS = "HAWKSTEREO_ORT_THREADS"


def _cores() -> int:
    return max(1, min(os.cpu_count() or 1, 4))


def _threads() -> int:
    """onnxruntime intra-op threads: ``$HAWKSTEREO_ORT_THREADS``, else the cores (at most 4) not already busy by
    the 1-min load average: on cores other work keeps busy, one thread measured quicker than two
    (docs/presets_learned.md); the answer is the same whatever the count."""
    env = os.environ.get(ENV_THREADS)
    if env:
        if not env.isdigit() or int(env) < 1:
            raise HawkStereoError(f"{ENV_THREADS}={env!r} is not a thread count; use a whole number >= 1")
        return int(env)
    return max(1, _cores() - int(os.getloadavg()[0]))


def _static(dim) -> int | None:
    return dim if isinstance(dim, int) and dim > 0 else None


class OnnxStereoMatcher:
    """A matcher (contract of ``hawkstereo.stereo``) around one ONNX stereo network."""

    def __init__(self, path: str | Path):
        path = Path(path).expanduser()
        if not path.is_file():
            raise HawkStereoError(f"ONNX stereo model not found: {path}")
        self.path = str(path)
        self.session = onnx_session(self.path, "ONNX stereo model", _threads())
        inputs = self.session.get_inputs()
        if len(inputs) == 1 and len(inputs[0].shape) == 4 and inputs[0].shape[1] == 2:
            self.layout = "stacked-grey"
            self.channels = 1
        elif len(inputs) == 2 and all(len(i.shape) == 4 for i in inputs):
            self.layout = "two-inputs"
            self.channels = _static(inputs[0].shape[1]) or 3
        else:
            shapes = ", ".join(f"{i.name}{list(i.shape)}" for i in inputs)
            raise HawkStereoError(
                f"ONNX stereo model {self.path} has inputs {shapes}; supported layouts: one input "
                "[1,2,H,W] (stacked grey, HITNet) or two inputs [1,C,H,W] (left, right)"
            )
        self.input_names = [i.name for i in inputs]
        self.height = _static(inputs[0].shape[2])
        self.width = _static(inputs[0].shape[3])

    def model_size(self, height: int, width: int) -> tuple[int, int]:
        """(height, width) the network runs at for an input of this size."""
        h = self.height or int(np.ceil(height / 32.0) * 32)
        w = self.width or int(np.ceil(width / 32.0) * 32)
        return h, w

    def __call__(self, left, right, *, calib=None, eta: float = 1.0, params: dict | None = None):
        max_diff = lr_check_px(params, "the ONNX matcher") * eta
        return with_lr_check(self.match, left, right, max_diff)

    def match(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """The network's left-view disparity on the input grid, NaN where it is not finite or negative."""
        for name, view in (("left", left), ("right", right)):
            if not isinstance(view, np.ndarray) or view.ndim != 2 or view.dtype != np.uint8:
                raise HawkStereoError(
                    f"ONNX matcher needs grey uint8 HxW views; {name} is {getattr(view, 'shape', view)}"
                )
        if left.shape != right.shape:
            raise HawkStereoError(f"ONNX matcher: views differ in size {left.shape} vs {right.shape}")
        h_in, w_in = left.shape
        h_m, w_m = self.model_size(h_in, w_in)
        fixed = self.height is not None and self.width is not None

        def prep(view):
            v = view.astype(np.float32) / 255.0
            if fixed:
                interp = cv2.INTER_AREA if (w_m < w_in and h_m < h_in) else cv2.INTER_LINEAR
                return cv2.resize(v, (w_m, h_m), interpolation=interp)
            return cv2.copyMakeBorder(v, 0, h_m - h_in, 0, w_m - w_in, cv2.BORDER_REPLICATE)

        a, b = prep(left), prep(right)
        if self.layout == "stacked-grey":
            feeds = {self.input_names[0]: np.stack([a, b])[None].astype(np.float32)}
        else:

            def tensor(v):
                t = np.repeat(v[None], self.channels, axis=0) if self.channels > 1 else v[None]
                return t[None].astype(np.float32)

            feeds = {self.input_names[0]: tensor(a), self.input_names[1]: tensor(b)}
        with _LOCK:
            out = self.session.run(None, feeds)[0]
        disp = np.asarray(out, dtype=np.float32).squeeze()
        if disp.ndim != 2:
            raise HawkStereoError(
                f"ONNX stereo model {self.path} returned shape {np.shape(out)}, not one disparity map"
            )
        if fixed:
            disp = cv2.resize(disp, (w_in, h_in), interpolation=cv2.INTER_LINEAR) * (w_in / float(disp.shape[1]))
        else:
            disp = disp[:h_in, :w_in].copy()
        disp = disp.astype(np.float32)
        disp[~np.isfinite(disp) | (disp < 0)] = np.nan
        return disp


def make_onnx_matcher(path: str) -> OnnxStereoMatcher:
    """Factory for the registry name ``onnx:PATH``."""
    if not path:
        raise HawkStereoError("matcher 'onnx' needs a model path: onnx:/path/to/model.onnx")
    return OnnxStereoMatcher(path)


def default_hitnet_path() -> Path:
    """``$HAWKSTEREO_HITNET``, else ``../shared/data/stereo_models/`` of the project root or of the cwd."""
    env = os.environ.get(ENV_HITNET)
    if env:
        return Path(env).expanduser()
    project_root = Path(__file__).resolve().parents[3]
    for base in (
        project_root.parent / "shared" / "data",
        Path.cwd().parent / "shared" / "data",
        Path.cwd() / "shared" / "data",
    ):
        candidate = base / "stereo_models" / HITNET_FILE
        if candidate.is_file():
            return candidate
    return project_root.parent / "shared" / "data" / "stereo_models" / HITNET_FILE


def hitnet_default(left, right, *, calib=None, eta: float = 1.0, params: dict | None = None):
    """Registry ``hitnet``: the HITNet 240x320 model at its default place (see `default_hitnet_path`)."""
    path = default_hitnet_path()
    if not path.is_file():
        raise HawkStereoError(
            f"HITNet model not found at {path}; set {ENV_HITNET}=/path/to/{HITNET_FILE} or use onnx:PATH"
        )
    return _matcher(str(path))(left, right, calib=calib, eta=eta, params=params)


# ---------------------------------------------------------------- left-right check: pixels a network cannot vouch for

LR_CHECK = "lr_check"  # the learned matchers' one parameter: tolerance in native px, 0 = off (dense output)


def lr_check_px(params: dict | None, who: str) -> float:
    """The ``lr_check`` tolerance (native px) from a learned matcher's parameters; 0 when not given."""
    params = dict(params or {})
    value = params.pop(LR_CHECK, 0.0)
    if params:
        raise HawkStereoError(
            f"{who} takes only the parameter {LR_CHECK}=PX (left-right check tolerance, "
            f"native px; 0 = off), got {sorted(params)}; its range is fixed by the network"
        )
    value = float(value)
    if not np.isfinite(value) or value < 0:
        raise HawkStereoError(f"{LR_CHECK}={value:g} is not a tolerance in px; use a value >= 0 (0 = off), e.g. 1")
    return value


def left_right_consistent(disp_left: np.ndarray, disp_right: np.ndarray, max_diff_px: float) -> np.ndarray:
    """True where the left view's disparity d at x is met by the right view's at x - d within ``max_diff_px``.

    Occluded pixels and wrong matches fail: the right view sees another surface there (Hirschmueller's check).
    """
    h, w = disp_left.shape
    x_right = np.arange(w)[None, :] - np.rint(np.nan_to_num(disp_left, nan=-1e6)).astype(np.int64)
    inside = np.isfinite(disp_left) & (x_right >= 0) & (x_right < w)
    met = disp_right[np.arange(h)[:, None], np.clip(x_right, 0, w - 1)]
    with np.errstate(invalid="ignore"):
        return inside & (np.abs(disp_left - met) <= max_diff_px)


def with_lr_check(match, left: np.ndarray, right: np.ndarray, max_diff_px: float) -> np.ndarray:
    """``match(left, right)`` with the pixels failing the left-right check set to NaN (``max_diff_px`` 0: as is).

    The right view's disparity is the same network on the mirrored pair (right flipped as the left input), so
    the check costs a second inference and needs nothing the network does not output.
    """
    disp = match(left, right)
    if max_diff_px <= 0:
        return disp
    mirrored = match(np.ascontiguousarray(right[:, ::-1]), np.ascontiguousarray(left[:, ::-1]))
    disp = disp.copy()
    disp[~left_right_consistent(disp, mirrored[:, ::-1], max_diff_px)] = np.nan
    return disp


@lru_cache(maxsize=4)
def _matcher(path: str) -> OnnxStereoMatcher:
    return OnnxStereoMatcher(path)


# ---------------------------------------------------------------- tiles at the image's own resolution

TILE_OVERLAP = 32  # px of overlap between neighbouring tiles, blended linearly (no seams)
TILE_PAD = 4  # px of left margin beyond the largest disparity
MIN_ROOM = 16  # px a tile must give beyond its margin and overlap, or it cannot stitch at all
MIN_STEP = 64  # px of new output each further tile must give at full resolution; a wider range is matched on a
# coarser grid (the cost grows as 1 / step: 272 px in a 320 px tile would step 12 px, 25x the tiles of a 60 px range)
PARAMS = ("lr_check", "scale", "overlap", "gate")  # hitnet-tiled's parameters (scale 0 = automatic, gate 0 = off)
GATE_CONFIDENCE = 0.5  # an SGBM 3-way pixel below this confidence (P(|error| <= 1 px), `uncertainty`) is unsure


@dataclass(frozen=True)
class TilePlan:
    """How ``hitnet-tiled`` matches one pair: on the grid ``scale`` x the input (1 = its own resolution),
    the disparity range there, the overlap, and why not at full resolution (None: full quality)."""

    scale: float
    max_disparity: float
    overlap: int
    reason: str | None = None

    def margin(self) -> int:
        return int(np.ceil(self.max_disparity)) + TILE_PAD


def _fits(max_disparity: float, overlap: int, tile_w: int, room: int) -> bool:
    return int(np.ceil(max_disparity)) + TILE_PAD + overlap <= tile_w - room


def plan_tiles(max_disparity: float, tile_w: int, scale: float | None = None, overlap: int = TILE_OVERLAP) -> TilePlan:
    """The grid a fixed-width network's tiles run on: the input's own when the range leaves each further tile
    ``MIN_STEP`` px of new output, else the finest of 1/2, 1/4, ... that does, with the reason it is coarser.

    ``scale`` forces the grid (a one-line refusal when the range then leaves no room in the tile).
    """
    if not np.isfinite(max_disparity) or max_disparity <= 0:
        raise HawkStereoError(f"hitnet-tiled needs a positive disparity range, got {max_disparity:g} px")
    if not 0 <= overlap <= tile_w // 2:
        raise HawkStereoError(
            f"hitnet-tiled: overlap={overlap} px does not fit a {tile_w} px wide tile; use 0-{tile_w // 2}"
        )
    if scale is not None:
        if not 0 < scale <= 1:
            raise HawkStereoError(
                f"hitnet-tiled: scale={scale:g} is not a grid in (0, 1]; use 1, 0.5, 0.25 or 0 (automatic)"
            )
        if not _fits(max_disparity * scale, overlap, tile_w, MIN_ROOM):
            raise HawkStereoError(
                f"the disparity range {max_disparity:g} px (x{scale:g}: {max_disparity * scale:.0f} px) and a "
                f"{overlap} px "
                f"overlap leave no room in a {tile_w} px wide tile; use scale=0 (automatic), a coarser scale or a "
                "narrower range (the calibration's vmax/ndisp)"
            )
        return TilePlan(scale, max_disparity * scale, overlap)
    s = 1.0
    while not _fits(max_disparity * s, overlap, tile_w, MIN_STEP) and max_disparity * s > 1:
        s /= 2  # a range that needs a grid this coarse is wider than any image it could belong to
    reason = None
    if s < 1:
        reason = (
            f"the disparity range {max_disparity:g} px leaves a {tile_w} px wide tile of the learned matcher "
            f"less than {MIN_STEP} px of new output at full resolution; matched at 1/{1 / s:g} resolution "
            "(disparities scaled back up; bad-3 cost measured in docs/presets_learned.md)"
        )
    return TilePlan(s, max_disparity * s, overlap, reason)


def _starts(length: int, tile: int, lead: int, overlap: int) -> list[int]:
    """Input-window starts along one axis: each window gives output from ``start + lead`` (0 for the first)
    to ``start + tile``; neighbouring outputs overlap by ``overlap`` px; the last window ends at ``length``."""
    if length <= tile:
        return [0]
    step = tile - lead - overlap
    starts, s = [0], 0
    while s + tile < length:
        s = min(s + step, length - tile)
        starts.append(s)
    return starts


def _ramp(n: int, start: int, stop: int, fade_in: bool, fade_out: bool, width: int) -> np.ndarray:
    """Weights over a window of ``n`` px: 0 outside [start, stop), linear over ``width`` px at faded edges."""
    w = np.zeros(n, np.float32)
    w[start:stop] = 1.0
    x = np.arange(n, dtype=np.float32)
    if fade_in:
        w *= np.clip((x - start + 1) / max(width, 1), 0.0, 1.0)
    if fade_out:
        w *= np.clip((stop - x) / max(width, 1), 0.0, 1.0)
    return w


def tile_windows(h: int, w: int, tile_h: int, tile_w: int, margin: int, overlap: int) -> list[tuple[int, int]]:
    """The (y0, x0) of every window `tiled_match` runs on an h x w pair (padded up to one tile when smaller)."""
    return [
        (y0, x0)
        for y0 in _starts(max(h, tile_h), tile_h, 0, overlap)
        for x0 in _starts(max(w, tile_w), tile_w, margin, overlap)
    ]


def tiled_match(
    matcher: OnnxStereoMatcher,
    left: np.ndarray,
    right: np.ndarray,
    max_disparity: float,
    overlap: int = TILE_OVERLAP,
    skip=None,
) -> np.ndarray:
    """Run a fixed-size network on overlapping windows of the pair at its own resolution, and stitch.

    A left pixel at x matches the right view at x - d, so each window's output starts ``margin`` px
    in from its left edge (``margin`` >= the largest disparity, so every match lies inside the window);
    the first window of a row starts at the image border. Overlaps are blended with linear weights.
    A pair smaller than one tile is padded (edge pixels repeated, right and bottom) and cropped back.
    ``skip(y0, x0)``: True for windows not run (their pixels NaN where no other window covers them).
    """
    if matcher.height is None or matcher.width is None:
        return matcher(left, right)
    th, tw = matcher.height, matcher.width
    h, w = left.shape
    if h < th or w < tw:
        pad = dict(top=0, bottom=max(th - h, 0), left=0, right=max(tw - w, 0), borderType=cv2.BORDER_REPLICATE)
        a, b = cv2.copyMakeBorder(left, **pad), cv2.copyMakeBorder(right, **pad)
        return tiled_match(matcher, a, b, max_disparity, overlap, skip)[:h, :w].copy()
    if not _fits(max_disparity, overlap, tw, MIN_ROOM):
        raise HawkStereoError(
            f"the disparity range {max_disparity:g} px leaves no room in a {tw} px wide tile; "
            "use scale=0 (automatic: a coarser grid), --matcher hitnet (resized) or a narrower range"
        )
    margin = int(np.ceil(max_disparity)) + TILE_PAD
    acc = np.zeros((h, w), np.float64)
    wsum = np.zeros((h, w), np.float64)
    for y0, x0 in tile_windows(h, w, th, tw, margin, overlap):
        if skip is not None and skip(y0, x0):
            continue
        wy = _ramp(th, 0, th, y0 > 0, y0 + th < h, overlap)
        lead = margin if x0 > 0 else 0
        wx = _ramp(tw, lead, tw, x0 > 0, x0 + tw < w, overlap)
        d = matcher(left[y0 : y0 + th, x0 : x0 + tw], right[y0 : y0 + th, x0 : x0 + tw])
        weight = wy[:, None] * wx[None, :]
        ok = np.isfinite(d)
        acc[y0 : y0 + th, x0 : x0 + tw] += np.where(ok, d, 0.0) * weight * ok
        wsum[y0 : y0 + th, x0 : x0 + tw] += weight * ok
    with np.errstate(invalid="ignore", divide="ignore"):
        out = (acc / wsum).astype(np.float32)
    out[wsum <= 0] = np.nan
    return out


def planned_match(matcher: OnnxStereoMatcher, left: np.ndarray, right: np.ndarray, plan: TilePlan) -> np.ndarray:
    """`tiled_match` on the plan's grid: the pair resized by ``plan.scale`` (area), the disparity resized back
    (linear) and multiplied by the width ratio, since a disparity is a distance in pixels of its grid."""
    if plan.scale == 1.0:
        return tiled_match(matcher, left, right, plan.max_disparity, plan.overlap)
    h, w = left.shape
    sw, sh = max(1, round(w * plan.scale)), max(1, round(h * plan.scale))
    a, b = (cv2.resize(v, (sw, sh), interpolation=cv2.INTER_AREA) for v in (left, right))
    d = tiled_match(matcher, a, b, plan.max_disparity, plan.overlap)
    return (cv2.resize(d, (w, h), interpolation=cv2.INTER_LINEAR) * (w / sw)).astype(np.float32)


def classic_unsure(left: np.ndarray, right: np.ndarray, calib, eta: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """SGBM 3-way's disparity of the pair, and where it is unsure: invalid, or below `GATE_CONFIDENCE`."""
    from hawkstereo import uncertainty
    from hawkstereo.stereo.classic import match_sgbm_3way

    d = np.asarray(match_sgbm_3way(left, right, calib=calib, eta=eta), np.float32)
    confidence = uncertainty.estimate(d, np.zeros(d.shape, np.int8), ["sgbm-3way"], calib)[2]
    return d, ~np.isfinite(d) | (confidence < GATE_CONFIDENCE)


def gated_match(
    matcher, left, right, plan: TilePlan, classic, unsure, threshold: float, coarse_fill: bool = True
) -> tuple[np.ndarray, int, int]:
    """The network only where the classic result is unsure: a full-resolution tile runs when more than
    ``threshold`` of its output pixels are ``unsure``; elsewhere ``classic``, and with ``coarse_fill`` the
    network on the grid halved (a 640x400 frame: one tile) on the unsure pixels no tile covered.
    (disparity, network runs, full-resolution tiles of the ungated plan)."""
    th, tw = matcher.height, matcher.width
    margin = plan.margin()
    runs = []

    def skip(y0, x0):
        region = unsure[y0 : y0 + th, x0 + (margin if x0 > 0 else 0) : x0 + tw]
        run = region.size > 0 and float(region.mean()) > threshold
        runs.append(run)
        return not run

    d = tiled_match(matcher, left, right, plan.max_disparity, plan.overlap, skip=skip)
    h, w = left.shape
    out = np.where(np.isfinite(d), d, classic).astype(np.float32)
    rest = ~np.isfinite(d) & unsure
    n_run = sum(runs)
    if coarse_fill and rest.any():
        half = TilePlan(plan.scale / 2, plan.max_disparity / 2, plan.overlap)
        out[rest] = planned_match(matcher, left, right, half)[rest]
        sh, sw = max(1, round(h / 2)), max(1, round(w / 2))
        n_run += len(tile_windows(sh, sw, th, tw, half.margin(), plan.overlap))
    return out, n_run, len(runs)


def tiled_params(params: dict | None) -> tuple[float, float | None, int, float]:
    """(lr_check px, scale or None for automatic, overlap px, gate) from ``hitnet-tiled``'s parameters."""
    params = dict(params or {})
    unknown = sorted(set(params) - set(PARAMS))
    if unknown:
        raise HawkStereoError(
            f"hitnet-tiled takes only the parameters {', '.join(f'{k}=' for k in PARAMS)} (left-right check px, "
            "grid scale 0 = automatic | 1 | 0.5 | 0.25, tile overlap px, gate: run the network only on tiles where "
            f"more than this fraction of SGBM 3-way's pixels is unsure, 0 = off), got {unknown}"
        )
    try:
        scale = float(params.pop("scale", 0.0))
        overlap_f = float(params.pop("overlap", TILE_OVERLAP))
        gate = float(params.pop("gate", 0.0))
    except (TypeError, ValueError):
        raise HawkStereoError(f"hitnet-tiled: scale, overlap and gate must be numbers, got {params}") from None
    if not np.isfinite(scale) or scale < 0:
        raise HawkStereoError(f"hitnet-tiled: scale={scale:g} is not a grid; use 0 (automatic), 1, 0.5 or 0.25")
    if not np.isfinite(overlap_f) or overlap_f != int(overlap_f) or overlap_f < 0:
        raise HawkStereoError(f"hitnet-tiled: overlap={overlap_f:g} is not a whole number of px >= 0")
    if not np.isfinite(gate) or not 0 <= gate < 1:
        raise HawkStereoError(f"hitnet-tiled: gate={gate:g} is not a fraction of a tile's pixels; use 0 (off) to 0.99")
    return lr_check_px(params, "hitnet-tiled"), (scale or None), int(overlap_f), gate


def hitnet_tiled(left, right, *, calib=None, eta: float = 1.0, params: dict | None = None):
    """Registry ``hitnet-tiled``: HITNet on overlapping 240x320 windows at the image's own resolution, or on a
    coarser grid where the disparity range leaves a tile too little room (`plan_tiles`; noted as a warning);
    with ``gate`` > 0 only on the tiles where SGBM 3-way is unsure (`gated_match`, full-resolution plans)."""
    from hawkstereo.warnlog import stage_note

    lr_px, scale, overlap, gate = tiled_params(params)
    max_diff = lr_px * eta
    path = default_hitnet_path()
    if not path.is_file():
        raise HawkStereoError(
            f"HITNet model not found at {path}; set {ENV_HITNET}=/path/to/{HITNET_FILE} or use onnx:PATH"
        )
    if calib is not None and calib.max_disparity:
        max_d = float(calib.max_disparity)
    else:
        max_d = left.shape[1] / 8.0
    matcher = _matcher(str(path))
    plan = plan_tiles(max_d, matcher.width, scale, overlap)
    if plan.reason:
        stage_note("learned-coarse-grid", plan.reason)
    if gate and plan.scale == 1.0 and calib is not None:

        def match(a, b):
            return gated_match(matcher, a, b, plan, *classic_unsure(a, b, calib, eta), gate)[0]

    else:

        def match(a, b):
            return planned_match(matcher, a, b, plan)

    return with_lr_check(match, left, right, max_diff)


def require_hitnet() -> Path:
    """The HITNet model's path, or the one-line error that says where it was looked for."""
    path = default_hitnet_path()
    if not path.is_file():
        raise HawkStereoError(
            f"HITNet model not found at {path}; set {ENV_HITNET}=/path/to/{HITNET_FILE} (or pass "
            "--matcher onnx:PATH), or use --preset hawk, which needs no model"
        )
    return path
