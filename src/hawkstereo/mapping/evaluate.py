"""How good a map is, where there is truth: pose error (evo), distance to the true surface, field of view."""

from __future__ import annotations

import numpy as np

from hawkstereo.sequences.base import StereoSequence


def pose_errors(times_ns: np.ndarray, truth: np.ndarray, estimate: np.ndarray, align: bool = False) -> dict:
    """ATE (translation m, rotation deg) and frame-to-frame RPE of world-from-camera poses, with evo.

    No alignment by default: every pose source starts in the truth's frame (the IMU anchored at the
    first true pose), so the error is what the map inherits. ``align``: the estimate is first moved by
    the SE(3) transform that fits it best to the truth (Umeyama, no scale), the usual odometry ATE."""
    from evo import main_ape, main_rpe
    from evo.core.metrics import PoseRelation, Unit
    from evo.core.trajectory import PoseTrajectory3D

    ok = np.isfinite(truth).all(axis=(1, 2)) & np.isfinite(estimate).all(axis=(1, 2))
    if ok.sum() < 2:
        return {}
    t = times_ns[ok].astype(np.float64) * 1e-9
    ref = PoseTrajectory3D(poses_se3=list(truth[ok]), timestamps=t)
    est = PoseTrajectory3D(poses_se3=list(estimate[ok]), timestamps=t)
    if align:
        est.align(ref)
    out = {"frames": int(ok.sum())}
    relations = (("translation_m", PoseRelation.translation_part), ("rotation_deg", PoseRelation.rotation_angle_deg))
    for name, relation in relations:
        ape = main_ape.ape(ref, est, relation).stats
        rpe = main_rpe.rpe(ref, est, relation, delta=1, delta_unit=Unit.frames).stats
        out[f"ate_{name}"] = {"rmse": float(ape["rmse"]), "max": float(ape["max"])}
        out[f"rpe_{name}"] = {"rmse": float(rpe["rmse"]), "max": float(rpe["max"])}
    return out


def true_points(seq: StereoSequence, k: int, max_depth_m: float, step: int = 1):
    """Frame k's true depth within ``max_depth_m`` (every ``step``-th pixel), back-projected and put in the world
    by its true pose: (rows, cols, depth, world Nx3 float32), or None where the frame has no depth or pose."""
    from hawkstereo.geometry import backproject
    from hawkstereo.transforms import transform_points

    if not seq.depth_paths or seq.truth_poses is None or not np.isfinite(seq.truth_poses[k]).all():
        return None
    z = seq.true_depth(k)
    if z is None:
        return None
    z = z[::step, ::step]
    rows, cols = np.nonzero(np.isfinite(z) & (z <= max_depth_m))
    depth = z[rows, cols]
    rows, cols = rows * step, cols * step
    return rows, cols, depth, transform_points(seq.truth_poses[k], backproject(rows, cols, depth, seq.calib))


def truth_cloud(seq: StereoSequence, max_depth_m: float, step: int = 2, voxel_m: float = 0.02) -> np.ndarray | None:
    """The true surface seen by the frames: every true depth map, back-projected with the true poses."""
    import open3d as o3d

    if not seq.depth_paths or seq.truth_poses is None:
        return None
    acc = o3d.geometry.PointCloud()
    for k in range(len(seq)):
        frame = true_points(seq, k, max_depth_m, step)
        if frame is None:
            continue
        acc += o3d.geometry.PointCloud(o3d.utility.Vector3dVector(frame[3]))
        acc = acc.voxel_down_sample(voxel_m)
    return np.asarray(acc.points) if len(acc.points) else None


def surface_distance(map_xyz: np.ndarray, truth_xyz: np.ndarray) -> dict:
    """Distance of each map point to the nearest true-surface point (median, 90th percentile, share within 10 cm)."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(truth_xyz).query(map_xyz)
    return {
        "median_m": float(np.median(d)),
        "p90_m": float(np.percentile(d, 90)),
        "within_0.1m": float(np.mean(d <= 0.1)),
        "points": int(len(d)),
    }


def within_range(points: np.ndarray, positions: np.ndarray, range_m: float) -> np.ndarray:
    """Points within ``range_m`` of some camera position of the trajectory."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(positions).query(points)
    return d <= range_m


def world_up(seq, pose_source: str) -> np.ndarray:
    """The up direction of the world frame the map's poses are in. Truth and IMU poses are gravity-aligned
    (z up); ICP alone starts at the identity, so its world is the first camera's frame (OpenCV: y down),
    where up is the body's z seen from the camera: R_body_camera^T [0, 0, 1] (issue 20: the view of a
    17 deg camera read 360 deg when its azimuth was taken about the optical axis)."""
    if pose_source in ("gt", "imu", "gt+icp", "imu+icp"):
        return np.array([0.0, 0.0, 1.0])
    return np.asarray(seq.T_body_camera, np.float64)[:3, :3].T @ np.array([0.0, 0.0, 1.0])


def horizontal_fov_deg(
    points_world: np.ndarray, centre_xy, bin_deg: float = 1.0, min_points: int = 5, up=(0.0, 0.0, 1.0)
) -> float:
    """Degrees of azimuth about ``up`` through ``centre_xy`` (a point; only its position across ``up``
    counts) that hold at least ``min_points`` points (1-degree bins)."""
    if points_world is None or len(points_world) == 0:
        return 0.0
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    e1 = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    centre = np.zeros(3)
    centre[: len(centre_xy)] = np.asarray(centre_xy, np.float64)[:3]
    d = np.asarray(points_world, np.float64) - centre
    if up[2] == 1.0:  # the z-up world: x and y as before (e1, e2 would rotate the bins, not the span)
        e1, e2 = np.array([1.0, 0, 0]), np.array([0.0, 1, 0])
    az = np.degrees(np.arctan2(d @ e2, d @ e1)) % 360.0
    counts = np.bincount((az / bin_deg).astype(int), minlength=int(360 / bin_deg))
    return float((counts >= min_points).sum() * bin_deg)


def trunks_seen(truth_trunks, truth_xyz: np.ndarray, band_m=(0.25, 0.85), min_points: int = 20) -> np.ndarray:
    """Which true trunks the camera saw within range: true-surface points on the trunk in the height band."""
    from scipy.spatial import cKDTree

    tree = cKDTree(truth_xyz[:, :2])
    seen = []
    for x, y, z_base, radius in truth_trunks:
        idx = tree.query_ball_point([x, y], radius + 0.03)
        z = truth_xyz[idx, 2] - z_base if idx else np.zeros(0)
        seen.append(int(((z >= band_m[0]) & (z <= band_m[1])).sum()) >= min_points)
    return np.array(seen, bool)
