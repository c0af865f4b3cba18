"""Rigid transforms between the camera, body and world frames (4x4 homogeneous matrices).

Conventions, used by every room that moves points:
- camera: OpenCV, x right, y down, z forward (the rectified left camera);
- body: x forward, y left, z up (FLU; the paper's LiDAR frame is a body frame); the IMU's frame;
- world: z up, metres; a pose ``T_world_camera`` maps camera-frame points into the world.
Rotations go through scipy's ``Rotation`` (quaternions are w, x, y, z, w >= 0).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

GRAVITY = 9.81  # m/s^2, standard gravity as the IMU models use it


def make_pose(rotation: np.ndarray, translation) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = translation
    return T


def invert(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    return make_pose(R.T, -R.T @ t)


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Nx3 points through a 4x4 transform (float64 maths, float32 out). OpenCV's ``transform`` gives numpy's
    ``p @ R.T + t`` to the bit in half the time (measured on 200k points: 9 against 17-24 ms), without the BLAS
    threads a matrix product starts, which stall on busy cores."""
    import cv2

    p = np.ascontiguousarray(points, np.float64)
    if not p.size:
        return np.zeros(p.shape, np.float32)
    out = cv2.transform(p.reshape(-1, 1, 3), np.asarray(T, np.float64)[:3])
    return out.reshape(p.shape).astype(np.float32)


def world_to_camera(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Nx3 world points in the frame of a world-from-camera ``pose``: ``(p - t) @ R`` (float64) by OpenCV's
    ``transform`` (`transform_points`: no BLAS threads). Not to the bit: numpy's product rounds some values
    an ulp apart (1e-16 relative); the maps' carving was the same voxel for voxel on EuRoC and an orchard pass."""
    import cv2

    d = np.asarray(points, np.float64) - np.asarray(pose, np.float64)[:3, 3]
    if not d.size:
        return d.reshape(-1, 3)
    rotation = np.c_[np.asarray(pose, np.float64)[:3, :3].T, np.zeros(3)]
    return cv2.transform(np.ascontiguousarray(d).reshape(-1, 1, 3), rotation).reshape(d.shape)


def pose_from_quaternion(position, quat_wxyz) -> np.ndarray:
    return make_pose(Rotation.from_quat(np.asarray(quat_wxyz, float), scalar_first=True).as_matrix(), position)


def quaternion_wxyz(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix."""
    q = Rotation.from_matrix(np.asarray(R, float)).as_quat(scalar_first=True)
    return q if q[0] >= 0 else -q


def body_from_camera(pitch_down_deg: float = 0.0, offset_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Body(FLU)-from-camera(OpenCV) transform of a forward-looking camera pitched down by an angle.

    With no pitch: camera z (forward) = body x, camera x (right) = -body y, camera y (down) = -body z.
    """
    th = math.radians(pitch_down_deg)
    z_c = np.array([math.cos(th), 0.0, -math.sin(th)])
    x_c = np.array([0.0, -1.0, 0.0])
    y_c = np.cross(z_c, x_c)
    return make_pose(np.stack([x_c, y_c, z_c], axis=1), offset_m)


def interpolate_poses(
    times_ns: np.ndarray, poses: np.ndarray, query_ns: np.ndarray, max_gap_ns: float = 0.2e9
) -> np.ndarray:
    """Poses at ``query_ns``: linear in position, slerp in rotation; NaN where the query lies outside
    the poses' span or in a gap longer than ``max_gap_ns`` (a pose there would be invented)."""
    from scipy.spatial.transform import Slerp

    times = np.asarray(times_ns, np.float64)
    query = np.asarray(query_ns, np.float64)
    out = np.full((len(query), 4, 4), np.nan)
    if len(times) == 0:
        return out
    order = np.argsort(times)
    times, poses = times[order], np.asarray(poses)[order]
    exact = np.isin(query, times)  # a query at a sample needs no neighbour
    if len(times) == 1:
        out[exact] = poses[0]
        return out
    hi = np.clip(np.searchsorted(times, query), 1, len(times) - 1)
    inside = (query >= times[0]) & (query <= times[-1])
    ok = exact | (inside & (times[hi] - times[hi - 1] <= max_gap_ns))
    if not ok.any():
        return out
    slerp = Slerp(times, Rotation.from_matrix(poses[:, :3, :3]))
    q = query[ok]
    out[ok] = np.eye(4)
    out[ok, :3, :3] = slerp(q).as_matrix()
    for axis in range(3):
        out[ok, axis, 3] = np.interp(q, times, poses[:, axis, 3])
    return out


__all__ = [
    "make_pose",
    "invert",
    "transform_points",
    "pose_from_quaternion",
    "quaternion_wxyz",
    "body_from_camera",
    "interpolate_poses",
]


def integrate_gyro(t_ns: np.ndarray, gyro: np.ndarray) -> Rotation:
    """R_k = R_{k-1} exp([w dt]x), midpoint rates; R_0 = identity.

    The running product by a prefix scan (log2 N vectorised scipy products; the product is associative): one
    ``Rotation`` product per sample cost 0.4 ms, 1.6 s of the odometry's 10 s CPU on 36 frames of a 200 Hz IMU."""
    dt = np.diff(t_ns.astype(np.float64)) * 1e-9
    q = Rotation.from_rotvec(0.5 * (gyro[1:] + gyro[:-1]) * dt[:, None]).as_quat()  # x, y, z, w
    shift = 1
    while shift < len(q):  # q[i] becomes the product of the steps up to i, earlier ones on the left
        q[shift:] = (Rotation.from_quat(q[:-shift]) * Rotation.from_quat(q[shift:])).as_quat()
        shift *= 2
    return Rotation.from_quat(np.vstack([[0.0, 0.0, 0.0, 1.0], q]))
