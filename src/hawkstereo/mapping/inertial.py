"""IMU preintegration between keyframes for the visual-inertial odometry (GTSAM, ``--poses vio``).

The navigation state is the IMU's body, where GTSAM's preintegration is exact; the odometry's camera poses go
through ``T_body_camera`` on the way in and out (`tracking.bundle_adjust`, `odometry._Tracker`). With the
camera as the navigation frame and the IMU in it through GTSAM's ``body_P_sensor`` (as before 2026-12-18) the
lever arm's velocity is not carried: on a rendered 1 m pass (noise-free IMU, 0.1 m lever arm) a 0.33 s step
was off by 1.1 mm and 6.5 mm/s against 0.01 mm and 0.08 mm/s with the body, and the IMU factors pulled `vio`
off `vo`'s track. World z is up, so gravity is ``MakeSharedU``'s -z. Noise densities
default to a MEMS IMU of the BMI270 class as the synthetic sequences model it (per-sample std at 200 Hz
times sqrt(1/200 s)); the biases are estimated by the CombinedImuFactor's random walk. `gravity_alignment`
re-estimates the world's gravity and the accelerometer bias from vision's keyframe poses once the rig has
turned (a start levelled by a biased accelerometer is tilted), and `relevel` turns the odometry's state level.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hawkstereo.sequences.base import ImuSamples
from hawkstereo.transforms import GRAVITY, invert


@dataclass(frozen=True)
class ImuNoise:
    gyro_density: float = 3e-4  # rad/s/sqrt(Hz)
    accel_density: float = 3e-3  # m/s^2/sqrt(Hz)
    gyro_walk: float = 3e-4  # rad/s^2/sqrt(Hz), bias random walk
    accel_walk: float = 3e-3  # m/s^3/sqrt(Hz)
    integration: float = 1e-4  # position integration error
    accel_offset: float = 0.2  # m/s^2, the accelerometer's zero-g offset (BMI270: 20 mg typ.), std


def imu_params(noise: ImuNoise = ImuNoise()):
    """GTSAM preintegration parameters with the IMU's body as the navigation frame."""
    import gtsam

    p = gtsam.PreintegrationCombinedParams.MakeSharedU(GRAVITY)
    eye = np.eye(3)
    p.setGyroscopeCovariance(noise.gyro_density**2 * eye)
    p.setAccelerometerCovariance(noise.accel_density**2 * eye)
    p.setIntegrationCovariance(noise.integration**2 * eye)
    p.setBiasOmegaCovariance(noise.gyro_walk**2 * eye)
    p.setBiasAccCovariance(noise.accel_walk**2 * eye)
    return p


def preintegrate(imu: ImuSamples, t0_ns: int, t1_ns: int, params, bias=None):
    """The IMU samples between two times, preintegrated (each sample held until the next; the ends cut)."""
    import gtsam

    pim = gtsam.PreintegratedCombinedMeasurements(params, bias if bias is not None else gtsam.imuBias.ConstantBias())
    t = imu.t_ns
    first = max(int(np.searchsorted(t, t0_ns, side="right")) - 1, 0)
    last = int(np.searchsorted(t, t1_ns, side="left"))
    for i in range(first, min(last, len(t))):
        start = max(int(t[i]), t0_ns)
        stop = min(int(t[i + 1]) if i + 1 < len(t) else t1_ns, t1_ns)
        if stop > start:
            pim.integrateMeasurement(imu.accel[i], imu.gyro[i], (stop - start) * 1e-9)
    return pim


RATE_HZ = (50.0, 5000.0)  # IMU rates preintegration is sane for (MEMS IMUs log 100-1000 Hz)


def rate_hz(imu: ImuSamples) -> float:
    return float(1e9 / np.median(np.diff(imu.t_ns))) if len(imu) >= 2 else 0.0


