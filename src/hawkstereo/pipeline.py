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
from hawkstereo.settings import PipelineSettings
from hawkstereo.stereo import MATCHERS
from hawkstereo.types import Disparity
from hawkstereo.upscale import UPSCALERS
from hawkstereo.warnlog import stage_notes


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
    # Depth standard deviation (metres) and confidence in [0, 1], native grid; NaN / 0 where invalid
    depth_sigma_m: np.ndarray | None = None
    confidence: np.ndarray | None = None
    # int8 map, native grid: which stage gave each pixel's value, an index into config["disparity_sources"]
    disparity_source: np.ndarray | None = None
    # Disparity standard deviation (px), native grid, NaN invalid: the uncertainty that needs no calibration
    disparity_sigma_px: np.ndarray | None = None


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


def vertical_offset_px(left: np.ndarray, right: np.ndarray, max_features: int | None = None) -> tuple[float, int]:
    """Row offset between the views (px) and the number of agreeing matches behind it.

    `hawkstereo.rectcheck.row_check`: ratio-tested SIFT matches, a RANSAC row model; the offset is
    the model's median |dy| at the agreeing matches (NaN, 0 when there are too few to judge).
    """
    from hawkstereo.rectcheck import row_check

    check = row_check(left, right)
    return check.offset_px, check.inliers if check.judged else 0


def check_rectified(left: np.ndarray, right: np.ndarray, tolerance_px: float | None = None) -> list[dict]:
    """Refuse a pair whose matched features are not on the same rows (shifted or rolled right view).

    A pair the check cannot judge (too few or too poorly spread matches: a vineyard's foliage, a
    flat wall) is no pass: the returned warnings hold ``rectification-unverified`` (`--strict`: exit 2).
    """
    from hawkstereo.rectcheck import MAX_ROTATION_DEG, QUICK_PASS_PX, default_tolerance, refuses, row_check

    tolerance = tolerance_px if tolerance_px is not None else default_tolerance(left.shape[0])
    check = row_check(left, right, quick=tolerance >= 2 * QUICK_PASS_PX)  # a quick pass is half the tolerance
    if not check.judged:
        return [
            checks.warning(
                "rectification-unverified",
                f"cannot verify rectification: {check.why_not_judged}; check the calibration (depth may be "
                "wrong and patchy if the views are not rectified) or pass --no-check-rectified",
            )
        ]
    if refuses(check, tolerance):
        raise HawkStereoError(
            f"the pair does not look rectified: matched features are {check.offset_px:.1f} px apart vertically and "
            f"the right view is rolled {check.rotation_deg:+.2f} deg "
            f"({check.inliers} of {check.matches} matches agree; "
            f"tolerance {tolerance:.1f} px, {MAX_ROTATION_DEG:g} deg); rectify it first (cv2.stereoRectify, "
            "--rectify) or pass --no-check-rectified"
        )
    return []


def run_pipeline(
    left: np.ndarray,
    right: np.ndarray,
    calib: StereoCalibration,
    settings: PipelineSettings | None = None,
    *,
    enhance_params: dict | None = None,
    verify: bool = True,
    **keywords,
) -> PipelineResult:
    """Run one rectified pair through the named stages; every stage is timed.

    ``settings`` (`hawkstereo.settings.PipelineSettings`) says what runs; the older keyword form
    (``preset=..., enhance=..., matcher=..., matcher_params=..., fovea_px=..., check_rectification=...``)
    is turned into one, with no preset and no rectification check unless given. ``preset``
    (`hawkstereo.presets.PRESETS`: fast, hawk, best) fills the stage settings left as None; without a
    preset they default to enhance none, upscale none, matcher sgbm.

    ``fovea_px``: with an upscaler, match at the fine grid only where the whole-frame match finds
    disparities at most this large (the far field, where resolution pays), and only on the tiles that
    hold such pixels; keep the whole-frame match elsewhere; see `_foveated_match`. ``fovea_matcher``:
    the deep fovea's matcher (default: ``matcher``); with a learned ``matcher`` and a classic
    ``fovea_matcher`` this is the learned-near / deep-fovea-far fusion.

    Before any stage runs, the pair is checked against what the stages can take (`checks.check_limits`:
    smallest size, ``max_megapixels`` matched per view, memory). After matching, pixels without texture
    are invalid for every matcher; with ``verify`` a disparity map the views do not agree with is
    dropped and identical or swapped views are reported in ``warnings`` (docs/reliability.md).
    The result carries ``depth_sigma_m`` and ``confidence`` (`hawkstereo.uncertainty`).

    ``postprocess`` (`hawkstereo.postprocess.POSTPROCESSORS`: none, wls, median, fill) filters the native
    disparity after matching, before the checks, depth and uncertainty (the fine grid is left as matched
    when it differs from the native one); off by default, measured in docs/postprocess.md.
    """
    if settings is None:
        settings = PipelineSettings(**{"preset": None, "check_rectification": False, **keywords})
    elif keywords:
        raise TypeError(f"run_pipeline: give settings or keywords, not both (got {sorted(keywords)})")
    return _run(left, right, calib, settings, enhance_params, verify)


