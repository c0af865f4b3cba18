"""Where each frame was: poses from the truth/INS, from the IMU, and ICP refinement against the map
(the cameras' own visual(-inertial) odometry, `vo` and `vio`, is in mapping/odometry.py).

Every source returns world-from-camera 4x4 poses, one per frame, NaN where it has none.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from hawkstereo.errors import HawkStereoError
from hawkstereo.sequences.base import ImuSamples, StereoSequence
from hawkstereo.transforms import GRAVITY, integrate_gyro, invert, make_pose

POSE_SOURCES = ("auto", "gt", "vio", "vo", "imu", "icp", "gt+icp", "imu+icp")  # vo, vio: mapping/odometry.py


@dataclass(frozen=True)
class ImuAttitude:
    """Body attitude from gyroscope integration (the paper's hovering, yawing UAV)."""

    poses: np.ndarray  # Nx4x4 world-from-camera
    gyro_bias: np.ndarray  # rad/s, estimated from the still start (zeros if it was not still)
    still: bool
    note: str


def still_window(imu: ImuSamples, start_ns: int, window_s: float) -> np.ndarray:
    """Samples of the interval before the first frame, or of the first ``window_s`` seconds."""
    before = imu.t_ns < start_ns
    if before.sum() >= 20:
        return before
    return imu.t_ns <= imu.t_ns[0] + window_s * 1e9


def imu_attitude(
    seq: StereoSequence, still_s: float = 0.25, anchor: tuple[int, np.ndarray] | None = None
) -> ImuAttitude:
    """Attitude of every frame from the gyroscope, position held (a hovering UAV).

    Bias: the mean rate over the still start (the interval before the first frame when the IMU
    log starts earlier, else the first ``still_s`` seconds), used only when those samples look
    still (mean specific force within 3 % of g, rates shaking by noise or vibration only). ``anchor`` = (frame, pose):
    that frame takes that pose (the first true pose, when there is one, so maps can be scored in
    the truth's frame); without one the first frame is level by the accelerometer's gravity,
    with yaw 0, at the origin.
    Position from double-integrating the accelerometer is not sane over seconds (a 0.05 m/s^2
    bias is 3.6 m after 12 s), so it is held.
    """
    imu = seq.imu
    if imu is None or len(imu) < 2:
        raise HawkStereoError(seq.imu_refused or f"{seq.root}: --poses imu needs IMU samples (imu.csv / imu0/data.csv)")
    times = seq.imu_frame_times()  # on the IMU's clock (the declared camera-IMU offset)
    if times.min() < imu.t_ns[0] or times.max() > imu.t_ns[-1]:
        raise HawkStereoError(
            f"{seq.root}: the IMU samples ({imu.t_ns[0]}..{imu.t_ns[-1]} ns) do not cover the "
            f"frames ({times[0]}..{times[-1]} ns)"
        )
    window = still_window(imu, int(times.min()), still_s)
    rates, forces = imu.gyro[window], imu.accel[window]
    # still = the mean specific force is g and the rates only shake: sensor noise, or the rotors'
    # vibration of a vehicle standing or hovering (EuRoC's MAV: 0.08 rad/s std). The mean rate is then
    # the bias, which is large on some IMUs (EuRoC's reads 0.08 rad/s about z at rest).
    still = bool(
        len(rates) >= 10
        and np.all(rates.std(0) < 0.1)
        and np.all(forces.std(0) < 1.5)
        and abs(np.linalg.norm(forces.mean(0)) / GRAVITY - 1) < 0.03
    )
    bias = rates.mean(0) if still else np.zeros(3)
    note = (
        f"gyro bias {np.round(bias, 5).tolist()} rad/s from {int(window.sum())} still samples"
        if still
        else "no still start found: gyro bias not removed"
    )
    R_imu = integrate_gyro(imu.t_ns, imu.gyro - bias)
    # attitude at the frame times: slerp between IMU samples
    from scipy.spatial.transform import Slerp

    R_frames = Slerp(imu.t_ns.astype(np.float64), R_imu)(times.astype(np.float64))
    T_bc = seq.T_body_camera
    if anchor is not None:
        R_first = R_frames[anchor[0]]
        T_wb0 = anchor[1] @ invert(T_bc)
    else:
        R_first = R_frames[0]
        g_body = forces.mean(0)  # the accelerometer reads +g along body up when still
        R_level, _ = Rotation.align_vectors([[0, 0, 1]], [g_body / np.linalg.norm(g_body)])
        T_wb0 = make_pose(R_level.as_matrix(), np.zeros(3))
    poses = np.array(
        [make_pose(T_wb0[:3, :3] @ (R_first.inv() * R).as_matrix(), T_wb0[:3, 3]) @ T_bc for R in R_frames]
    )
    return ImuAttitude(poses, bias, still, note)


@dataclass(frozen=True)
class IcpResult:
    pose: np.ndarray  # world-from-camera after refinement (the prior when rejected)
    accepted: bool
    fitness: float
    inlier_rmse_m: float
    reason: str


def refine_icp(
    source_cam,
    target_pcd,
    prior: np.ndarray,
    *,
    voxel_m: float,
    max_correction_m: float = 1.0,
    max_correction_deg: float = 10.0,
    min_fitness: float = 0.3,
    keep_rotation: bool = False,
) -> IcpResult:
    """Point-to-plane ICP (Open3D) of one frame's camera-frame points onto the map, coarse to fine.

    ``keep_rotation``: refine the translation only and keep the prior's attitude, for priors whose
    attitude is better than ICP's (the IMU's: on foliage, 6-DoF ICP turned a 1.4 deg attitude
    error into 23 deg on the synthetic orchard, docs/map.md).

    6-DoF ICP minimises a Tukey-weighted point-to-plane cost (a robust kernel: points of another
    surface within the correspondence distance, foliage that moved, do not pull the pose).

    Gate: the geometry must constrain every direction of the motion solved for (a lone plane
    leaves two translations and a rotation free: ICP then reports fitness 1.0 for any slide along
    it), the fine stage's fitness (share of frame points with a map point within the
    correspondence distance) at least ``min_fitness``, its inlier RMSE under half that distance,
    and a correction no larger than the prior can be wrong by; otherwise the prior is kept and
    the reason reported.
    """
    import open3d as o3d

    reg = o3d.pipelines.registration
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(source_cam, np.float64)))
    src = src.voxel_down_sample(2 * voxel_m)
    if len(src.points) < 50 or len(target_pcd.points) < 50:
        return IcpResult(prior, False, 0.0, float("nan"), "too few points to align")
    src.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=6 * voxel_m, max_nn=30))
    pose = prior
    for distance in (12 * voxel_m, 4 * voxel_m):
        if keep_rotation:
            pose = _translation_icp(src, target_pcd, pose, distance)
            if pose is None:
                return IcpResult(prior, False, 0.0, float("nan"), "geometry constrains the translation poorly")
            result = reg.evaluate_registration(src, target_pcd, distance, pose)
        else:
            result = reg.registration_icp(
                src,
                target_pcd,
                distance,
                pose,
                reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=distance / 2)),
                reg.ICPConvergenceCriteria(max_iteration=30),
            )
            pose = result.transformation
    if not keep_rotation:
        weak = unconstrained(src, target_pcd, pose, 4 * voxel_m)
        if weak:
            return IcpResult(prior, False, float(result.fitness), float(result.inlier_rmse), weak)
    delta = invert(prior) @ pose
    moved_m = float(np.linalg.norm(delta[:3, 3]))
    turned_deg = float(np.degrees(Rotation.from_matrix(delta[:3, :3]).magnitude()))
    fitness, rmse = float(result.fitness), float(result.inlier_rmse)
    if fitness < min_fitness:
        reason = f"fitness {fitness:.2f} < {min_fitness}"
    elif rmse > 2 * voxel_m:
        reason = f"inlier RMSE {rmse:.3f} m > {2 * voxel_m:.3f} m"
    elif moved_m > max_correction_m or turned_deg > max_correction_deg:
        reason = f"correction {moved_m:.2f} m / {turned_deg:.1f} deg too large"
    else:
        return IcpResult(np.asarray(pose), True, fitness, rmse, "")
    return IcpResult(prior, False, fitness, rmse, reason)


