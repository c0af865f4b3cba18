"""Stereo sequences over the orchard: a hovering UAV yawing through a full turn (``path="turn"``, the default), or a
ground robot driving along one row (``"row"``) or round a loop up one aisle and back down the next (``"loop"``;
`synth/paths.py`).

Sequence format (one folder)::

    left/NNNNNN.png, right/NNNNNN.png   8-bit mono frames (OAK-D sensor model)
    depth/NNNNNN.npy                    left z-depth, float32 metres, +inf = sky (unless --no-depth)
    calib.txt                           Middlebury layout (write_middlebury_calib), of these frames
    poses.csv                           t_ns, px, py, pz, qw, qx, qy, qz: world-from-camera (left
                                        camera, OpenCV axes x right, y down, z forward), world z up
    imu.csv                             t_ns, gx, gy, gz (rad/s), ax, ay, az (m/s^2), body frame,
                                        200 Hz, with noise and bias (accelerometer: specific force,
                                        reads +9.81 on z when hovering level)
    imu_truth.csv                       the same without noise and bias
    trunks.csv                          id, x, y, z_base, radius, height (world, metres)
    sequence.json                       body-from-camera transform, IMU noise and bias, frame times,
                                        lighting, seed, resolution, the format description

Body frame: x forward, y left, z up (FLU); world-from-body rotation is yaw about z with a
small hover wobble in roll and pitch. The stereo head looks forward, pitched down by
``camera_pitch_deg``, 10 cm ahead of the body origin.

The hover turn's trajectory is analytic: yaw(t) = yaw0 + 2 pi s(t), s(t) = t/T - sin(2 pi t/T) / (2 pi)
(rate zero at both ends), an optional move of ``move_m`` along the row (+y) with the same
s(t), and a few-centimetre hover wobble. Gyro and accelerometer truth come from the analytic
motion (angular velocity from the rotation's derivative, acceleration from the position's).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from hawkstereo.errors import HawkStereoError
from hawkstereo.synth.paths import ImuNoise
from hawkstereo.transforms import GRAVITY, body_from_camera, integrate_gyro, quaternion_wxyz


@dataclass(frozen=True)
class Trajectory:
    duration_s: float = 12.0
    start_m: tuple = (0.0, 0.0, 3.0)  # world position at t = 0
    yaw0_deg: float = 90.0
    move_m: float = 0.0
    wobble_m: float = 0.02
    wobble_deg: float = 0.5

    def s(self, t):
        T = self.duration_s
        return t / T - np.sin(2 * np.pi * t / T) / (2 * np.pi)

    def position(self, t) -> np.ndarray:
        t = np.asarray(t, float)
        w = self.wobble_m
        p = np.stack(
            [
                self.start_m[0] + w * np.sin(1.3 * t),
                self.start_m[1] + self.move_m * self.s(t) + w * np.sin(0.9 * t + 1.0),
                self.start_m[2] + w * np.sin(1.7 * t + 2.0),
            ],
            axis=-1,
        )
        return p

    def acceleration(self, t) -> np.ndarray:
        t = np.asarray(t, float)
        T, w = self.duration_s, self.wobble_m
        s_dd = (2 * np.pi / T) * np.sin(2 * np.pi * t / T) / T  # d2/dt2 of s(t)
        return np.stack(
            [
                -w * 1.3**2 * np.sin(1.3 * t),
                self.move_m * s_dd - w * 0.9**2 * np.sin(0.9 * t + 1.0),
                -w * 1.7**2 * np.sin(1.7 * t + 2.0),
            ],
            axis=-1,
        )

    def angles(self, t):
        t = np.asarray(t, float)
        yaw = math.radians(self.yaw0_deg) + 2 * np.pi * self.s(t)
        a = math.radians(self.wobble_deg)
        return yaw, a * np.sin(1.1 * t + 0.3), a * np.sin(0.8 * t + 1.7)  # yaw, pitch, roll

    def rotation(self, t) -> np.ndarray:
        """World-from-body rotation(s), R = Rz(yaw) Ry(pitch) Rx(roll)."""
        yaw, pitch, roll = np.broadcast_arrays(*self.angles(t))
        # intrinsic Z-Y-X: R = Rz(yaw) Ry(pitch) Rx(roll)
        return Rotation.from_euler("ZYX", np.stack([yaw, pitch, roll], axis=-1)).as_matrix()

    def angular_velocity_body(self, t, h: float = 1e-5) -> np.ndarray:
        """omega in the body frame: vee(R^T dR/dt), by a central difference of the analytic R."""
        t = np.asarray(t, float)
        R = self.rotation(t)
        dR = (self.rotation(t + h) - self.rotation(t - h)) / (2 * h)
        W = np.swapaxes(R, -1, -2) @ dR
        return (
            np.stack([W[..., 2, 1] - W[..., 1, 2], W[..., 0, 2] - W[..., 2, 0], W[..., 1, 0] - W[..., 0, 1]], axis=-1)
            / 2.0
        )


def imu_samples(
    traj: Trajectory,
    rate_hz: float = 200.0,
    noise: ImuNoise | None = ImuNoise(),  # noqa: B008 - a frozen dataclass
    rng: np.random.Generator | None = None,
) -> dict:
    """Gyro (rad/s) and accelerometer (specific force, m/s^2) in the body frame, true and measured."""
    n = int(round(traj.duration_s * rate_hz)) + 1
    t = np.arange(n) / rate_hz
    R = traj.rotation(t)
    gyro = traj.angular_velocity_body(t)
    f_world = traj.acceleration(t) - np.array([0.0, 0.0, -GRAVITY])
    accel = np.einsum("nji,nj->ni", R, f_world)  # R^T f
    out = {"t": t, "gyro_true": gyro, "accel_true": accel}
    if noise is not None:
        out.update(measured_imu(gyro, accel, noise, rng or np.random.default_rng(0)))
    else:
        out["gyro"], out["accel"] = gyro, accel
    return out


def measured_imu(gyro: np.ndarray, accel: np.ndarray, noise: ImuNoise, rng: np.random.Generator) -> dict:
    """What an IMU with ``noise`` reads of the true rates and specific forces (N x 3 each, one row a sample): a
    constant bias drawn once plus its random walk, and white noise. {gyro, accel, gyro_bias, accel_bias}."""
    n = len(gyro)
    bg = rng.normal(0, noise.gyro_bias_std, 3) + np.cumsum(rng.normal(0, noise.gyro_walk, (n, 3)), axis=0)
    ba = rng.normal(0, noise.accel_bias_std, 3) + np.cumsum(rng.normal(0, noise.accel_walk, (n, 3)), axis=0)
    return {
        "gyro": gyro + bg + rng.normal(0, noise.gyro_noise, (n, 3)),
        "accel": accel + ba + rng.normal(0, noise.accel_noise, (n, 3)),
        "gyro_bias": bg,
        "accel_bias": ba,
    }


def imu_csv_text(times_ns, gyro: np.ndarray, accel: np.ndarray) -> str:
    """An imu.csv (t_ns, gx, gy, gz, ax, ay, az) of the samples."""
    rows = ["t_ns,gx,gy,gz,ax,ay,az"] + [
        f"{int(t)},{g[0]:.7f},{g[1]:.7f},{g[2]:.7f},{a[0]:.6f},{a[1]:.6f},{a[2]:.6f}"
        for t, g, a in zip(times_ns, gyro, accel)
    ]
    return "\n".join(rows) + "\n"


def camera_poses(traj: Trajectory, times: np.ndarray, T_body_cam: np.ndarray) -> np.ndarray:
    """World-from-camera 4x4 for each time."""
    out = np.zeros((len(times), 4, 4))
    for i, t in enumerate(times):
        T_wb = np.eye(4)
        T_wb[:3, :3] = traj.rotation(t)
        T_wb[:3, 3] = traj.position(t)
        out[i] = T_wb @ T_body_cam
    return out


PATHS = ("turn", "row", "loop")
GROUND_STEP_M = 0.2  # default frame spacing of a ground path (5 frames/s at 1 m/s)


def _path(path, duration_s, height_m, move_m, length_m, speed_mps, imu_rate_hz):
    """(trajectory, IMU noise per sample, the rows' y extent or None for the default block) of a path."""
    if path == "turn":
        return Trajectory(duration_s=duration_s, start_m=(0.0, 0.0, height_m), move_m=move_m), ImuNoise(), None
    from hawkstereo.synth.paths import BMI270, GroundPath, ground_layout_range

    if path not in PATHS:
        raise HawkStereoError(f"--path '{path}' is unknown; use one of {', '.join(PATHS)}")
    if speed_mps <= 0:
        raise HawkStereoError(f"--speed must be positive, got {speed_mps}")
    length = length_m if length_m is not None else (20.0 if path == "row" else 16.0)
    if length <= 0:
        raise HawkStereoError(f"--length must be positive, got {length}")
    start = (0.0, 0.0, height_m)
    traj = GroundPath(kind=path, length_m=length, speed_mps=speed_mps, start_m=start)
    return traj, BMI270.per_sample(imu_rate_hz), ground_layout_range(traj)


def integrate_yaw(t: np.ndarray, gyro: np.ndarray, R0: np.ndarray | None = None) -> float:
    """Total (unwrapped) heading change from the gyro alone, radians (``t`` in seconds)."""
    R = integrate_gyro(np.round(np.asarray(t, float) * 1e9).astype(np.int64), np.asarray(gyro, float))
    if R0 is not None:
        R = Rotation.from_matrix(R0) * R
    m = R.as_matrix()
    heading = np.unwrap(np.arctan2(m[:, 1, 0], m[:, 0, 0]))
    return float(heading[-1] - heading[0])


def generate_sequence(
    out_dir: Path,
    *,
    frames: int | None = 36,
    duration_s: float = 12.0,
    lighting: str = "noon",
    planting: str = "orderly",
    seed: int = 0,
    height_m: float = 3.0,
    move_m: float = 0.0,
    path: str = "turn",
    length_m: float | None = None,
    speed_mps: float = 1.0,
    resolution: str = "400p",
    spp: int = 4,
    max_bounces: int = 2,
    camera_pitch_deg: float = 10.0,
    imu_rate_hz: float = 200.0,
    write_depth: bool = True,
    size_scale: float = 1.0,
    cache_dir: Path = Path(".hawkstereo_cache"),
    progress: bool = True,
) -> dict:
    """Render the sequence and write it in the format above; returns its sequence.json content.

    Frames are rendered directly on the output grid with a box pixel filter (for 400p: exactly
    the 2x2 mean of a 1280x800 render, up to Monte Carlo noise); sensor noise is that of the
    binned read-out. ``size_scale`` < 1 shrinks the images (tests). ``max_bounces``: the longest light
    path (`scene.scene_dict`; 2 = direct light only).
    """
    from rich.progress import Progress

    from hawkstereo.calib import write_middlebury_calib
    from hawkstereo.imageio import atomic_write_text, write_image, write_npy
    from hawkstereo.synth.camera import SensorModel, oakd_calibration
    from hawkstereo.synth.render import render_depth, render_radiance, right_pose
    from hawkstereo.synth.scene import load_scene, make_layout, sun_sky

    traj, noise, layout_range = _path(path, duration_s, height_m, move_m, length_m, speed_mps, imu_rate_hz)
    duration_s = traj.duration_s
    if frames is None:  # the hover turn's 36, a frame every 20 cm of a ground path
        frames = 36 if path == "turn" else int(round(traj.total_m / GROUND_STEP_M))
    if frames < 2:
        raise HawkStereoError("--frames must be at least 2")
    out_dir = Path(out_dir)
    calib = oakd_calibration(resolution)
    if size_scale != 1.0:
        calib = calib.scaled(size_scale)
    binned = resolution == "400p"
    T_bc = body_from_camera(camera_pitch_deg, (0.10, 0.0, 0.0))  # 10 cm ahead of the body origin
    times = np.arange(frames) * duration_s / frames  # a full turn: the last frame is one step short of 360 deg
    poses = camera_poses(traj, times, T_bc)
    layout = make_layout(seed, planting, **({} if layout_range is None else {"y_range_m": layout_range}))
    scene = load_scene(layout, sun_sky(lighting), cache_dir, max_bounces=max_bounces)
    sensor = SensorModel()
    with Progress(disable=not progress) as bar:
        task = bar.add_task("rendering sequence", total=frames)
        for i, T in enumerate(poses):
            names = [out_dir / "left" / f"{i:06d}.png", out_dir / "right" / f"{i:06d}.png"]
            names += [out_dir / "depth" / f"{i:06d}.npy"] if write_depth else []
            if all(n.is_file() for n in names):  # resume: a frame costs minutes at 32 spp; files are written atomically
                bar.advance(task)
                continue
            rng = np.random.default_rng([seed, 5, i])  # per frame, so a resumed render gives the same frames
            left = render_radiance(scene, T, calib, spp=spp, seed=2 * i)
            right = render_radiance(scene, right_pose(T, calib.baseline_m), calib, spp=spp, seed=2 * i + 1)
            exposure = sensor.auto_exposure(left)
            if binned:  # the binned read-out: 4 native pixels' charge averaged
                up = lambda r: np.repeat(np.repeat(r, 2, axis=0), 2, axis=1)  # noqa: E731
                img_l = sensor.capture(up(left), exposure, rng, binning=True)
                img_r = sensor.capture(up(right), exposure, rng, binning=True)
            else:
                img_l = sensor.capture(left, exposure, rng)
                img_r = sensor.capture(right, exposure, rng)
            write_image(names[0], img_l)
            write_image(names[1], img_r)
            if write_depth:
                write_npy(names[2], render_depth(scene, T, calib))
            bar.advance(task)
    write_middlebury_calib(calib, out_dir / "calib.txt")
    t_ns = lambda t: int(round(t * 1e9))  # noqa: E731
    lines = ["t_ns,px,py,pz,qw,qx,qy,qz"]
    for t, T in zip(times, poses):
        q = quaternion_wxyz(T[:3, :3])
        lines.append(f"{t_ns(t)},{T[0, 3]:.6f},{T[1, 3]:.6f},{T[2, 3]:.6f},{q[0]:.8f},{q[1]:.8f},{q[2]:.8f},{q[3]:.8f}")
    atomic_write_text(out_dir / "poses.csv", "\n".join(lines) + "\n")
    imu = imu_samples(traj, imu_rate_hz, noise, np.random.default_rng([seed, 6]))
    stamps = [t_ns(t) for t in imu["t"]]
    for name, g, a in (("imu.csv", imu["gyro"], imu["accel"]), ("imu_truth.csv", imu["gyro_true"], imu["accel_true"])):
        atomic_write_text(out_dir / name, imu_csv_text(stamps, g, a))
    trunk_rows = ["id,x,y,z_base,radius,height"] + [
        f"{k},{tr.x:.4f},{tr.y:.4f},0.0,{tr.trunk_radius:.4f},{tr.trunk_height:.4f}"
        for k, tr in enumerate(layout.trees)
    ]
    atomic_write_text(out_dir / "trunks.csv", "\n".join(trunk_rows) + "\n")
    info = {
        "format": "hawkstereo synthetic UAV sequence v1 (see hawkstereo.synth.sequence docstring / docs/synth.md)",
        "frames": frames,
        "duration_s": duration_s,
        "frame_times_s": times.tolist(),
        "resolution": resolution,
        "size": [calib.width, calib.height],
        "spp": spp,
        "max_bounces": max_bounces,
        "lighting": lighting,
        "planting": planting,
        "seed": seed,
        "trajectory": asdict(traj) if path == "turn" else traj.describe(),
        "T_body_camera": T_bc.tolist(),
        "camera_frame": "OpenCV (x right, y down, z forward); poses.csv = world-from-left-camera",
        "body_frame": "x forward, y left, z up; imu.csv in this frame",
        "world_frame": "z up, rows along +y, metres",
        "imu_rate_hz": imu_rate_hz,
        "imu_noise": asdict(noise),
        "gyro_bias_initial": imu["gyro_bias"][0].tolist(),
        "accel_bias_initial": imu["accel_bias"][0].tolist(),
        "calib": calib.to_dict(),
    }
    if path != "turn":  # the hover turn's sequence.json stays as it was
        from hawkstereo.synth.paths import BMI270

        info["path"] = path
        info["format"] = info["format"].replace("UAV", "ground robot")
        info["imu_noise_densities"] = asdict(BMI270)
        info["layout_y_range_m"] = list(layout_range)
    atomic_write_text(out_dir / "sequence.json", json.dumps(info, indent=1))
    return info


__all__ = [
    "Trajectory",
    "ImuNoise",
    "imu_samples",
    "body_from_camera",
    "camera_poses",
    "generate_sequence",
    "integrate_yaw",
    "quaternion_wxyz",
]


def rendered_once(out_dir: Path, case, cache_dir: Path, **settings) -> Path:
    """``out_dir`` holding the sequence of a benchmark ``case`` (a dataclass of `generate_sequence`'s
    settings, ``depth`` for ``write_depth``), rendered unless complete (sequence.json is written last;
    a stopped render resumes frame by frame). ``settings``: more `generate_sequence` keywords."""
    from dataclasses import asdict

    out_dir = Path(out_dir)
    if not (out_dir / "sequence.json").is_file():
        fields = asdict(case)
        fields["write_depth"] = fields.pop("depth")
        generate_sequence(out_dir, **fields, **settings, cache_dir=Path(cache_dir), progress=False)
    return out_dir
