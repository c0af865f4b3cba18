"""Stereo pairs of synthetic orchards with exact ground truth, in the project's dataset layout.

One render of the native 1280x800 rig gives both resolutions: the 640x400 frame is the 2x2
binning of the same radiance (as the sensor's binning mode does), and its calibration is
exactly ``calib.scaled(0.5)``. Each resolution gets its own folder per pair::

    OUT/800p/<pair>/im0.png im1.png calib.txt disp0GT.pfm depth0.npy meta.json
    OUT/400p/<pair>/...      (same names; the pair names match across resolutions)

``disp0GT.pfm``: left-view disparity f B / Z in pixels of that grid, +inf where the ray hits
no surface (sky; Middlebury's "unknown"). ``depth0.npy``: float32 z-depth in metres, +inf for
sky. Both come from Mitsuba's depth AOV through the pixel centres of that grid (rendered at
each resolution, not resampled). ``calib.txt``: Middlebury layout; ``ndisp``/``vmax`` give the
largest GT disparity. ``meta.json``: lighting, planting, seed, pose, exposure, spp, max_bounces.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from hawkstereo.calib import StereoCalibration, write_middlebury_calib
from hawkstereo.errors import HawkStereoError
from hawkstereo.imageio import atomic_write_text, write_image, write_npy, write_pfm
from hawkstereo.synth.camera import SensorModel, oakd_calibration
from hawkstereo.synth.render import gt_disparity, render_depth, render_radiance, right_pose


@dataclass
class RenderedPair:
    """Noise-free native-grid radiance of both views plus exact depth at both grids."""

    radiance_left: np.ndarray  # HR, float32
    radiance_right: np.ndarray
    depth_hr: np.ndarray  # left view, z metres, +inf = sky
    depth_lr: np.ndarray
    calib_hr: StereoCalibration
    calib_lr: StereoCalibration
    pose: np.ndarray  # world-from-left-camera, OpenCV axes


def render_pair(
    scene, T_world_left: np.ndarray, *, spp: int = 8, seed: int = 0, calib_hr: StereoCalibration | None = None
) -> RenderedPair:
    calib_hr = calib_hr or oakd_calibration("800p")
    calib_lr = calib_hr.scaled(0.5)
    T_right = right_pose(T_world_left, calib_hr.baseline_m)
    return RenderedPair(
        radiance_left=render_radiance(scene, T_world_left, calib_hr, spp=spp, seed=2 * seed),
        radiance_right=render_radiance(scene, T_right, calib_hr, spp=spp, seed=2 * seed + 1),
        depth_hr=render_depth(scene, T_world_left, calib_hr),
        depth_lr=render_depth(scene, T_world_left, calib_lr),
        calib_hr=calib_hr,
        calib_lr=calib_lr,
        pose=np.asarray(T_world_left, float),
    )


def capture_pair(
    pair: RenderedPair, sensor: SensorModel, rng: np.random.Generator | None, *, binning: bool, exposure=None
):
    """8-bit (left, right) through the sensor model; one exposure (AE on the left view) for both."""
    exposure = exposure or sensor.auto_exposure(pair.radiance_left)
    left = sensor.capture(pair.radiance_left, exposure, rng, binning=binning)
    right = sensor.capture(pair.radiance_right, exposure, rng, binning=binning)
    return left, right, exposure


def _with_range(calib: StereoCalibration, disparity: np.ndarray) -> StereoCalibration:
    finite = disparity[np.isfinite(disparity)]
    vmax = float(finite.max()) if finite.size else 16.0
    return replace(calib, max_disparity=math.ceil(vmax) + 1.0, min_disparity=0.0)


def write_pair(
    out_dir: Path, name: str, pair: RenderedPair, sensor: SensorModel, rng: np.random.Generator, meta: dict
) -> dict:
    """Write both resolutions of one pair; returns the folders written."""
    out_dir = Path(out_dir)
    folders = {}
    exposure = sensor.auto_exposure(pair.radiance_left)
    for res, binning, depth, calib in (
        ("800p", False, pair.depth_hr, pair.calib_hr),
        ("400p", True, pair.depth_lr, pair.calib_lr),
    ):
        left, right, _ = capture_pair(pair, sensor, rng, binning=binning, exposure=exposure)
        disp = gt_disparity(depth, calib)
        folder = out_dir / res / name
        write_image(folder / "im0.png", left)
        write_image(folder / "im1.png", right)
        write_pfm(folder / "disp0GT.pfm", disp)
        write_npy(folder / "depth0.npy", depth.astype(np.float32))
        write_middlebury_calib(_with_range(calib, disp), folder / "calib.txt")
        info = dict(
            meta,
            resolution=res,
            exposure=exposure.to_dict(),
            sensor=sensor.__dict__,
            pose_world_from_left=pair.pose.tolist(),
            notes="disp0GT +inf and depth0 +inf = sky (no surface); calib.scaled(0.5) maps 800p to 400p",
        )
        atomic_write_text(folder / "meta.json", json.dumps(info, indent=1))
        folders[res] = str(folder)
    return folders


def random_aisle_pose(rng: np.random.Generator, row_spacing_m: float = 4.0, y_range_m=(-10.0, 30.0)):
    """A camera somewhere in an aisle, 1.2-2.5 m high, looking roughly along the rows."""
    from hawkstereo.synth.render import look_pose

    aisle = int(rng.integers(-1, 2))
    x = aisle * row_spacing_m + rng.uniform(-0.6, 0.6)
    y = rng.uniform(*y_range_m)
    z = rng.uniform(1.2, 2.5)
    yaw = 90.0 + rng.uniform(-20, 20) + (180.0 if rng.random() < 0.3 else 0.0)
    return look_pose([x, y, z], yaw, pitch_deg=rng.uniform(-8, 3), roll_deg=rng.normal(0, 1.0))


def generate_orchard(
    out_dir: Path,
    *,
    lightings=("dusk", "noon", "mixed"),
    planting: str = "orderly",
    seed: int = 0,
    pairs: int = 2,
    spp: int = 9,
    max_bounces: int = 3,
    cache_dir: Path = Path(".hawkstereo_cache"),
    progress: bool = True,
) -> list[dict]:
    """Render ``pairs`` poses per lighting (same poses in every lighting) and write them; returns the
    folders of each pair (`write_pair`). ``max_bounces``: the longest light path (`scene.scene_dict`)."""
    from rich.progress import Progress

    from hawkstereo.synth.scene import load_scene, make_layout, sun_sky

    if pairs < 1:
        raise HawkStereoError("--pairs must be at least 1")
    layout = make_layout(seed, planting)
    pose_rng = np.random.default_rng([seed, 11])
    poses = [random_aisle_pose(pose_rng) for _ in range(pairs)]
    sensor = SensorModel()
    written = []
    with Progress(disable=not progress) as bar:
        task = bar.add_task("rendering orchard pairs", total=len(lightings) * pairs)
        for lighting_name in lightings:
            scene = load_scene(layout, sun_sky(lighting_name), cache_dir, max_bounces=max_bounces)
            for i, pose in enumerate(poses):
                name = f"orchard_{planting}_s{seed}_{lighting_name}_{i:03d}"
                pair = render_pair(scene, pose, spp=spp, seed=seed * 1000 + i)
                rng = np.random.default_rng([seed, i, sum(map(ord, lighting_name))])
                meta = {
                    "lighting": lighting_name,
                    "planting": planting,
                    "seed": seed,
                    "index": i,
                    "spp": spp,
                    "max_bounces": max_bounces,
                    "generator": "hawkstereo.synth.orchard",
                }
                written.append(write_pair(out_dir, name, pair, sensor, rng, meta))
                bar.advance(task)
    atomic_write_text(Path(out_dir) / "layout.json", json.dumps(layout.to_dict(), indent=1))
    return written