def _translation_icp(src, target, pose: np.ndarray, distance: float, iterations: int = 15) -> np.ndarray | None:
    """Point-to-plane ICP over the translation alone, on Open3D's correspondences: each step solves
    sum (n . (R p + t + dt - q))^2 for dt, a 3x3 linear system. None when the normals leave a
    direction unconstrained (a lone plane): the translation along it would be a guess."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    src_xyz, tgt_xyz, normals = np.asarray(src.points), np.asarray(target.points), np.asarray(target.normals)
    pose = np.array(pose, float)
    for _ in range(iterations):
        corr = np.asarray(reg.evaluate_registration(src, target, distance, pose).correspondence_set)
        if len(corr) < 50:
            return pose
        p = src_xyz[corr[:, 0]] @ pose[:3, :3].T + pose[:3, 3]
        n = normals[corr[:, 1]]
        r = np.einsum("ij,ij->i", p - tgt_xyz[corr[:, 1]], n)
        A = n.T @ n
        if np.linalg.eigvalsh(A)[0] < MIN_CONSTRAINT * len(corr):
            return None
        step = np.linalg.solve(A, -(n * r[:, None]).sum(axis=0))
        pose[:3, 3] += step
        if np.linalg.norm(step) < 1e-4:
            break
    return pose


# Smallest share of the correspondences' point-to-plane information a direction of motion must have
# (an eigenvalue of sum n n^T over their count: 1/3 for normals spread evenly, 0 for one plane).
MIN_CONSTRAINT = 0.02


def unconstrained(src, target, pose: np.ndarray, distance: float) -> str:
    """Why the correspondences of ``src`` (at ``pose``) on ``target`` leave a direction of 6-DoF motion
    free ('' when none): the eigenvalues of the point-to-plane information, translation block
    sum n n^T and rotation block sum (p x n)(p x n)^T about the points' centroid (scaled by their spread)."""
    import open3d as o3d

    corr = np.asarray(o3d.pipelines.registration.evaluate_registration(src, target, distance, pose).correspondence_set)
    if len(corr) < 50:
        return "too few correspondences to judge the geometry"
    p = np.asarray(src.points)[corr[:, 0]] @ pose[:3, :3].T + pose[:3, 3]
    n = np.asarray(target.normals)[corr[:, 1]]
    if np.linalg.eigvalsh(n.T @ n)[0] < MIN_CONSTRAINT * len(corr):
        return "geometry constrains the translation poorly (one plane?)"
    centred = p - p.mean(axis=0)
    spread = np.sqrt((centred**2).sum(axis=1).mean())
    lever = np.cross(centred / spread, n)
    if np.linalg.eigvalsh(lever.T @ lever)[0] < MIN_CONSTRAINT * len(corr):
        return "geometry constrains the rotation poorly (one plane or a line?)"
    return ""
