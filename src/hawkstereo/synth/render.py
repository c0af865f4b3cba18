"""Rendering a stereo rig pose: radiance (grey, linear) and exact z-depth.

Poses are world-from-camera 4x4 matrices in the OpenCV camera convention (x right, y down,
z forward). Mitsuba's perspective camera looks along its local +z with local +x to the
*left* and +y up, so its ``to_world`` is ``T_world_cam @ diag(-1, -1, 1, 1)``.

Exact pinhole: ``perspective`` with zero principal-point offset (centre of the film =
pixel-centre coordinate (W - 1) / 2), square pixels, ``fov_axis = x`` with
fov = 2 atan(W / (2 fx)). Radiance uses a box pixel filter (each sample counts only for its
own pixel), so a 2x2 block mean of a 1280x800 render *is* a 640x400 render of the same
camera.

Depth: the ``aov`` integrator with ``dd.y:depth`` returns, per pixel, Mitsuba's ray
parameter ``t`` of the first hit, measured along the *unit* ray direction from the point
where the ray leaves the near-clip plane (Mitsuba starts the ray at ``near_clip / cos``
along it). So the z-depth is ``z = t cos(theta) + near_clip`` with
cos(theta) = 1 / sqrt(1 + ((u - cx)/fx)^2 + ((v - cy)/fy)^2). It is rendered with one
un-jittered stratified sample per pixel, i.e. exactly through the pixel centre. Misses
(sky) get ``t = 0`` and become +inf. Verified in tests against a fronto-parallel plane
(constant z) and a ground plane (disparity linear in the image).
"""

from __future__ import annotations

import math

import numpy as np

from hawkstereo.calib import StereoCalibration
from hawkstereo.synth.camera import grey_from_rgb

NEAR_CLIP_M = 0.01
FAR_CLIP_M = 10000.0


def look_pose(position, yaw_deg: float, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    """World-from-camera (OpenCV axes) for a camera at ``position`` looking at yaw (from +x,
    counter-clockwise, so 90 = +y) and pitch (up positive), rolled about its optical axis."""
    yaw, pitch, roll = (math.radians(a) for a in (yaw_deg, pitch_deg, roll_deg))
    forward = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    c, s = math.cos(roll), math.sin(roll)
    right, down = c * right + s * down, -s * right + c * down
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = right, down, forward, np.asarray(position, float)
    return T


def right_pose(T_world_left: np.ndarray, baseline_m: float) -> np.ndarray:
    T = np.array(T_world_left, float)
    T[:3, 3] = T[:3, 3] + baseline_m * T[:3, 0]
    return T


def sensor_dict(
    T_world_cam: np.ndarray,
    calib: StereoCalibration,
    *,
    spp: int = 8,
    jitter: bool = True,
    sampler_seed: int = 0,
    crop: tuple | None = None,
) -> dict:
    """Mitsuba perspective sensor of ``calib`` (full frame); ``crop`` = (x0, y0, w, h) renders
    only that window of the film (same camera, same pixel grid). The stratified sampler rounds
    ``spp`` up to a square (2 -> 4, 8 -> 9)."""
    from hawkstereo.synth import require_mitsuba

    mi = require_mitsuba()
    width, height = calib.width, calib.height
    fov = math.degrees(2.0 * math.atan(width / (2.0 * calib.fx)))
    to_world = np.asarray(T_world_cam, float) @ np.diag([-1.0, -1.0, 1.0, 1.0])
    film = {
        "type": "hdrfilm",
        "width": int(width),
        "height": int(height),
        "rfilter": {"type": "box"},
        "pixel_format": "rgb",
        "component_format": "float32",
    }
    if crop is not None:
        x0, y0, cw, ch = (int(v) for v in crop)
        film.update(crop_offset_x=x0, crop_offset_y=y0, crop_width=cw, crop_height=ch)
    return {
        "type": "perspective",
        "fov": fov,
        "fov_axis": "x",
        "near_clip": NEAR_CLIP_M,
        "far_clip": FAR_CLIP_M,
        "to_world": mi.ScalarTransform4f(to_world.tolist()),
        "sampler": {"type": "stratified", "sample_count": int(spp), "jitter": bool(jitter), "seed": int(sampler_seed)},
        "film": film,
    }


def render_radiance(
    scene, T_world_cam: np.ndarray, calib: StereoCalibration, *, spp: int = 8, seed: int = 0, crop: tuple | None = None
) -> np.ndarray:
    """Noise-free (up to Monte Carlo noise) linear grey radiance, float32 HxW (or the crop)."""
    from hawkstereo.synth import require_mitsuba

    mi = require_mitsuba()
    sensor = mi.load_dict(sensor_dict(T_world_cam, calib, spp=spp, sampler_seed=seed, crop=crop))
    image = np.array(mi.render(scene, sensor=sensor, seed=seed), dtype=np.float32)
    return grey_from_rgb(image[..., :3])


_AOV = {}


def render_depth(scene, T_world_cam: np.ndarray, calib: StereoCalibration, crop: tuple | None = None) -> np.ndarray:
    """Exact z-depth (metres, float32) through each pixel centre; +inf where no surface."""
    from hawkstereo.synth import require_mitsuba

    mi = require_mitsuba()
    if "aov" not in _AOV:
        _AOV["aov"] = mi.load_dict({"type": "aov", "aovs": "dd.y:depth"})
    sensor = mi.load_dict(sensor_dict(T_world_cam, calib, spp=1, jitter=False, crop=crop))
    t = np.array(mi.render(scene, sensor=sensor, integrator=_AOV["aov"], spp=1), dtype=np.float64)[..., -1]
    return z_from_ray_depth(t, calib, offset=(0, 0) if crop is None else crop[:2])


def z_from_ray_depth(t: np.ndarray, calib: StereoCalibration, offset: tuple = (0, 0)) -> np.ndarray:
    """z = t cos(theta) + near_clip, theta the angle of pixel (u, v) (plus ``offset``) to the axis."""
    h, w = t.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    u += offset[0]
    v += offset[1]
    cos = 1.0 / np.sqrt(1.0 + ((u - calib.cx) / calib.fx) ** 2 + ((v - calib.cy) / calib.fy) ** 2)
    z = t * cos + NEAR_CLIP_M
    z[~(t > 0)] = np.inf
    return z.astype(np.float32)


def gt_disparity(depth_m: np.ndarray, calib: StereoCalibration) -> np.ndarray:
    """f B / Z (doffs = 0 on this rig); +inf where the depth is unknown/infinite (Middlebury)."""
    z = np.asarray(depth_m, np.float64)
    d = calib.disparity_from_depth(z)
    d[~np.isfinite(z) | ~(z > 0)] = np.inf
    return d
