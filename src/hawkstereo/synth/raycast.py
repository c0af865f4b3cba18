"""An orchard of exact geometry for the map's tests and benchmarks: ground, trunks and crowns ray-cast with
Open3D's ``RaycastingScene`` (Embree), so a depth image of any pose costs milliseconds, not a Mitsuba render.

Depth images are exact (plus, on request, stereo-like noise that grows with the square of range, as
``sigma_Z = Z^2 sigma_d / (f B)``); the trunks and the free space between them are known exactly, which the
occupancy score needs. World z up, ground at z = 0; poses are world-from-camera with OpenCV axes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hawkstereo.calib import StereoCalibration
from hawkstereo.transforms import make_pose


@dataclass(frozen=True)
class Tree:
    x: float
    y: float
    radius: float  # trunk
    height: float  # trunk top = crown centre height minus crown radius
    crown_m: float  # crown (sphere) radius; 0 = none


@dataclass
class RaycastOrchard:
    trees: list[Tree]
    extent: tuple[float, float, float, float]  # ground x0, x1, y0, y1
    boxes: list[tuple] = None  # extra axis-aligned boxes (x0, y0, z0, x1, y1, z1)

    def scene(self):
        import open3d as o3d

        scene = o3d.t.geometry.RaycastingScene()
        x0, x1, y0, y1 = self.extent
        ground = o3d.geometry.TriangleMesh.create_box(x1 - x0, y1 - y0, 0.01).translate((x0, y0, -0.01))
        meshes = [ground]
        for t in self.trees:
            trunk = o3d.geometry.TriangleMesh.create_cylinder(t.radius, t.height, resolution=24)
            meshes.append(trunk.translate((t.x, t.y, t.height / 2)))
            if t.crown_m > 0:
                crown = o3d.geometry.TriangleMesh.create_sphere(t.crown_m, resolution=12)
                meshes.append(crown.translate((t.x, t.y, t.height + 0.8 * t.crown_m)))
        for b in self.boxes or ():
            box = o3d.geometry.TriangleMesh.create_box(b[3] - b[0], b[4] - b[1], b[5] - b[2])
            meshes.append(box.translate(b[:3]))
        for m in meshes:
            scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
        return scene

    def trunk_table(self) -> np.ndarray:
        """x, y, z_base, radius of every trunk (the layout of a synthetic sequence's trunks.csv)."""
        return np.array([[t.x, t.y, 0.0, t.radius] for t in self.trees], np.float64).reshape(-1, 4)


def orchard_row(length_m: float, *, spacing_m: float = 2.5, rows=(-2.5, 2.5), seed: int = 0, crowns: bool = True):
    """Trees along rows parallel to x (at the ``rows`` y positions), jittered by a few cm."""
    rng = np.random.default_rng(seed)
    trees = []
    for y in rows:
        for x in np.arange(spacing_m / 2, length_m, spacing_m):
            trees.append(
                Tree(
                    float(x + rng.normal(0, 0.05)),
                    float(y + rng.normal(0, 0.05)),
                    float(rng.uniform(0.07, 0.14)),
                    float(rng.uniform(1.0, 1.4)),
                    float(rng.uniform(0.8, 1.2)) if crowns else 0.0,
                )
            )
    margin = 20.0
    return RaycastOrchard(trees, (-margin, length_m + margin, -margin, margin))


def camera(width: int = 640, height: int = 400, fx: float = 441.25, baseline_m: float = 0.075) -> StereoCalibration:
    """An OAK-D at 400P (the synthetic sequences' camera)."""
    return StereoCalibration(fx, fx, (width - 1) / 2, (height - 1) / 2, baseline_m, width=width, height=height)


def looking(position, yaw_deg: float, pitch_down_deg: float = 0.0) -> np.ndarray:
    """World-from-camera pose at ``position`` looking along azimuth ``yaw_deg`` (0 = +x), tilted down."""
    yaw, pitch = np.radians(yaw_deg), np.radians(pitch_down_deg)
    forward = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), -np.sin(pitch)])
    right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    down = np.cross(forward, right)
    return make_pose(np.stack([right, down, forward], axis=1), np.asarray(position, np.float64))


def depth_image(scene, calib: StereoCalibration, pose: np.ndarray) -> np.ndarray:
    """Exact depth (z along the optical axis, metres, NaN where nothing is hit) seen from ``pose``."""
    import open3d as o3d

    # Open3D casts through (u + 0.5, v + 0.5); the project's pixel u sits at u (geometry.backproject)
    K = np.array([[calib.fx, 0, calib.cx + 0.5], [0, calib.fy, calib.cy + 0.5], [0, 0, 1]])
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        o3d.core.Tensor(K), o3d.core.Tensor(np.linalg.inv(pose)), calib.width, calib.height
    )
    t_hit = scene.cast_rays(rays)["t_hit"].numpy()
    direction = rays.numpy()[..., 3:]
    # t_hit is along the (unnormalised) ray direction; depth is its component along the optical axis
    z = t_hit * (direction @ pose[:3, 2])
    return np.where(np.isfinite(z), z, np.nan).astype(np.float32)


def stereo_noise(depth: np.ndarray, calib: StereoCalibration, sigma_d_px: float, rng) -> np.ndarray:
    """Depth with the error of a disparity error of ``sigma_d_px`` (Gaussian in disparity)."""
    fb = calib.fx * calib.baseline_m
    with np.errstate(divide="ignore", invalid="ignore"):
        d = fb / depth + rng.normal(0, sigma_d_px, depth.shape)
        return np.where(d > 0, fb / d, np.nan).astype(np.float32)


@dataclass(frozen=True)
class PassFrame:
    pose: np.ndarray  # 4x4 world-from-camera
    cam: np.ndarray  # Nx3 noisy, gated points in the camera frame
    sigma_m: np.ndarray  # N depth standard deviations (the stereo model's)
    exact_world: np.ndarray  # the noise-free depth's points within reach, world frame


def noisy_pass(orchard: RaycastOrchard, frames: int, step_m: float, seed: int, gate):
    """A camera 1 m up driving along the row (5 m + ``step_m`` a frame, looking across it, 10 deg down), each
    frame's depth ray-cast exactly, then given stereo noise and gated as the map's clouds are (``gate``:
    `mapping.clouds.CloudGate`): what the fusion benchmarks feed the map, with its exact truth."""
    from hawkstereo.geometry import backproject
    from hawkstereo.mapping.clouds import max_range_m
    from hawkstereo.transforms import transform_points

    calib, scene, rng = camera(), orchard.scene(), np.random.default_rng(seed)
    reach = max_range_m(calib, gate)
    for k in range(frames):
        pose = looking((5.0 + k * step_m, 0.0, 1.0), 90.0, 10.0)
        exact = depth_image(scene, calib, pose)
        z = stereo_noise(exact, calib, gate.sigma_d_px, rng)
        r, c = np.nonzero(np.isfinite(z) & (z >= gate.min_depth_m) & (z <= reach))
        sigma = z[r, c].astype(np.float64) ** 2 * gate.sigma_d_px / (calib.fx * calib.baseline_m)
        cam = backproject(r, c, z[r, c], calib)
        r, c = np.nonzero(np.isfinite(exact) & (exact <= reach))
        yield PassFrame(pose, cam, sigma, transform_points(pose, backproject(r, c, exact[r, c], calib)))
