"""IMU preintegration between keyframes for the visual-inertial odometry (GTSAM, ``--poses vio``).

The navigation state is the (rectified left) camera: GTSAM's ``body_P_sensor`` is the IMU's pose in the
camera frame, ``inv(T_body_camera)``. World z is up, so gravity is ``MakeSharedU``'s -z. Noise densities
default to a MEMS IMU of the BMI270 class as the synthetic sequences model it (per-sample std at 200 Hz
times sqrt(1/200 s)); the biases are estimated by the CombinedImuFactor's random walk.
"""

from __future__ import annotations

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


def imu_params(T_body_camera: np.ndarray, noise: ImuNoise = ImuNoise()):
    import gtsam

    p = gtsam.PreintegrationCombinedParams.MakeSharedU(GRAVITY)
    eye = np.eye(3)
    p.setGyroscopeCovariance(noise.gyro_density**2 * eye)
    p.setAccelerometerCovariance(noise.accel_density**2 * eye)
    p.setIntegrationCovariance(noise.integration**2 * eye)
    p.setBiasOmegaCovariance(noise.gyro_walk**2 * eye)
    p.setBiasAccCovariance(noise.accel_walk**2 * eye)
    p.setBodyPSensor(gtsam.Pose3(invert(T_body_camera)))  # the IMU in the camera (navigation) frame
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
