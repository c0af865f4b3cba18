"""A cheap exact renderer for odometry tests: a stereo rig inside a textured box room (ray cast per pixel).

Every wall, the floor and the ceiling carry a random blob texture of their own (planar, so the depth of each pixel is
exact); the right view is the left camera moved by the baseline along its x axis. World z up, poses
world-from-camera (OpenCV camera axes), as ``hawkstereo.transforms`` has them.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.spatial.transform import Rotation

from hawkstereo.calib import StereoCalibration
from hawkstereo.transforms import body_from_camera, make_pose

ROOM = np.array([[-5.0, 5.0], [-4.0, 4.0], [-1.2, 2.0]])  # x, y, z bounds, metres
PX_PER_M = 80.0  # texture pixels per metre of wall


def room_calib(size=(200, 320), fx=220.0, baseline_m=0.2) -> StereoCalibration:
    h, w = size
    return StereoCalibration(fx, fx, (w - 1) / 2, (h - 1) / 2, baseline_m, width=w, height=h)


@functools.lru_cache(maxsize=2)
def texture(seed=0, size=1024) -> np.ndarray:
    """Six random blob textures (6 x size x size float32), one per face: one shared texture would repeat
    across the walls, and a repeated pattern is a false loop closure waiting to happen."""
    import cv2

    rng = np.random.default_rng(seed)
    faces = []
    for _ in range(6):
        out = np.zeros((size, size), np.float32)
        for sigma, weight in ((1.5, 1.0), (4.0, 1.5), (12.0, 1.0)):
            noise = cv2.GaussianBlur(rng.random((size, size)).astype(np.float32), (0, 0), sigma)
            out += weight * (noise - noise.mean()) / noise.std()
        faces.append((out - out.min()) / (out.max() - out.min()) * 255)
    return np.stack(faces).astype(np.float32)


def render(pose: np.ndarray, calib: StereoCalibration, tex: np.ndarray) -> np.ndarray:
    """The grey uint8 view of the room from a world-from-camera pose."""
    import cv2

    h, w = calib.height, calib.width
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    rays = np.stack([(u - calib.cx) / calib.fx, (v - calib.cy) / calib.fy, np.ones_like(u)], -1) @ pose[
        :3, :3
    ].T.astype(np.float32)
    o = pose[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_axis = np.stack(
            [(np.where(rays[..., a] > 0, ROOM[a, 1], ROOM[a, 0]) - o[a]) / rays[..., a] for a in range(3)]
        )
    t_axis = np.where(np.isfinite(t_axis) & (t_axis > 0), t_axis, np.inf)
    face = np.argmin(t_axis, axis=0)
    t = np.take_along_axis(t_axis, face[None], 0)[0]
    p = o + rays * t[..., None]
    # texture coordinates: the two in-plane coordinates of the face, each face offset in the texture
    other = np.array([[1, 2], [0, 2], [0, 1]])[face]
    a = np.take_along_axis(p, other[..., :1], -1)[..., 0]
    b = np.take_along_axis(p, other[..., 1:], -1)[..., 0]
    side = np.where(rays[np.arange(h)[:, None], np.arange(w)[None], face] > 0, 1, 0)
    index = face * 2 + side  # which of the six faces
    centre = tex.shape[-1] / 2  # the room's faces (at most 10 m = 800 px) fit inside one texture: no repeat
    mapx, mapy = (a * PX_PER_M + centre).astype(np.float32), (b * PX_PER_M + centre).astype(np.float32)
    img = np.zeros((h, w), np.float32)
    for f in np.unique(index):
        sampled = cv2.remap(tex[f], mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        img[index == f] = sampled[index == f]
    return np.clip(img, 0, 255).astype(np.uint8)


def render_pair(pose, calib, tex):
    right_pose = pose @ make_pose(np.eye(3), [calib.baseline_m, 0, 0])
    return render(pose, calib, tex), render(right_pose, calib, tex)


def rig_pose(x, y, yaw_deg, z=0.0) -> np.ndarray:
    """World-from-camera of a level, forward-looking camera at (x, y, z) heading ``yaw_deg``."""
    return make_pose(Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix(), [x, y, z]) @ body_from_camera()