def imu_problem(seq, indices=None) -> str:
    """Why the recording's IMU cannot serve visual-inertial odometry over these frames ('' when it can): none,
    left out by the reader (stamps that do not increase), an implausible rate, frame times that do not
    increase (no preintegration runs backwards), or samples that do not cover the frames (on the IMU's clock:
    the declared camera-IMU offset applied)."""
    imu = seq.imu
    if imu is None:
        return seq.imu_refused or f"{seq.root}: this sequence has no IMU samples"
    if len(imu) < 2:
        return f"{seq.root}: the IMU has {len(imu)} sample(s)"
    if not RATE_HZ[0] <= rate_hz(imu) <= RATE_HZ[1]:
        return (
            f"{seq.root}: the IMU logs at {rate_hz(imu):.1f} Hz, outside {RATE_HZ[0]:g}-{RATE_HZ[1]:g} Hz: "
            "check its time stamps (ns?)"
        )
    idx = np.arange(len(seq.times_ns)) if indices is None else np.asarray(indices, int)
    times = seq.imu_frame_times()[idx]
    back = np.flatnonzero(np.diff(times) <= 0)
    if len(back):
        k = int(idx[back[0] + 1])
        return (
            f"{seq.root}: frame times do not increase (frame {k} at {seq.times_ns[k]} ns after "
            f"{seq.times_ns[idx[back[0]]]} ns): the IMU cannot be integrated between them"
        )
    if not covers(imu, times):
        return (
            f"{seq.root}: visual-inertial odometry needs IMU samples covering the frames ({times.min()}..{times.max()}"
            f" ns on the IMU clock); this sequence has them over {imu.t_ns[0]}..{imu.t_ns[-1]} ns"
        )
    return ""


def covers(imu: ImuSamples | None, times_ns: np.ndarray) -> bool:
    """The IMU spans the frames at a plausible rate (what ``vio`` needs)."""
    return (
        imu is not None
        and len(imu) >= 2
        and imu.t_ns[0] <= times_ns.min()
        and imu.t_ns[-1] >= times_ns.max()
        and RATE_HZ[0] <= rate_hz(imu) <= RATE_HZ[1]
    )


# ---------------------------------------------------------------- the world's gravity, re-estimated once the rig turns

RELEVEL_TURN_RAD = math.pi / 2  # heading turned since the last alignment that makes a new one


@dataclass(frozen=True)
class GravityAlignment:
    rotation: np.ndarray  # 3x3: applied to the world (poses, points, velocities), gravity is -z again
    gravity: np.ndarray  # the gravity the keyframes and the IMU agree on, in the world before the rotation
    accel_bias: np.ndarray  # body frame, m/s^2
    velocities: np.ndarray  # Kx3 world (before the rotation), per body pose
    tilt_deg: float  # the angle between that gravity and the world's -z


