"""The paper's ranging experiment (its Tables 3-5) on synthetic orchards with exact truth.

A 1.2 m textured board stands in the aisle of a Mitsuba orchard; the OAK-D rig (640x400,
2x2-binned from 1280x800) looks at it from L = 6, 9, ..., 21 m under three lightings (dusk,
noon, mixed sun and shadow). For each (lighting, L) there are 20 repeats; a repeat's
perception is the mean depth of the 4 neighbours of the target pixel (the pixel on the
board's centre); tau = |mean of repeats - L| / L, STD over the repeats.

Cost (documented in docs/ranging.md): the scene is rendered once per (lighting, L, jitter
pose), only in a window around the target (an HR film crop, 384x240 -> 192x120 binned), at
32 spp; auto-exposure is metered on a small full-frame render so the exposure is that of
the whole view. Each repeat draws fresh sensor noise (shot, read, quantisation) in numpy on
the stored noise-free radiance and cycles through the jitter poses, so 20 repeats use
``jitters`` renders. Renders are cached on disk keyed by their parameters.

Cases (`ranging_cases`: one per lighting and distance) -> run (`run_case`: its renders and
repeats, one `CaseRun`) -> summary (`method_stats`, `summarise`, `goal_check` against `GOAL`)
-> report (`markdown_tables`, `plot`).
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import click
import numpy as np

from hawkstereo.bench import out_option
from hawkstereo.errors import HawkStereoError
from hawkstereo.options import cache_option

FOVEA_PX = 8.0  # deep fovea: x2 matching only where the native disparity is <= 8 px (beyond ~4 m on an OAK-D)
HITNET_TILE = (320, 240)  # (w, h) of the shipped HITNet model's input (hitnet_1x240x320)
TILED_MATCHERS = {"hitnet-tiled": HITNET_TILE}  # matchers that run a fixed (w, h) tile: the image must hold it
HR_PER_LR = 2  # the 800P grid is the binned 400P grid at twice the resolution


@dataclass(frozen=True)
class Method:
    """One column of the tables: explicit stages (matcher: the config's), or a preset (its own matcher).

    ``pad_to`` (w, h): pad the crop symmetrically to at least this size with a flat grey (the crop's mean)
    before matching, and read the target from the padded result; for matchers with a fixed input tile
    larger than the 192x120 crop (``hitnet-tiled``, 320x240). The target stays in the real content.
    ``frames`` > 1: a still rig's burst: the method runs on that many captures of the repeat's pose (the
    repeat's own pair first, then fresh sensor noise), its disparity through `postprocess.temporal_filter`
    frame after frame, and the target is read from the last filtered frame.
    """

    name: str
    enhance: str | None = None
    upscale: str | None = None
    fovea_px: float | None = None
    preset: str | None = None
    pad_to: tuple | None = None
    frames: int = 1

    def __iter__(self):  # the legacy (name, enhance, upscale, fovea_px) unpacking
        return iter((self.name, self.enhance, self.upscale, self.fovea_px))


METHODS = [
    Method("Raw", "none", "none"),
    Method("HEHDR", "hehdr", "none"),
    Method("HESR", "none", "hesr"),
    Method("HEHDR+HESR", "hehdr", "hesr"),
    Method("HEHDR+HESR fovea", "hehdr", "hesr", FOVEA_PX),
    Method("SR+HE", "he", "srresnet"),
    Method("Bicubic x2", "none", "bicubic"),
    # presets (hawkstereo.presets.PRESETS): stages and matcher are the preset's, not --matcher
    Method("hawk", preset="hawk"),
    Method("best", preset="best", pad_to=HITNET_TILE),
    # a still rig's 6 frames (0.2 s at 30 fps) through the temporal filter
    Method("hawk temporal x6", preset="hawk", frames=6),
]
RAW = "Raw"  # the baseline the goal's STD is compared with
NATIVE_800P = "800P native"  # reference: the sensor's full-resolution mode, no SR
CACHE_VERSION = "r2"  # bump when scene, texture or render code changes


@dataclass(frozen=True)
class Goal:
    """The paper's claim at the farthest distance: a method other than Raw ranges within ``tau_max_pct``
    and with at most ``std_ratio_max`` times Raw's STD."""

    tau_max_pct: float = 5.0
    std_ratio_max: float = 0.5


GOAL = Goal()


@dataclass(frozen=True)
class RangingConfig:
    distances: tuple = (6.0, 9.0, 12.0, 15.0, 18.0, 21.0)
    lightings: tuple = ("dusk", "noon", "mixed")
    repeats: int = 20
    jitters: int = 8  # rendered poses per (scene, L); repeat r uses pose r % jitters
    # Per 1280x800 pixel (stratified), i.e. 128 per binned 640x400 pixel. Render noise is frozen per render and
    # differs between the two views, so it must stay well below the sensor's: at 4 spp it did not at dusk and in
    # mixed (sky-lit board), where three poses' mean readings at 21 m spread over 18.6-25.9 m (hawk), against
    # 21.5-21.8 m at 32 spp with the same sensor noise (docs/ranging.md).
    spp: int = 32
    max_bounces: int = 2  # longest light path (2 = direct sun and sky light)
    crop_lr: tuple = (192, 120)  # window around the target on the 640x400 grid
    seed: int = 0
    planting: str = "orderly"
    board_y_m: float = 30.0
    camera_height_m: float = 1.5
    jitter_xy_m: float = 0.02
    jitter_deg: float = 0.15
    matcher: str = "sgbm"
    max_disparity_lr: float = 16.0
    native_800p: bool = True

    @classmethod
    def quick(cls) -> RangingConfig:
        return cls(distances=(6.0, 12.0, 21.0), repeats=6, jitters=3)


@dataclass(frozen=True)
class View:
    radiance_left: np.ndarray  # HR crop
    radiance_right: np.ndarray
    depth_lr: np.ndarray  # LR crop, z metres
    exposure: dict
    render_s: float
    cached: bool = False


# ---------------------------------------------------------------- the window around the target


def crop_window(crop_lr) -> tuple[int, int, int, int]:
    """(x0, y0, w, h) of the ``crop_lr`` (w, h) window centred on the 640x400 grid."""
    from hawkstereo.synth.camera import oakd_calibration

    lr = oakd_calibration("400p")
    cw, ch = crop_lr
    return (lr.width - cw) // 2, (lr.height - ch) // 2, cw, ch


def crop_window_hr(crop_lr) -> tuple[int, int, int, int]:
    """The same window on the 1280x800 grid."""
    return tuple(HR_PER_LR * c for c in crop_window(crop_lr))


def _target_pixels(crop_lr) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of the 4 neighbours of the target pixel (the crop's centre pixel)."""
    u, v = crop_lr[0] // 2, crop_lr[1] // 2
    return np.array([v, v, v - 1, v + 1]), np.array([u - 1, u + 1, u, u])


def _cropped(calib, window, max_disparity: float):
    x0, y0, w, h = window
    return replace(
        calib, cx=calib.cx - x0, cy=calib.cy - y0, width=w, height=h, max_disparity=max_disparity, min_disparity=0.0
    )


def _crop_calibrations(cfg: RangingConfig):
    """Calibrations of the window on the 640x400 and 1280x800 grids."""
    from hawkstereo.synth.camera import oakd_calibration

    return (
        _cropped(oakd_calibration("400p"), crop_window(cfg.crop_lr), cfg.max_disparity_lr),
        _cropped(oakd_calibration("800p"), crop_window_hr(cfg.crop_lr), HR_PER_LR * cfg.max_disparity_lr),
    )


def target_depth(depth_lr: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> float:
    """A repeat's perception: the mean of the valid depths at the target's 4 neighbours (NaN: none valid)."""
    z = depth_lr[rows, cols]
    return float(np.nanmean(z)) if np.isfinite(z).any() else float("nan")


def target_depth_hr(depth_hr: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> float:
    """The same on the 800P grid: each LR neighbour is a 2x2 HR block, averaged over its valid pixels."""
    s = HR_PER_LR
    vals = []
    for rr, cc in zip(rows, cols):
        block = depth_hr[s * rr : s * rr + s, s * cc : s * cc + s]
        if np.isfinite(block).any():
            vals.append(np.nanmean(block))
    return float(np.mean(vals)) if vals else float("nan")


# ---------------------------------------------------------------- rendering


# The render cache is keyed by the fields' names before they got units, so renamed fields keep the cached renders.
_CACHE_KEY_NAMES = {
    "spp": "spp",
    "max_bounces": "max_depth",
    "crop_lr": "crop_lr",
    "seed": "seed",
    "planting": "planting",
    "board_y_m": "board_y",
    "camera_height_m": "camera_height",
    "jitter_xy_m": "jitter_xy_m",
    "jitter_deg": "jitter_deg",
}


def _cache_key(cfg: RangingConfig, lighting: str, L: float, j: int) -> str:
    fields = {key: getattr(cfg, name) for name, key in _CACHE_KEY_NAMES.items()}
    text = json.dumps({"v": CACHE_VERSION, "lighting": lighting, "L": L, "j": j, **fields}, sort_keys=True)
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def _pose(cfg: RangingConfig, L: float, j: int) -> np.ndarray:
    from hawkstereo.synth.render import look_pose

    rng = np.random.default_rng([cfg.seed, int(round(L * 100)), j, 99])
    dx, dz = rng.normal(0, cfg.jitter_xy_m, 2)
    dyaw, dpitch, droll = rng.normal(0, cfg.jitter_deg, 3)
    # No jitter along the line of sight: the board stays at range L.
    return look_pose([dx, cfg.board_y_m - L, cfg.camera_height_m + dz], 90.0 + dyaw, dpitch, droll)


def render_view(cfg: RangingConfig, scene_getter, lighting: str, L: float, j: int, cache_dir: Path) -> View:
    """Noise-free HR crop radiance of both views + LR crop depth, from the cache or Mitsuba."""
    from hawkstereo.synth.camera import SensorModel, oakd_calibration
    from hawkstereo.synth.render import render_depth, render_radiance, right_pose

    path = Path(cache_dir) / "ranging" / f"{lighting}_L{L:g}_j{j}_{_cache_key(cfg, lighting, L, j)}.npz"
    if path.is_file():
        data = np.load(path)
        return View(
            data["left"],
            data["right"],
            data["depth"],
            json.loads(str(data["exposure"])),
            float(data["render_s"]),
            cached=True,
        )
    start = time.perf_counter()
    scene = scene_getter(lighting)
    hr, lr = oakd_calibration("800p"), oakd_calibration("400p")
    crop_lr, crop_hr = crop_window(cfg.crop_lr), crop_window_hr(cfg.crop_lr)
    T = _pose(cfg, L, j)
    seed = int(round(L * 100)) * 10 + j
    left = render_radiance(scene, T, hr, spp=cfg.spp, seed=2 * seed, crop=crop_hr)
    right = render_radiance(scene, right_pose(T, hr.baseline_m), hr, spp=cfg.spp, seed=2 * seed + 1, crop=crop_hr)
    depth = render_depth(scene, T, lr, crop=crop_lr)
    meter = render_radiance(scene, T, hr.scaled(0.25), spp=2, seed=seed)  # full view, 320x200
    exposure = SensorModel().auto_exposure(meter).to_dict()
    render_s = time.perf_counter() - start
    path.parent.mkdir(parents=True, exist_ok=True)
    import io

    from hawkstereo.imageio import atomic_write_bytes

    buffer = io.BytesIO()
    np.savez_compressed(buffer, left=left, right=right, depth=depth, exposure=json.dumps(exposure), render_s=render_s)
    atomic_write_bytes(path, buffer.getvalue())
    return View(left, right, depth, exposure, render_s)


def _scene_getter(cfg: RangingConfig, cache_dir: Path) -> Callable[[str], object]:
    """Loads a lighting's scene on first use, keeping only the latest one in memory."""
    from hawkstereo.synth.scene import load_scene, make_layout, sun_sky

    layout = make_layout(cfg.seed, cfg.planting, board_y_m=cfg.board_y_m, board_z_m=cfg.camera_height_m)
    scenes: dict = {}

    def get(lighting):
        if lighting not in scenes:
            scenes.clear()
            scenes[lighting] = load_scene(layout, sun_sky(lighting), cache_dir, max_bounces=cfg.max_bounces)
        return scenes[lighting]

    return get


# ---------------------------------------------------------------- methods


def _pad_pair(left: np.ndarray, right: np.ndarray, calib, pad_to):
    """Both views padded to at least ``pad_to`` (w, h), centred, with the left view's mean; the calibration's
    principal point shifted to match. Returns (left, right, calib, (y0, x0)) with the crop's offset."""
    h, w = left.shape[:2]
    W, H = max(w, int(pad_to[0])), max(h, int(pad_to[1]))
    x0, y0 = (W - w) // 2, (H - h) // 2
    fill = float(np.mean(left))
    spec = ((y0, H - h - y0), (x0, W - w - x0)) + ((0, 0),) * (left.ndim - 2)
    out = [np.pad(v, spec, mode="constant", constant_values=np.asarray(fill).astype(v.dtype)) for v in (left, right)]
    calib = replace(calib, cx=calib.cx + x0, cy=calib.cy + y0, width=W, height=H)
    return out[0], out[1], calib, (y0, x0)


def run_method(method: Method, left: np.ndarray, right: np.ndarray, calib, matcher: str) -> np.ndarray:
    """Depth (m) of one method on the crop's grid (padding, if any, removed)."""
    method = method if isinstance(method, Method) else Method(*method)
    return calib.depth_from_disparity(_method_disparity(method, left, right, calib, matcher))


def run_method_burst(method: Method, frames, calib, matcher: str) -> np.ndarray:
    """Depth (m) of one method over a still rig's frames ``[(left, right), ...]``, temporally filtered."""
    from hawkstereo.postprocess import temporal_filter

    state = None
    for left, right in frames:
        state = temporal_filter(state, _method_disparity(method, left, right, calib, matcher))
    return calib.depth_from_disparity(state)


def _method_disparity(method: Method, left: np.ndarray, right: np.ndarray, calib, matcher: str) -> np.ndarray:
    """Native disparity (px) of one method on the crop's grid (padding, if any, removed)."""
    from hawkstereo.pipeline import run_pipeline

    h, w = left.shape[:2]
    offset = (0, 0)
    if method.pad_to is not None:
        left, right, calib, offset = _pad_pair(left, right, calib, method.pad_to)
    if method.preset is not None:
        res = run_pipeline(left, right, calib, preset=method.preset)
    else:
        res = run_pipeline(
            left,
            right,
            calib,
            enhance=method.enhance,
            upscale=method.upscale,
            matcher=matcher,
            fovea_px=method.fovea_px,
        )
    y0, x0 = offset
    return res.disparity.values[y0 : y0 + h, x0 : x0 + w]


def _stages(method: Method, matcher: str) -> dict:
    """The stage names ``run_method`` runs for ``method`` (a preset's own, else the explicit ones)."""
    from hawkstereo import presets

    return presets.resolve(
        method.preset,
        enhance=method.enhance,
        upscale=method.upscale,
        matcher=None if method.preset else matcher,
        fovea_px=method.fovea_px,
    )


def _model_file(stage: str, name: str) -> tuple[str, Path] | None:
    """(what, path) of the file a learned stage loads, or None for a stage that needs none."""
    from hawkstereo.sr.infer import HESR_ONNX, SRRESNET_ONNX
    from hawkstereo.stereo.learned import default_hitnet_path

    base, _, arg = name.partition(":")
    if base == "onnx":
        return f"ONNX {stage} model", Path(arg).expanduser()
    if stage == "upscale" and base in ("hesr", "srresnet"):
        return f"{base} weights", HESR_ONNX if base == "hesr" else SRRESNET_ONNX
    if stage == "matcher" and base in ("hitnet", "hitnet-tiled"):
        return "HITNet model", default_hitnet_path()
    return None


def unavailable_reason(method: Method, cfg: RangingConfig) -> str | None:
    """Why ``method`` cannot run here, or None: a stage name no registry knows, a learned stage's model
    file missing, or a fixed-tile matcher's tile larger than the (padded) crop it would match."""
    from hawkstereo import presets
    from hawkstereo.enhance import ENHANCERS
    from hawkstereo.stereo import MATCHERS
    from hawkstereo.upscale import UPSCALERS

    if method.preset is not None and method.preset not in presets.PRESETS:
        return f"unknown preset '{method.preset}'; known: {', '.join(presets.PRESETS)}"
    stages = _stages(method, cfg.matcher)
    checks = [
        ("enhance", ENHANCERS, stages["enhance"]),
        ("upscale", UPSCALERS, stages["upscale"]),
        ("matcher", MATCHERS, stages["matcher"]),
    ]
    if stages["fovea_matcher"]:
        checks.append(("matcher", MATCHERS, stages["fovea_matcher"]))
    for stage, registry, name in checks:
        if name.partition(":")[0] not in registry.names():
            return f"unknown {registry.kind} '{name}'; known: {', '.join(registry.names())}"
        needs = _model_file(stage, name)
        if needs is not None and not needs[1].is_file():
            return f"{needs[0]} not found at {needs[1]}"
    return _tile_reason(method, cfg, stages)


def _tile_reason(method: Method, cfg: RangingConfig, stages: dict) -> str | None:
    tile = TILED_MATCHERS.get(stages["matcher"])
    if tile is None:
        return None
    w, h = cfg.crop_lr
    if method.pad_to is not None:
        w, h = max(w, int(method.pad_to[0])), max(h, int(method.pad_to[1]))
    if stages["upscale"] != "none" and stages["fovea_px"] is None:  # the whole pair matched at x2
        w, h = HR_PER_LR * w, HR_PER_LR * h
    if w < tile[0] or h < tile[1]:
        return (
            f"the {tile[0]}x{tile[1]} px tile of {stages['matcher']} is larger than the {w}x{h} px image it "
            "would match; pad the crop (Method.pad_to)"
        )
    return None


def available_methods(cfg: RangingConfig, methods=None) -> tuple[list, dict]:
    """Methods whose stages can run here; the others by name, with the reason (`unavailable_reason`)."""
    ok, skipped = [], {}
    for method in METHODS if methods is None else methods:
        method = method if isinstance(method, Method) else Method(*method)
        reason = unavailable_reason(method, cfg)
        if reason is None:
            ok.append(method)
        else:
            skipped[method.name] = reason
    return ok, skipped


# ---------------------------------------------------------------- cases and run


@dataclass(frozen=True)
class RangingCase:
    """One (scene, distance): its jitter poses are rendered once, each repeat draws fresh sensor noise."""

    lighting: str
    lighting_index: int  # seeds the repeats' sensor noise
    distance_m: float


def ranging_cases(cfg: RangingConfig) -> list[RangingCase]:
    return [RangingCase(lighting, li, L) for li, lighting in enumerate(cfg.lightings) for L in cfg.distances]


@dataclass(frozen=True)
class CaseRun:
    """What one case measured: per method, each repeat's perceived depth (NaN: no valid depth)."""

    case: RangingCase
    gt_target_m: float  # the rendered truth at the target pixels, mean over the poses
    exposure: dict  # of the first pose
    perceived: dict[str, list[float]]
    render_s: float  # renders done now (not from the cache)
    renders: int
    cached_views: int
    match_s: float
    method_s: dict[str, float]


def _perceive_repeat(
    cfg: RangingConfig, view: View, rng: np.random.Generator, methods: Sequence[Method], calibs
) -> tuple[dict[str, float], dict[str, float], float]:
    """One repeat: fresh sensor noise on the view, every method's perceived depth, their seconds, total seconds."""
    from hawkstereo.pipeline import run_pipeline
    from hawkstereo.synth.camera import Exposure, SensorModel

    sensor, exposure = SensorModel(), Exposure(**view.exposure)
    lr_crop, hr_crop = calibs
    rows, cols = _target_pixels(cfg.crop_lr)
    left = sensor.capture(view.radiance_left, exposure, rng, binning=True)
    right = sensor.capture(view.radiance_right, exposure, rng, binning=True)
    t0 = time.perf_counter()
    values, seconds = {}, {}
    for method in methods:
        t_m = time.perf_counter()
        if method.frames > 1:
            # further frames from their own noise stream, so the other methods' draws stay as they were
            burst = rng.spawn(1)[0]  # spawning leaves rng's own stream as it is
            frames = [(left, right)] + [
                (
                    sensor.capture(view.radiance_left, exposure, burst, binning=True),
                    sensor.capture(view.radiance_right, exposure, burst, binning=True),
                )
                for _ in range(method.frames - 1)
            ]
            depth = run_method_burst(method, frames, lr_crop, cfg.matcher)
        else:
            depth = run_method(method, left, right, lr_crop, cfg.matcher)
        values[method.name] = target_depth(depth, rows, cols)
        seconds[method.name] = time.perf_counter() - t_m
    if cfg.native_800p:
        left_hr = sensor.capture(view.radiance_left, exposure, rng, binning=False)
        right_hr = sensor.capture(view.radiance_right, exposure, rng, binning=False)
        depth = run_pipeline(left_hr, right_hr, hr_crop, matcher=cfg.matcher).depth_m
        values[NATIVE_800P] = target_depth_hr(depth, rows, cols)
    return values, seconds, time.perf_counter() - t0


def run_case(
    cfg: RangingConfig,
    case: RangingCase,
    methods: Sequence[Method],
    scene_getter,
    cache_dir: Path,
    advance: Callable[[], None] | None = None,
) -> CaseRun:
    L = case.distance_m
    views = [render_view(cfg, scene_getter, case.lighting, L, j, cache_dir) for j in range(cfg.jitters)]
    rows, cols = _target_pixels(cfg.crop_lr)
    calibs = _crop_calibrations(cfg)
    perceived: dict[str, list[float]] = {name: [] for name in method_names(methods, cfg)}
    method_s: dict[str, float] = {}
    match_s = 0.0
    for r in range(cfg.repeats):
        rng = np.random.default_rng([cfg.seed, case.lighting_index, int(round(L * 100)), r])
        values, seconds, total = _perceive_repeat(cfg, views[r % cfg.jitters], rng, methods, calibs)
        for name, v in values.items():
            perceived[name].append(v)
        for name, s in seconds.items():
            method_s[name] = method_s.get(name, 0.0) + s
        match_s += total
        if advance:
            advance()
    fresh = [v for v in views if not v.cached]
    return CaseRun(
        case,
        float(np.mean([v.depth_lr[rows, cols].mean() for v in views])),
        views[0].exposure,
        perceived,
        sum((v.render_s for v in fresh), 0.0),
        len(fresh),
        len(views) - len(fresh),
        match_s,
        method_s,
    )


def method_names(methods: Sequence[Method], cfg: RangingConfig) -> list[str]:
    return [m.name for m in methods] + ([NATIVE_800P] if cfg.native_800p else [])


def run_ranging(cfg: RangingConfig, out_dir: Path, cache_dir: Path, progress: bool = True) -> dict:
    from rich.progress import Progress

    t_start = time.perf_counter()
    methods, skipped = available_methods(cfg)
    for name, reason in skipped.items():
        click.echo(f"ranging: skipping {name}: {reason}", err=True)
    scene_getter = _scene_getter(cfg, cache_dir)
    cases = ranging_cases(cfg)
    with Progress(disable=not progress) as bar:
        task = bar.add_task("ranging", total=len(cases) * cfg.repeats)
        runs = [run_case(cfg, case, methods, scene_getter, cache_dir, lambda: bar.advance(task)) for case in cases]
    results = summarise(cfg, method_names(methods, cfg), skipped, runs, total_s=time.perf_counter() - t_start)
    write_outputs(results, Path(out_dir))
    return results


def _weights_provenance() -> dict:
    """md5 of the shipped SR weights, so a table says which HESR / SRResNet it measured."""
    from hawkstereo.sr.infer import WEIGHTS_DIR

    return {path.name: hashlib.md5(path.read_bytes()).hexdigest() for path in sorted(WEIGHTS_DIR.glob("*.onnx"))}


# ---------------------------------------------------------------- summary


def method_stats(values: Sequence[float], L: float) -> dict:
    """tau (%), STD (m), mean, n of the valid repeats, the failures, tau's standard error and the values."""
    from hawkstereo.metrics import ranging_stats

    values = np.array(values, float)
    stats = ranging_stats(values, L)
    stats["failures"] = int((~np.isfinite(values)).sum())
    # Standard error of tau (percentage points): how far tau moves with another draw of repeats.
    stats["tau_se"] = 100.0 * stats["std_m"] / np.sqrt(max(stats["n"], 1)) / L if stats["n"] else float("nan")
    stats["values_m"] = [None if not np.isfinite(v) else round(v, 4) for v in values]
    return stats


def case_entry(run: CaseRun, names: Sequence[str]) -> dict:
    return {
        "gt_target_m": run.gt_target_m,
        "exposure": run.exposure,
        "methods": {name: method_stats(run.perceived[name], run.case.distance_m) for name in names},
    }


def timing(runs: Sequence[CaseRun], total_s: float) -> dict:
    per_method: dict[str, float] = {}
    for run in runs:
        for name, s in run.method_s.items():
            per_method[name] = per_method.get(name, 0.0) + s
    return {
        "render": sum((r.render_s for r in runs), 0.0),
        "renders": sum(r.renders for r in runs),
        "cached_views": sum(r.cached_views for r in runs),
        "match": sum((r.match_s for r in runs), 0.0),
        "total": total_s,
        "per_method": per_method,
    }


def summarise(cfg: RangingConfig, names: list[str], skipped: dict, runs: Sequence[CaseRun], total_s: float) -> dict:
    """The results payload: per scene and distance, each method's `method_stats`; timing; the goal."""
    scenes: dict = {}
    for run in runs:
        scenes.setdefault(run.case.lighting, {})[f"{run.case.distance_m:g}"] = case_entry(run, names)
    results = {
        "config": asdict(cfg),
        "methods": names,
        "skipped": skipped,
        "weights": _weights_provenance(),
        "scenes": scenes,
        "timing_s": timing(runs, total_s),
    }
    results["goal"] = goal_check(results, max(cfg.distances))
    return results


def goal_check(results: dict, L_far: float, goal: Goal = GOAL) -> dict:
    """Best method at the farthest L per scene: tau within the goal, and STD within the goal's share of Raw's?"""
    out = {}
    for lighting, scene in results["scenes"].items():
        entry = scene.get(f"{L_far:g}")
        if entry is None:
            continue
        candidates = {
            n: s for n, s in entry["methods"].items() if n not in (RAW, NATIVE_800P) and np.isfinite(s["tau"])
        }
        if not candidates:
            continue
        best = min(candidates, key=lambda n: candidates[n]["tau"])
        raw_std = entry["methods"].get(RAW, {}).get("std_m", float("nan"))
        best_std = candidates[best]["std_m"]

        def std_met(std, raw_std=raw_std):
            return bool(np.isfinite(raw_std) and std <= goal.std_ratio_max * raw_std)

        both = [n for n, st in candidates.items() if st["tau"] <= goal.tau_max_pct and std_met(st["std_m"])]
        out[lighting] = {
            "L": L_far,
            "best": best,
            "tau": candidates[best]["tau"],
            "std_m": best_std,
            "tau_se": candidates[best].get("tau_se"),
            "meeting_both": both,
            "raw_tau": entry["methods"].get(RAW, {}).get("tau"),
            "raw_std_m": raw_std,
            "tau_goal_met": bool(candidates[best]["tau"] <= goal.tau_max_pct),
            "std_goal_met": std_met(best_std),
        }
    return out


# ---------------------------------------------------------------- report


def _fmt(stats: dict) -> str:
    if not np.isfinite(stats.get("tau", float("nan"))):
        return "n/a"
    fail = f" [{stats['failures']} fail]" if stats.get("failures") else ""
    return f"{stats['tau']:.1f} / {stats['std_m']:.2f}{fail}"


def _table(columns: Sequence[tuple[str, Callable]], items) -> str:
    """A markdown table; ``columns`` (header, cell from an item): one list, so header and cells cannot drift."""
    from hawkstereo.report import markdown_table

    headers = [h for h, _ in columns]
    return markdown_table([{h: fn(item) for h, fn in columns} for item in items], headers)


def _yes(flag: bool) -> str:
    return "yes" if flag else "no"


def goal_columns(goal: Goal = GOAL) -> list[tuple[str, Callable]]:
    return [
        ("scene", lambda g: g["scene"]),
        ("L", lambda g: f"{g['L']:g}"),
        ("lowest tau", lambda g: g["best"]),
        ("tau % (+- s.e.)", lambda g: f"{g['tau']:.1f} +- {g['tau_se']:.1f}"),
        ("STD m", lambda g: f"{g['std_m']:.2f}"),
        ("Raw tau %", lambda g: f"{g['raw_tau']:.1f}"),
        ("Raw STD m", lambda g: f"{g['raw_std_m']:.2f}"),
        (f"tau <= {goal.tau_max_pct:g} %", lambda g: _yes(g["tau_goal_met"])),
        (f"STD <= {goal.std_ratio_max:g} Raw", lambda g: _yes(g["std_goal_met"])),
        ("methods meeting both", lambda g: ", ".join(g["meeting_both"]) or "none"),
    ]


def scene_columns(names: Sequence[str]) -> list[tuple[str, Callable]]:
    return [("L (m)", lambda item: item[0]), *[(n, lambda item, n=n: _fmt(item[1]["methods"][n])) for n in names]]


def markdown_tables(results: dict, goal: Goal = GOAL) -> str:
    lines = []
    for lighting, scene in results["scenes"].items():
        lines += [
            f"### Scene: {lighting}\n",
            "tau (%) / STD (m) over the repeats; `[k fail]` = repeats with no valid depth at the target "
            "(left out of tau and STD).\n",
            _table(scene_columns(results["methods"]), scene.items()),
        ]
    if results.get("skipped"):
        lines.append(
            "Skipped methods (stage not available): "
            + "; ".join(f"{k}: {v}" for k, v in results["skipped"].items())
            + "\n"
        )
    if results.get("goal"):
        items = [{"scene": lighting, **g} for lighting, g in results["goal"].items()]
        lines += ["### Goal at the farthest distance (best method other than Raw)\n", _table(goal_columns(goal), items)]
    if results.get("weights"):
        lines.append(
            "SR weights measured (md5): " + ", ".join(f"`{k}` {v[:8]}" for k, v in results["weights"].items()) + "\n"
        )
    t = results.get("timing_s", {})
    if t:
        lines.append(
            f"Timing: {t['renders']} view renders in {t['render']:.0f} s ({t['cached_views']} from cache), "
            f"matching {t['match']:.0f} s, total {t['total']:.0f} s.\n"
        )
    return "\n".join(lines)


def plot(results: dict, out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hawkstereo.report import save_figure

    paths = []
    for lighting, scene in results["scenes"].items():
        Ls = [float(L) for L in scene]
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
        for name in results["methods"]:
            tau = [scene[f"{L:g}"]["methods"][name]["tau"] for L in Ls]
            std = [scene[f"{L:g}"]["methods"][name]["std_m"] for L in Ls]
            style = "--" if name in (NATIVE_800P, "Bicubic x2") else "-"
            axes[0].plot(Ls, tau, style, marker="o", label=name)
            axes[1].plot(Ls, std, style, marker="o", label=name)
        axes[0].axhline(GOAL.tau_max_pct, color="grey", lw=0.8, ls=":")
        axes[0].set(xlabel="target distance L (m)", ylabel="error ratio tau (%)", title=f"{lighting}: tau")
        axes[1].set(xlabel="target distance L (m)", ylabel="STD over repeats (m)", title=f"{lighting}: STD")
        axes[1].legend(fontsize=7)
        for ax in axes:
            ax.grid(alpha=0.3)
        fig.tight_layout()
        path = Path(out_dir) / f"ranging_{lighting}.png"
        save_figure(fig, path)
        paths.append(path)
    return paths


def write_outputs(results: dict, out_dir: Path) -> None:
    from hawkstereo.report import write_results

    write_results(out_dir, "ranging", results, "# Ranging on synthetic orchards\n\n" + markdown_tables(results))
    plot(results, out_dir)


@click.command("ranging")
@out_option("bench_ranging", "folder for ranging.json, ranging.md and ranging_<scene>.png", dest="out_dir")
@cache_option("cache of rendered views and textures")
@click.option(
    "--quick",
    is_flag=True,
    help="3 distances, 6 repeats, 3 jitter poses (2 min with cached renders at load 4; cold adds 27 renders of 5-21 s)",
)
@click.option("--repeats", type=int, default=None, help="repeats per (scene, L); default 20 (6 with --quick)")
@click.option(
    "--jitters", type=int, default=None, help="rendered jitter poses per (scene, L); default 8 (3 with --quick)"
)
@click.option(
    "--spp",
    type=int,
    default=None,
    help="samples per 1280x800 pixel (the stratified sampler rounds up to a square); default 32",
)
@click.option(
    "--lighting",
    "lightings",
    multiple=True,
    type=click.Choice(["dusk", "noon", "mixed"]),
    help="scenes to run (repeatable); default all three",
)
@click.option("--matcher", default="sgbm", show_default=True, help="matcher name for run_pipeline")
@click.option("--no-progress", is_flag=True, help="no progress bar")
def bench_ranging_command(out_dir, cache_dir, quick, repeats, jitters, spp, lightings, matcher, no_progress):
    """Ranging of a board at 6-21 m in three synthetic orchard lightings (the paper's Tables 3-5)."""
    cfg = RangingConfig.quick() if quick else RangingConfig()
    overrides = {k: v for k, v in (("repeats", repeats), ("jitters", jitters), ("spp", spp)) if v is not None}
    if lightings:
        overrides["lightings"] = tuple(lightings)
    cfg = replace(cfg, matcher=matcher, **overrides)
    if cfg.repeats < 2 or cfg.jitters < 1 or cfg.spp < 1:
        raise HawkStereoError("--repeats must be >= 2, --jitters and --spp >= 1")
    results = run_ranging(cfg, out_dir, cache_dir, progress=not no_progress)
    click.echo(markdown_tables(results))
    click.echo(f"wrote {out_dir}/ranging.json, ranging.md and ranging_<scene>.png")