def _run(left, right, calib: StereoCalibration, settings: PipelineSettings, enhance_params, verify) -> PipelineResult:
    from hawkstereo import postprocess as post
    from hawkstereo import uncertainty

    stages = settings.stages
    enhance, upscale, matcher = stages["enhance"], stages["upscale"], stages["matcher"]
    fovea_px, matcher_params, postprocess = stages["fovea_px"], settings.params, settings.postprocess
    left, right = prepare_pair(left, right, calib)
    if calib.max_disparity is not None and calib.max_disparity > left.shape[1]:
        raise HawkStereoError(
            f"the calibration's largest disparity (vmax/ndisp) {calib.max_disparity:g} px exceeds the image width "
            f"{left.shape[1]} px; fix the calibration's disparity range or use the images it belongs to"
        )
    size_warnings = []
    if calib.size is None:  # the loader could not check the principal point against the image: here
        from hawkstereo.calib_checks import image_warnings

        size_warnings = image_warnings(calib, left.shape[1], left.shape[0])
        calib = calib.with_image_size(left.shape[1], left.shape[0])
    fovea_px = checks.check_fovea(fovea_px, upscale)
    postprocess = post.check_name(postprocess)
    post.check_supported(postprocess, matcher)
    timings = {}

    def timed(stage, fn, *args, **kwargs):
        start = time.perf_counter()
        result = fn(*args, **kwargs)
        timings[stage] = timings.get(stage, 0.0) + time.perf_counter() - start
        return result

    enhance_fn, upscale_fn, match_fn = ENHANCERS.get(enhance), UPSCALERS.get(upscale), MATCHERS.get(matcher)
    # the deep fovea's matcher when none is named: the matcher itself if classic, else SGBM 3-way
    fovea_matcher = stages["fovea_matcher"] or (LEARNED_FOVEA_MATCHER if _learned(match_fn) else matcher)
    deep_fn = MATCHERS.get(fovea_matcher) if fovea_matcher != matcher else match_fn
    for name in {matcher, fovea_matcher}:
        if name in ("hitnet", "hitnet-tiled"):  # before the (slow) stages: one line naming the path
            from hawkstereo.stereo.learned import require_hitnet

            require_hitnet()
    learned_coarse = _learned(match_fn)
    if fovea_px is not None and _learned(deep_fn):
        raise HawkStereoError(
            f"the deep fovea matches x2 tiles with a classic matcher, not '{fovea_matcher}'; pass --fovea-matcher "
            "bm|sgbm|sgbm-3way|sgbm-hh|sgbm-hh4, or --upscale none for no fovea"
        )
    # a learned whole-frame matcher takes only its lr_check; the classic parameters are the deep fovea's
    coarse_params, deep_params = _split_params(matcher_params, learned_coarse, deep_fn is match_fn)
    limited_fn, limited_params = (
        (deep_fn, deep_params) if learned_coarse and fovea_px is not None else (match_fn, matcher_params)
    )
    checks.check_limits(left.shape, calib, upscale, limited_fn, limited_params, fovea_px, settings.max_megapixels)
    checked = timed("check", check_rectified, left, right) if settings.check_rectification else []
    early_warnings = size_warnings + checked
    if enhance == "auto":  # the pair decides (enhance/adaptive.py); what it chose goes into the config
        from hawkstereo.enhance.adaptive import auto_enhance

        e_left, e_right, chosen = timed("enhance", auto_enhance, left, right, **(enhance_params or {}))
    else:
        e_left, e_right = timed("enhance", enhance_fn, left, right, **(enhance_params or {}))
        chosen = {}
    source_names = [matcher]
    extra = {}
    with stage_notes() as noted:  # e.g. a learned matcher that served a wide range on a coarser grid
        if fovea_px is not None:
            fine, native, source, extra = _foveated_match(
                match_fn, deep_fn, e_left, e_right, upscale_fn, calib, coarse_params, deep_params, fovea_px, timed
            )
            source_names = [matcher, f"{fovea_matcher}@x{fine.eta:g}"]
            timings.setdefault("upscale", 0.0)
        else:
            u_left, u_right, eta = timed("upscale", upscale_fn, e_left, e_right)
            fine_calib = calib.scaled(eta) if eta != 1.0 else calib
            values = timed("match", match_fn, u_left, u_right, calib=fine_calib, eta=eta, params=matcher_params)
            values = np.asarray(values, dtype=np.float32)
            if values.shape != u_left.shape:
                raise HawkStereoError(f"matcher '{matcher}' returned a {values.shape} map for {u_left.shape} views")
            fine = Disparity(values, eta)
            native = fine.to_native(left.shape)
            source = np.zeros(left.shape, np.int8)
            if eta != 1.0:
                source_names = [f"{matcher}@x{eta:g}"]
    early_warnings += [checks.warning(n["check"], n["message"]) for n in noted]
    if postprocess != "none":
        native_params = None if fovea_px is not None and learned_coarse else matcher_params
        values = timed(
            "postprocess",
            post.apply,
            postprocess,
            native.values,
            e_left,
            e_right,
            matcher=matcher,
            calib=calib,
            params=native_params,
        )
        native = Disparity(np.asarray(values, np.float32), native.eta)
        if fine.eta == 1.0:
            fine = native
    start = time.perf_counter()
    fine, native, warnings = _checked(left, right, calib, fine, native, verify)
    warnings = early_warnings + warnings
    timings["verify"] = time.perf_counter() - start
    depth = calib.depth_from_disparity(native.values)
    start = time.perf_counter()
    sigma_d, sigma_m, confidence, used = uncertainty.estimate(native.values, source, source_names, calib, depth=depth)
    timings["uncertainty"] = time.perf_counter() - start
    timings["total"] = sum(timings.values())
    config = {
        "preset": settings.preset,
        "enhance": enhance,
        **chosen,
        "upscale": upscale,
        "matcher": matcher,
        "matcher_params": matcher_params or {},
        "fovea_px": fovea_px,
        **extra,
        "disparity_sources": source_names,
        "uncertainty_sources": used,
        "postprocess": postprocess,
    }
    if fovea_px is not None:
        config["fovea_matcher"] = fovea_matcher
    return PipelineResult(native, fine, depth, calib, timings, config, warnings, sigma_m, confidence, source, sigma_d)