def gravity_alignment(
    T_world_body: np.ndarray, times_ns: np.ndarray, imu: ImuSamples, gyro_bias=None, noise: ImuNoise = ImuNoise()
) -> GravityAlignment | None:
    """The world's gravity direction and the accelerometer bias from body poses (vision's) and the IMU between
    them, by linear least squares (the alignment of VINS-Mono's initialisation, with the poses' scale known).

    Why: the start is levelled by the accelerometer's mean, which holds its bias: a 20 mg offset tilts the world
    by up to 1.1 deg, which nothing in a sliding window can undo, and the bias estimate must then turn with the
    rig to explain it (measured on the rendered loop: the x bias wandering 0 -> 0.74 m/s^2 against a true 0.25).
    The two separate once the heading changes (a bias turns with the body, a tilt stays in the world).
    Between consecutive poses i, j (rotations R from vision, the gyro only inside the interval):
    R_i^T (p_j - p_i - v_i dt - g dt^2/2) = dP + Jp b and R_i^T (v_j - v_i - g dt) = dV + Jv b, linear in the
    velocities, g's horizontal parts (its vertical one held: a tilt is small) and b (the accelerometer bias,
    constant); g is then scaled to GRAVITY and b, v solved again.
    None when fewer than three poses."""
    from scipy.spatial.transform import Rotation

    n = len(T_world_body)
    gyro_bias = np.zeros(3) if gyro_bias is None else np.asarray(gyro_bias, float)
    if n < 3:
        return None
    rows, rhs, weights = [], [], []
    nx = 3 * n + 6  # velocities, g, b
    sigma_p = 0.01  # m: a keyframe position from stereo BA (the IMU's own error is far smaller over 0.5 s)
    sigma_rot = 0.002  # rad: a keyframe attitude from stereo BA
    for i in range(n - 1):
        dt = (times_ns[i + 1] - times_ns[i]) * 1e-9
        dR, dV, dP, Jv, Jp = _preintegrate_linear(imu, int(times_ns[i]), int(times_ns[i + 1]), gyro_bias)
        Ri, pi, pj = T_world_body[i][:3, :3], T_world_body[i][:3, 3], T_world_body[i + 1][:3, 3]
        # position: R_i^T (- v_i dt - g dt^2 / 2) - Jp b = dP - R_i^T (p_j - p_i)
        A = np.zeros((3, nx))
        A[:, 3 * i : 3 * i + 3] = -Ri.T * dt
        A[:, 3 * n : 3 * n + 3] = -Ri.T * dt * dt / 2
        A[:, 3 * n + 3 :] = -Jp
        rows.append(A), rhs.append(dP - Ri.T @ (pj - pi)), weights.append(np.full(3, 1 / sigma_p))
        # velocity: R_i^T (v_j - v_i - g dt) - Jv b = dV
        A = np.zeros((3, nx))
        A[:, 3 * (i + 1) : 3 * (i + 1) + 3] = Ri.T
        A[:, 3 * i : 3 * i + 3] = -Ri.T
        A[:, 3 * n : 3 * n + 3] = -Ri.T * dt
        A[:, 3 * n + 3 :] = -Jv
        sigma_v = noise.accel_density * math.sqrt(dt) + GRAVITY * dt * sigma_rot  # gravity through a tilt error
        rows.append(A), rhs.append(dV), weights.append(np.full(3, 1 / sigma_v))
    A, y, w = np.vstack(rows), np.concatenate(rhs), np.concatenate(weights)
    # g's vertical part is held at -GRAVITY (a small tilt moves it at second order): a rig that only yaws cannot
    # tell it from the bias along its up axis, the horizontal parts it can
    free = np.r_[0 : 3 * n + 2, 3 * n + 3 : nx]
    x = np.linalg.lstsq(A[:, free] * w[:, None], (y + GRAVITY * A[:, 3 * n + 2]) * w, rcond=None)[0]
    g = np.array([x[3 * n], x[3 * n + 1], -GRAVITY])
    if not np.isfinite(g).all():
        return None
    g = GRAVITY * g / np.linalg.norm(g)
    keep = np.r_[0 : 3 * n, 3 * n + 3 : nx]  # g fixed: velocities and bias again
    x2 = np.linalg.lstsq(A[:, keep] * w[:, None], (y - A[:, 3 * n : 3 * n + 3] @ g) * w, rcond=None)[0]
    rot, _ = Rotation.align_vectors([[0, 0, -1.0]], [g / GRAVITY])
    tilt = float(np.degrees(np.arccos(np.clip(-g[2] / GRAVITY, -1, 1))))
    return GravityAlignment(rot.as_matrix(), g, x2[3 * n :], x2[: 3 * n].reshape(n, 3), tilt)


