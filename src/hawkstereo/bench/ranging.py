"""The paper's ranging experiment (its Tables 3-5) on synthetic orchards with exact truth.

A 1.2 m textured board stands in the aisle of a Mitsuba orchard; the OAK-D rig (640x400,
2x2-binned from 1280x800) looks at it from L = 6, 9, ..., 21 m under three lightings (dusk,
noon, mixed sun and shadow). For each (lighting, L) there are 20 repeats; a repeat's
perception is the mean depth of the 4 neighbours of the target pixel (the pixel on the
board's centre); tau = |mean of repeats - L| / L, STD over the repeats.

Cost (documented in docs/ranging.md): the scene is rendered once per (lighting, L, jitter
pose), only in a window around the target (an HR film crop, 384x240 -> 192x120 binned), at
4 spp; auto-exposure is metered on a small full-frame render so the exposure is that of
the whole view. Each repeat draws fresh sensor noise (shot, read, quantisation) in numpy on
the stored noise-free radiance and cycles through the jitter poses, so 20 repeats use
``jitters`` renders. Renders are cached on disk keyed by their parameters.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import click
import numpy as np

from hawkstereo.errors import HawkStereoError

FOVEA_PX = 8.0  # deep fovea: x2 matching only where the native disparity is <= 8 px (beyond ~4 m on an OAK-D)
HITNET_TILE = (320, 240)  # (w, h) of the shipped HITNet model's input (hitnet_1x240x320)


@dataclass(frozen=True)
class Method:
    """One column of the tables: explicit stages (matcher: the config's), or a preset (its own matcher).

    ``pad_to`` (w, h): pad the crop symmetrically to at least this size with a flat grey (the crop's mean)
    before matching, and read the target from the padded result; for matchers with a fixed input tile
    larger than the 192x120 crop (``hitnet-tiled``, 320x240). The target stays in the real content.
    """

    name: str
    enhance: str | None = None
    upscale: str | None = None
    fovea_px: float | None = None
    preset: str | None = None
    pad_to: tuple | None = None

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
]
NATIVE_800P = "800P native"  # reference: the sensor's full-resolution mode, no SR
CACHE_VERSION = "r2"  # bump when scene, texture or render code changes


@dataclass
class RangingConfig:
    distances: tuple = (6.0, 9.0, 12.0, 15.0, 18.0, 21.0)
    lightings: tuple = ("dusk", "noon", "mixed")
    repeats: int = 20
    jitters: int = 8  # rendered poses per (scene, L); repeat r uses pose r % jitters
    spp: int = 4  # per 1280x800 pixel (2x2 stratified), i.e. 16 per binned 640x400 pixel
    max_depth: int = 2
    crop_lr: tuple = (192, 120)  # window around the target on the 640x400 grid
    seed: int = 0
    planting: str = "orderly"
    board_y: float = 30.0
    camera_height: float = 1.5
    jitter_xy_m: float = 0.02
    jitter_deg: float = 0.15
    matcher: str = "sgbm"
    max_disparity_lr: float = 16.0
    native_800p: bool = True

    @classmethod
    def quick(cls) -> "RangingConfig":
        return cls(distances=(6.0, 12.0, 21.0), repeats=6, jitters=3, spp=4)


@dataclass
class View:
    radiance_left: np.ndarray  # HR crop
    radiance_right: np.ndarray
    depth_lr: np.ndarray  # LR crop, z metres
    exposure: dict
    render_s: float
    cached: bool = False


def _target_pixels(crop_lr) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of the 4 neighbours of the target pixel (the crop's centre pixel)."""
    u, v = crop_lr[0] // 2, crop_lr[1] // 2
    return np.array([v, v, v - 1, v + 1]), np.array([u - 1, u + 1, u, u])


def _cache_key(cfg: RangingConfig, lighting: str, L: float, j: int) -> str:
    fields = {k: getattr(cfg, k) for k in ("spp", "max_depth", "crop_lr", "seed", "planting", "board_y",
                                           "camera_height", "jitter_xy_m", "jitter_deg")}
    text = json.dumps({"v": CACHE_VERSION, "lighting": lighting, "L": L, "j": j, **fields}, sort_keys=True)
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def _pose(cfg: RangingConfig, L: float, j: int) -> np.ndarray:
    from hawkstereo.synth.render import look_pose

    rng = np.random.default_rng([cfg.seed, int(round(L * 100)), j, 99])
    dx, dz = rng.normal(0, cfg.jitter_xy_m, 2)
    dyaw, dpitch, droll = rng.normal(0, cfg.jitter_deg, 3)
    # No jitter along the line of sight: the board stays at range L.
    return look_pose([dx, cfg.board_y - L, cfg.camera_height + dz], 90.0 + dyaw, dpitch, droll)


def render_view(cfg: RangingConfig, scene_getter, lighting: str, L: float, j: int, cache_dir: Path) -> View:
    """Noise-free HR crop radiance of both views + LR crop depth, from the cache or Mitsuba."""
    from hawkstereo.synth.camera import SensorModel, oakd_calibration
    from hawkstereo.synth.render import render_depth, render_radiance, right_pose

    path = Path(cache_dir) / "ranging" / f"{lighting}_L{L:g}_j{j}_{_cache_key(cfg, lighting, L, j)}.npz"
    if path.is_file():
        data = np.load(path)
        return View(data["left"], data["right"], data["depth"], json.loads(str(data["exposure"])),
                    float(data["render_s"]), cached=True)
    start = time.perf_counter()
    scene = scene_getter(lighting)
    hr, lr = oakd_calibration("800p"), oakd_calibration("400p")
    cw, ch = cfg.crop_lr
    crop_lr = ((lr.width - cw) // 2, (lr.height - ch) // 2, cw, ch)
    crop_hr = tuple(2 * c for c in crop_lr)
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
    np.savez_compressed(buffer, left=left, right=right, depth=depth, exposure=json.dumps(exposure),
                        render_s=render_s)
    atomic_write_bytes(path, buffer.getvalue())
    return View(left, right, depth, exposure, render_s)


def _crop_calibrations(cfg: RangingConfig):
    from hawkstereo.synth.camera import oakd_calibration

    lr, hr = oakd_calibration("400p"), oakd_calibration("800p")
    cw, ch = cfg.crop_lr
    x0, y0 = (lr.width - cw) // 2, (lr.height - ch) // 2
    lr_crop = replace(lr, cx=lr.cx - x0, cy=lr.cy - y0, width=cw, height=ch,
                      max_disparity=cfg.max_disparity_lr, min_disparity=0.0)
    hr_crop = replace(hr, cx=hr.cx - 2 * x0, cy=hr.cy - 2 * y0, width=2 * cw, height=2 * ch,
                      max_disparity=2 * cfg.max_disparity_lr, min_disparity=0.0)
    return lr_crop, hr_crop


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
    from hawkstereo.pipeline import run_pipeline

    method = method if isinstance(method, Method) else Method(*method)
    h, w = left.shape[:2]
    offset = (0, 0)
    if method.pad_to is not None:
        left, right, calib, offset = _pad_pair(left, right, calib, method.pad_to)
    if method.preset is not None:
        res = run_pipeline(left, right, calib, preset=method.preset)
    else:
        res = run_pipeline(left, right, calib, enhance=method.enhance, upscale=method.upscale, matcher=matcher,
                           fovea_px=method.fovea_px)
    y0, x0 = offset
    return res.depth_m[y0:y0 + h, x0:x0 + w]


def available_methods(cfg: RangingConfig, methods=None) -> tuple[list, dict]:
    """Methods whose stages run here (e.g. the HITNet model is present); the others with the reason."""
    lr_crop, _ = _crop_calibrations(cfg)
    rng = np.random.default_rng(0)
    left = rng.integers(0, 255, (lr_crop.height, lr_crop.width), dtype=np.uint8)
    right = np.roll(left, -3, axis=1)
    ok, skipped = [], {}
    for method in (METHODS if methods is None else methods):
        method = method if isinstance(method, Method) else Method(*method)
        try:
            run_method(method, left, right, lr_crop, cfg.matcher)
            ok.append(method)
        except (HawkStereoError, ImportError, FileNotFoundError, RuntimeError) as exc:
            skipped[method.name] = f"{type(exc).__name__}: {exc}"
    return ok, skipped


def run_ranging(cfg: RangingConfig, out_dir: Path, cache_dir: Path, progress: bool = True) -> dict:
    from rich.progress import Progress

    from hawkstereo.metrics import ranging_stats
    from hawkstereo.pipeline import run_pipeline
    from hawkstereo.synth.camera import Exposure, SensorModel
    from hawkstereo.synth.scene import get_lighting, load_scene, make_layout

    t_start = time.perf_counter()
    methods, skipped = available_methods(cfg)
    for name, reason in skipped.items():
        click.echo(f"ranging: skipping {name}: {reason}", err=True)
    lr_crop, hr_crop = _crop_calibrations(cfg)
    rows, cols = _target_pixels(cfg.crop_lr)
    rows_hr, cols_hr = _target_pixels((2 * cfg.crop_lr[0], 2 * cfg.crop_lr[1]))
    # On the 800P grid, the LR target pixel is a 2x2 block; its 4 LR neighbours are 2 HR pixels away.
    layout = make_layout(cfg.seed, cfg.planting, board_y=cfg.board_y, board_z=cfg.camera_height)
    scenes: dict = {}

    def scene_getter(lighting):
        if lighting not in scenes:
            scenes.clear()
            scenes[lighting] = load_scene(layout, get_lighting(lighting), cache_dir, max_depth=cfg.max_depth)
        return scenes[lighting]

    sensor = SensorModel()
    names = [m.name for m in methods] + ([NATIVE_800P] if cfg.native_800p else [])
    results = {"config": asdict(cfg), "methods": names, "skipped": skipped, "weights": _weights_provenance(),
               "scenes": {}}
    render_s = match_s = 0.0
    method_s: dict = {}
    n_renders = n_cached = 0
    total = len(cfg.lightings) * len(cfg.distances) * cfg.repeats
    with Progress(disable=not progress) as bar:
        task = bar.add_task("ranging", total=total)
        for li, lighting in enumerate(cfg.lightings):
            scene_res = {}
            for L in cfg.distances:
                views = []
                for j in range(cfg.jitters):
                    view = render_view(cfg, scene_getter, lighting, L, j, cache_dir)
                    views.append(view)
                    if view.cached:
                        n_cached += 1
                    else:
                        n_renders += 1
                        render_s += view.render_s
                gt = float(np.mean([v.depth_lr[rows, cols].mean() for v in views]))
                perceived = {name: [] for name in names}
                for r in range(cfg.repeats):
                    view = views[r % cfg.jitters]
                    exposure = Exposure(**view.exposure)
                    rng = np.random.default_rng([cfg.seed, li, int(round(L * 100)), r])
                    left = sensor.capture(view.radiance_left, exposure, rng, binning=True)
                    right = sensor.capture(view.radiance_right, exposure, rng, binning=True)
                    t0 = time.perf_counter()
                    for method in methods:
                        t_m = time.perf_counter()
                        z = run_method(method, left, right, lr_crop, cfg.matcher)[rows, cols]
                        method_s[method.name] = method_s.get(method.name, 0.0) + time.perf_counter() - t_m
                        perceived[method.name].append(float(np.nanmean(z)) if np.isfinite(z).any() else float("nan"))
                    if cfg.native_800p:
                        left_hr = sensor.capture(view.radiance_left, exposure, rng, binning=False)
                        right_hr = sensor.capture(view.radiance_right, exposure, rng, binning=False)
                        res = run_pipeline(left_hr, right_hr, hr_crop, matcher=cfg.matcher)
                        # The LR target's 4 neighbours sit at the centres of 2x2 HR blocks; average each block.
                        z = res.depth_m
                        vals = []
                        for rr, cc in zip(rows, cols):
                            block = z[2 * rr:2 * rr + 2, 2 * cc:2 * cc + 2]
                            if np.isfinite(block).any():
                                vals.append(np.nanmean(block))
                        perceived[NATIVE_800P].append(float(np.mean(vals)) if vals else float("nan"))
                    match_s += time.perf_counter() - t0
                    bar.advance(task)
                entry = {"gt_target_m": gt, "exposure": views[0].exposure, "methods": {}}
                for name in names:
                    values = np.array(perceived[name], float)
                    stats = ranging_stats(values, L)
                    stats["failures"] = int((~np.isfinite(values)).sum())
                    # Standard error of tau (percentage points): how far tau moves with another draw of repeats.
                    stats["tau_se"] = (100.0 * stats["std_m"] / np.sqrt(max(stats["n"], 1)) / L
                                       if stats["n"] else float("nan"))
                    stats["values_m"] = [None if not np.isfinite(v) else round(v, 4) for v in values]
                    entry["methods"][name] = stats
                scene_res[f"{L:g}"] = entry
            results["scenes"][lighting] = scene_res
    results["timing_s"] = {"render": render_s, "renders": n_renders, "cached_views": n_cached,
                           "match": match_s, "total": time.perf_counter() - t_start,
                           "per_method": method_s}
    results["goal"] = goal_check(results, max(cfg.distances))
    write_outputs(results, Path(out_dir))
    return results


def _weights_provenance() -> dict:
    """md5 of the shipped SR weights, so a table says which HESR / SRResNet it measured."""
    from hawkstereo.sr.infer import WEIGHTS_DIR

    return {path.name: hashlib.md5(path.read_bytes()).hexdigest() for path in sorted(WEIGHTS_DIR.glob("*.onnx"))}


def goal_check(results: dict, L_far: float) -> dict:
    """Best method at the farthest L per scene: tau <= 5 % and STD <= half of Raw's?"""
    out = {}
    for lighting, scene in results["scenes"].items():
        entry = scene.get(f"{L_far:g}")
        if entry is None:
            continue
        candidates = {n: s for n, s in entry["methods"].items() if n not in ("Raw", NATIVE_800P) and np.isfinite(s["tau"])}
        if not candidates:
            continue
        best = min(candidates, key=lambda n: candidates[n]["tau"])
        raw_std = entry["methods"].get("Raw", {}).get("std_m", float("nan"))
        best_std = candidates[best]["std_m"]
        both = [n for n, st in candidates.items()
                if st["tau"] <= 5.0 and np.isfinite(raw_std) and st["std_m"] <= 0.5 * raw_std]
        out[lighting] = {"L": L_far, "best": best, "tau": candidates[best]["tau"], "std_m": best_std,
                         "tau_se": candidates[best].get("tau_se"), "meeting_both": both,
                         "raw_tau": entry["methods"].get("Raw", {}).get("tau"), "raw_std_m": raw_std,
                         "tau_goal_met": bool(candidates[best]["tau"] <= 5.0),
                         "std_goal_met": bool(np.isfinite(raw_std) and best_std <= 0.5 * raw_std)}
    return out


def _fmt(stats: dict) -> str:
    if not np.isfinite(stats.get("tau", float("nan"))):
        return "n/a"
    fail = f" [{stats['failures']} fail]" if stats.get("failures") else ""
    return f"{stats['tau']:.1f} / {stats['std_m']:.2f}{fail}"


def markdown_tables(results: dict) -> str:
    names = results["methods"]
    lines = []
    for lighting, scene in results["scenes"].items():
        lines.append(f"### Scene: {lighting}\n")
        lines.append("tau (%) / STD (m) over the repeats; `[k fail]` = repeats with no valid depth at the target "
                     "(left out of tau and STD).\n")
        lines.append("| L (m) | " + " | ".join(names) + " |")
        lines.append("|---" * (len(names) + 1) + "|")
        for L, entry in scene.items():
            lines.append(f"| {L} | " + " | ".join(_fmt(entry["methods"][n]) for n in names) + " |")
        lines.append("")
    if results.get("skipped"):
        lines.append("Skipped methods (stage not available): " +
                     "; ".join(f"{k}: {v}" for k, v in results["skipped"].items()) + "\n")
    goal = results.get("goal", {})
    if goal:
        lines.append("### Goal at the farthest distance (best method other than Raw)\n")
        lines.append("| scene | L | lowest tau | tau % (+- s.e.) | STD m | Raw tau % | Raw STD m | tau <= 5 % | "
                     "STD <= 0.5 Raw | methods meeting both |")
        lines.append("|---|---|---|---|---|---|---|---|---|---|")
        for lighting, g in goal.items():
            lines.append(f"| {lighting} | {g['L']:g} | {g['best']} | {g['tau']:.1f} +- {g['tau_se']:.1f} | "
                         f"{g['std_m']:.2f} | {g['raw_tau']:.1f} | {g['raw_std_m']:.2f} | "
                         f"{'yes' if g['tau_goal_met'] else 'no'} | {'yes' if g['std_goal_met'] else 'no'} | "
                         f"{', '.join(g['meeting_both']) or 'none'} |")
        lines.append("")
    if results.get("weights"):
        lines.append("SR weights measured (md5): " + ", ".join(f"`{k}` {v[:8]}" for k, v in results["weights"].items())
                     + "\n")
    t = results.get("timing_s", {})
    if t:
        lines.append(f"Timing: {t['renders']} view renders in {t['render']:.0f} s ({t['cached_views']} from cache), "
                     f"matching {t['match']:.0f} s, total {t['total']:.0f} s.\n")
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
        axes[0].axhline(5.0, color="grey", lw=0.8, ls=":")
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
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=Path("out/bench_ranging"),
              show_default=True, help="folder for ranging.json, ranging.md and ranging_<scene>.png")
@click.option("--cache", "cache_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path(".hawkstereo_cache"), show_default=True, help="cache of rendered views and textures")
@click.option("--quick", is_flag=True, help="3 distances, 6 repeats, 3 jitter poses (about a minute)")
@click.option("--repeats", type=int, default=None, help="repeats per (scene, L); default 20 (6 with --quick)")
@click.option("--jitters", type=int, default=None, help="rendered jitter poses per (scene, L); default 8 (3 with --quick)")
@click.option("--spp", type=int, default=None, help="samples per 1280x800 pixel (the stratified sampler rounds up to a square); default 4")
@click.option("--lighting", "lightings", multiple=True, type=click.Choice(["dusk", "noon", "mixed"]),
              help="scenes to run (repeatable); default all three")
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