def _checked(left, right, calib, fine: Disparity, native: Disparity, verify: bool):
    """Invalidate what no matcher can know (textureless pixels, a map the views disagree with); warn."""
    warnings = []
    flat = checks.textureless(left)
    keep = ~flat
    if flat.mean() > 0.5:
        warnings.append(
            checks.warning(
                "textureless",
                f"{100 * flat.mean():.0f} % of the left view has no texture "
                "(flat, black or saturated); those pixels get no depth",
            )
        )
    if verify:
        warnings += checks.view_warnings(left, right, calib)
        agree = checks.agreement(left, right, np.where(keep, native.values, np.nan))
        if agree < checks.AGREEMENT_MIN_FRACTION:
            keep[:] = False
            warnings.append(
                checks.warning(
                    "views-disagree",
                    f"the views do not match under the computed disparities (only {100 * agree:.0f} % "
                    "of the pixels correlate): the pair is not a stereo pair of one scene (noise, unrelated or "
                    "swapped views); no depth is reported",
                )
            )
    if not keep.all():
        native = Disparity(np.where(keep, native.values, np.nan).astype(np.float32), native.eta)
        if fine.eta == 1.0:
            fine = native
        elif np.isfinite(fine.values).any():  # a deep fovea that matched no tile has nothing to mask
            fine_keep = cv2.resize(
                keep.astype(np.uint8), (fine.shape[1], fine.shape[0]), interpolation=cv2.INTER_NEAREST
            ).astype(bool)
            fine = Disparity(np.where(fine_keep, fine.values, np.nan).astype(np.float32), fine.eta)
    if native.density == 0 and not any(w["check"] == "views-disagree" for w in warnings):
        warnings.append(checks.warning("no-disparity", "no pixel got a disparity: the result is empty"))
    return fine, native, warnings