def _preintegrate_linear(imu: ImuSamples, t0_ns: int, t1_ns: int, gyro_bias):
    """Rotation, velocity and position change of the body between two times from the IMU (gyro bias removed,
    each sample held until the next), and their Jacobians in a constant accelerometer bias: (dR, dV, dP, Jv, Jp),
    exact for the held samples since the rotations do not depend on that bias."""
    from scipy.spatial.transform import Rotation

    t = imu.t_ns
    first = max(int(np.searchsorted(t, t0_ns, side="right")) - 1, 0)
    last = int(np.searchsorted(t, t1_ns, side="left"))
    R, dV, dP = np.eye(3), np.zeros(3), np.zeros(3)
    Jv, Jp = np.zeros((3, 3)), np.zeros((3, 3))
    idx = np.arange(first, min(last, len(t)))
    if not len(idx):
        return R, dV, dP, Jv, Jp
    nxt = np.append(t[idx[:-1] + 1], t[idx[-1] + 1] if idx[-1] + 1 < len(t) else t1_ns)
    hs = (np.minimum(nxt, t1_ns) - np.maximum(t[idx], t0_ns)) * 1e-9
    turns = Rotation.from_rotvec((imu.gyro[idx] - gyro_bias) * np.maximum(hs, 0)[:, None]).as_matrix()
    for i, h, dR in zip(idx, hs, turns):
        if h <= 0:
            continue
        a = R @ imu.accel[i]
        dP = dP + dV * h + 0.5 * a * h * h
        Jp = Jp + Jv * h - 0.5 * R * h * h
        dV = dV + a * h
        Jv = Jv - R * h
        R = R @ dR
    return R, dV, dP, Jv, Jp


RELEVEL_KEYFRAMES = 60  # the alignment's span: the last keyframes (the turn that made it observable among them)


def relevel(tr, since: int, kf: int, turn_rad: float = RELEVEL_TURN_RAD):
    """Re-level the odometry's state (``tr``: the tracker's keyframe poses, landmarks, velocities and biases) when
    the heading has turned ``turn_rad`` between keyframes ``since`` and ``kf``: the world turned by
    `gravity_alignment` over the last RELEVEL_KEYFRAMES keyframes, the biases' accelerometer part set to its
    estimate. Returns (the world's rotation | None when the alignment was not kept, a JSON-safe record) or None
    when not turned enough."""
    import gtsam

    T_bc_inv = invert(tr.inertial["T_body_camera"]) if "T_body_camera" in tr.inertial else None
    if T_bc_inv is None or kf - since < 2:
        return None
    body = {k: tr.kf_pose[k] @ T_bc_inv for k in range(since, kf + 1)}
    yaw = np.unwrap([math.atan2(T[1, 0], T[0, 0]) for T in body.values()])
    if float(np.abs(np.diff(yaw)).sum()) < turn_rad:
        return None
    keys = list(range(max(0, kf - RELEVEL_KEYFRAMES + 1), kf + 1))
    poses = np.array([tr.kf_pose[k] @ T_bc_inv for k in keys])
    times = np.array([tr.inertial["times"][tr.kf_frame[k]] for k in keys], np.int64)
    gyro_bias = tr.kf_bias[kf].gyroscope() if kf in tr.kf_bias else None
    found = gravity_alignment(poses, times, tr.inertial["imu"], gyro_bias)
    # a level start is off by at most the accelerometer's offset over g: a larger tilt is a degenerate motion's
    # answer (3 standard deviations of the offset allowed), not kept
    limit = float(np.degrees(np.arctan(3 * ImuNoise().accel_offset / GRAVITY)))
    if found is None or found.tilt_deg > limit:
        tilt = None if found is None else round(found.tilt_deg, 4)
        return None, {"keyframes": len(keys), "tilt_deg": tilt, "applied": False, "limit_deg": round(limit, 2)}
    R = found.rotation
    for k, T in tr.kf_pose.items():
        tr.kf_pose[k] = np.block([[R @ T[:3, :3], (R @ T[:3, 3])[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]])
    for k, p in tr.landmarks.items():
        tr.landmarks[k] = R @ p
    for k, v in tr.kf_vel.items():
        tr.kf_vel[k] = R @ np.asarray(v, float)
    for k, b in tr.kf_bias.items():
        tr.kf_bias[k] = gtsam.imuBias.ConstantBias(found.accel_bias, b.gyroscope())
    info = {
        "keyframes": len(keys),
        "tilt_deg": round(found.tilt_deg, 4),
        "accel_bias": np.round(found.accel_bias, 4).tolist(),
        "applied": True,
    }
    return R, info