LEARNED_FOVEA_MATCHER = "sgbm-3way"  # a learned matcher's deep fovea: the fusion measured in docs/presets.md


def _learned(fn) -> bool:
    return getattr(fn, "limits_family", None) is None  # classic OpenCV matchers declare their limits


def _split_params(params: dict | None, learned_coarse: bool, same_matcher: bool) -> tuple[dict | None, dict | None]:
    """(whole-frame, deep fovea) matcher parameters: a learned whole-frame matcher gets only its own
    (``lr_check``; ``scale`` and ``overlap`` of hitnet-tiled), the deep fovea's classic matcher the rest."""
    from hawkstereo.stereo.learned import PARAMS

    if not learned_coarse:
        return params, params if same_matcher else None
    params = params or {}
    learned = {k: v for k, v in params.items() if k in PARAMS}
    return learned or None, {k: v for k, v in params.items() if k not in PARAMS} or None


FOVEA_TILE = 32  # native px: the deep fovea super-resolves and matches only tiles holding far-field pixels
# of a tile's pixels in the far field for the tile to be matched deep: `hawkstereo bench fovea-tiles`
# (docs/fovea_tiles.md) chose half over 2 %: the same bad-3 and far-field error within the presets' tie
# (2.416 against 2.392 %), the 1 m passes' maps and trunks kept, and 0.78x the deep area (hawk on the OAK-D
# desk pair 2.25x SGBM 3-way against 4.04x)
FOVEA_TILE_MIN_FRACTION = 0.5
FOVEA_CONTEXT = 12  # native px of context above, below and right of a tile run (SR receptive field, block)
FOVEA_RAMP = 2.0  # native px: the deep value's weight falls from 1 to 0 over fovea +- this
FOVEA_GATE = 2.0  # native px: the deep value is used only within this of the whole-frame value
# "across": the deep fovea's views x2 across only (bicubic), x1 down, half the pixels (the disparity's precision is
# horizontal); read at the call. Measured by benchmarks/fovea_across.py (docs/fovea_across.md): 0.77-0.85x hawk's
# time on the orchards and their far field nearer, but the 1 m passes' trunks 7 mm worse: not shipped
FOVEA_GRID = "both"


def far_tiles(
    coarse: np.ndarray, fovea_px: float, tile: int = FOVEA_TILE, min_fraction: float | None = None
) -> np.ndarray:
    """Boolean (rows, cols) of tiles where enough of the whole-frame disparities are in the far field
    (``min_fraction``, default `FOVEA_TILE_MIN_FRACTION`, read at the call: `bench fovea-tiles` varies it)."""
    min_fraction = FOVEA_TILE_MIN_FRACTION if min_fraction is None else min_fraction
    h, w = coarse.shape
    far = (np.isfinite(coarse) & (coarse <= fovea_px + FOVEA_RAMP)).astype(np.float32)
    th, tw = -(-h // tile), -(-w // tile)
    padded = np.zeros((th * tile, tw * tile), np.float32)
    padded[:h, :w] = far
    return padded.reshape(th, tile, tw, tile).mean(axis=(1, 3)) >= min_fraction


def _tile_runs(tiles: np.ndarray, merge_gap: int) -> list[tuple[int, int, int]]:
    """(tile row, first tile col, end tile col) runs of selected tiles; runs closer than ``merge_gap`` merge."""
    runs = []
    for r, row in enumerate(tiles):
        cols = np.flatnonzero(row)
        if not cols.size:
            continue
        a = b = cols[0]
        for c in cols[1:]:
            if c - b - 1 <= merge_gap:
                b = c
            else:
                runs.append((r, a, b + 1))
                a = b = c
        runs.append((r, a, b + 1))
    return runs


def _crop(block: list[tuple[int, int, int]], tile: int, h: int, w: int, margin: int) -> tuple[int, int, int, int]:
    """(y0, y1, x0, x1), native px, of the views a block of tile runs is matched on: its bounding box with
    `FOVEA_CONTEXT` above, below and right, the disparity ``margin`` on the left, and room for OpenCV."""
    r0, r1 = min(r for r, _, _ in block), max(r for r, _, _ in block)
    c0, c1 = min(c for _, c, _ in block), max(c for _, _, c in block)
    cy0, cy1 = max(0, r0 * tile - FOVEA_CONTEXT), min(h, (r1 + 1) * tile + FOVEA_CONTEXT)
    cx0, cx1 = max(0, c0 * tile - margin), min(w, c1 * tile + FOVEA_CONTEXT)
    if cx1 - cx0 < margin + 24:  # OpenCV needs room for the search range plus a window
        cx0 = max(0, cx1 - margin - 24)
        cx1 = min(w, cx0 + margin + 24)
    return cy0, cy1, cx0, cx1


def _blocks(runs: list[tuple[int, int, int]], tile: int, h: int, w: int, margin: int) -> list[list]:
    """The tile runs grouped into blocks matched in one call each: a run joins the block that ends in the
    row above when their one crop has no more pixels than the two crops apart (each crop pays its context
    rows and disparity margin: shared, they are paid once), so merging never matches more pixels."""

    def pixels(block):
        y0, y1, x0, x1 = _crop(block, tile, h, w, margin)
        return (y1 - y0) * (x1 - x0)

    blocks: list[list] = []
    for run in runs:
        for block in blocks:
            if block[-1][0] == run[0] - 1 and pixels([*block, run]) <= pixels(block) + pixels([run]):
                block.append(run)
                break
        else:
            blocks.append([run])
    return blocks


def _map_blocks(fn, items: list) -> list:
    """``fn`` over the deep fovea's blocks, as many at a time as OpenCV has threads (its matchers release the GIL;
    their output does not depend on the thread count). The 16 blocks of the OAK-D `desk` pair on 2 cores: 25-31
    against 27 ms one at a time on idle cores, 28 against 40-50 ms with a render on one of them (OpenCV's own
    threads wait on a busy core; two blocks in flight keep both cores working)."""
    workers = min(cv2.getNumThreads(), len(items))
    if workers <= 1:
        return [fn(item) for item in items]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="hawkstereo-fovea") as pool:
        return list(pool.map(fn, items))


def _across(left: np.ndarray, right: np.ndarray):
    """Both views bicubic x2 across, x1 down (`FOVEA_GRID` "across")."""
    return *(cv2.resize(v, None, fx=2, fy=1, interpolation=cv2.INTER_CUBIC) for v in (left, right)), 2.0


def _foveated_match(
    coarse_fn, deep_fn, e_left, e_right, upscale_fn, calib, coarse_params, deep_params, fovea_px, timed
):
    """The hawk's two foveae: a shallow one at native resolution over the whole frame and range, a deep
    one at the fine grid, searched only over the far field's small disparities and only on the tiles
    that hold far-field pixels (both views super-resolved there, with the disparity margin on the left).

    Upscaling costs eta^2 more pixels and eta more disparities everywhere but buys precision only where
    disparities are small (method.md section 5), so SR and deep matching time scale with the far area.
    Fusion, per pixel, with ``c`` the whole-frame value and ``f`` the deep one (mapped to the native grid):
    ``f`` is used where it is valid, both say far and they agree within `FOVEA_GATE` px; its weight
    falls linearly from 1 at ``c <= fovea - FOVEA_RAMP`` to 0 at ``c >= fovea + FOVEA_RAMP`` (no seam
    where the band ends); elsewhere ``c`` is kept. The same rule serves a classic whole-frame match
    and a learned one (HITNet: dense, robust near, imprecise far).

    Returns (fine-grid Disparity, NaN outside the deep tiles; native Disparity; source map
    0 = whole-frame, 1 = deep; extra config).
    """
    h, w = e_left.shape
    coarse = np.asarray(
        timed("match", coarse_fn, e_left, e_right, calib=calib, eta=1.0, params=coarse_params), np.float32
    )
    if coarse.shape != e_left.shape:
        raise HawkStereoError(f"matcher returned a {coarse.shape} map for {e_left.shape} views")
    deep_params = {k: v for k, v in (deep_params or {}).items() if k not in ("num_disparities", "min_disparity")}
    deep_params["num_disparities"] = fovea_px + 4.0
    tile = FOVEA_TILE
    # Left margin: the fine grid's search range (rounded up to 16 by OpenCV) in native px, plus the window.
    margin = int(np.ceil(16 * np.ceil(2 * (fovea_px + 4.0) / 16) / 2)) + 4
    tiles = far_tiles(coarse, fovea_px, tile)
    runs = _tile_runs(tiles, merge_gap=max(1, margin // tile))
    eta = None
    fine_values = None
    placed = []  # native (y0, y1, x0, x1) of every tile run given deep values
    crops = []  # (block, crop, left, right) of every block, its views super-resolved
    for block in _blocks(runs, tile, h, w, margin):
        cy0, cy1, cx0, cx1 = crop = _crop(block, tile, h, w, margin)
        grow = _across if FOVEA_GRID == "across" else upscale_fn
        u_left, u_right, eta_run = timed("upscale", grow, e_left[cy0:cy1, cx0:cx1], e_right[cy0:cy1, cx0:cx1])
        eta = eta_run if eta is None else eta
        crops.append((block, crop, u_left, u_right))

    crop_calib = calib.scaled(eta) if crops else calib

    def match_block(item):
        u_left, u_right = item[2], item[3]
        try:
            deep = np.asarray(deep_fn(u_left, u_right, calib=crop_calib, eta=eta, params=deep_params), np.float32)
            # the across grid's rows doubled: the fine grid's 2x2 block means back are its column pairs' means
            return np.repeat(deep, 2, axis=0) if FOVEA_GRID == "across" else deep
        except HawkStereoError:
            return None  # a run too small to match at the image border: the whole-frame values stay

    deep_maps = timed("match", _map_blocks, match_block, crops)
    if crops:
        fine_values = np.full((int(round(h * eta)), int(round(w * eta))), np.nan, np.float32)
    for (block, (cy0, _, cx0, _), _, _), deep in zip(crops, deep_maps):
        if deep is None:
            continue
        k = int(round(eta))
        for r, c0, c1 in block:  # only the runs' own tiles take the deep values; the rest was context
            y0, y1, x0, x1 = r * tile, min(h, (r + 1) * tile), c0 * tile, min(w, c1 * tile)
            fy0, fx0 = (y0 - cy0) * k, (x0 - cx0) * k
            fine_values[y0 * k : y1 * k, x0 * k : x1 * k] = deep[fy0 : fy0 + (y1 - y0) * k, fx0 : fx0 + (x1 - x0) * k]
            placed.append((y0, y1, x0, x1))
    area = sum((y1 - y0) * (x1 - x0) for y0, y1, x0, x1 in placed)
    extra = {"fovea_area_fraction": area / float(h * w), "fovea_tiles": int(tiles.sum())}
    if fine_values is None:  # no far field at all
        eta = 2.0
        fine_values = np.full((2 * h, 2 * w), np.nan, np.float32)
    fine = Disparity(fine_values, eta)
    if not placed:  # no deep value to fuse: the whole-frame match as it is
        return fine, Disparity(coarse, 1.0), np.zeros((h, w), np.int8), extra
    if abs(eta - round(eta)) < 1e-9:  # only the deep runs hold values: map them alone (the same block means)
        k = int(round(eta))
        deep_native = np.full((h, w), np.nan, np.float32)
        for y0, y1, x0, x1 in placed:
            run = Disparity(fine_values[y0 * k : y1 * k, x0 * k : x1 * k], eta)
            deep_native[y0:y1, x0:x1] = run.to_native((y1 - y0, x1 - x0)).values
    else:
        deep_native = fine.to_native((h, w)).values
    with np.errstate(invalid="ignore"):
        weight = np.clip((fovea_px + FOVEA_RAMP - coarse) / (2 * FOVEA_RAMP), 0.0, 1.0)
        use = (
            np.isfinite(coarse)
            & np.isfinite(deep_native)
            & (deep_native <= fovea_px + FOVEA_RAMP)
            & (np.abs(deep_native - coarse) <= FOVEA_GATE)
            & (weight > 0)
        )
    out = coarse.copy()
    out[use] = weight[use] * deep_native[use] + (1 - weight[use]) * coarse[use]
    source = np.where(use & (weight >= 0.5), 1, 0).astype(np.int8)
    return fine, Disparity(out.astype(np.float32), 1.0), source, extra


def warm_stages(settings: PipelineSettings, cv_threads: int | None = None) -> None:
    """Load the stages' code and models before the first frame (a worker of `batch` or `map`), so the frames
    are not slowed by start-up; ``cv_threads``: OpenCV's share of the cores when processes share a machine."""
    if cv_threads:
        cv2.setNumThreads(cv_threads)
    stages = settings.stages
    for registry, name in ((ENHANCERS, "enhance"), (UPSCALERS, "upscale"), (MATCHERS, "matcher")):
        try:
            registry.get(stages[name])
        except Exception:  # noqa: BLE001 - a bad name is reported per frame, with the frame
            pass
