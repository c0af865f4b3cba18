"""The synthetic ground paths (`synth sequence --path row|loop`): exact derivatives, a loop that closes, a moving
start, the BMI270 noise, and the IMU truth preintegrating to the path. No Mitsuba here except one tiny render."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hawkstereo.errors import HawkStereoError
from hawkstereo.synth.paths import BMI270, GroundPath, ground_layout_range
from hawkstereo.synth.sequence import ImuNoise, Trajectory, _path, camera_poses, imu_samples


@pytest.mark.parametrize("kind", ["row", "loop"])
def test_ground_paths_have_exact_derivatives(kind):
    """Velocity, acceleration and body rate against central differences of the position and rotation (whose
    own error at h = 1e-4 s is ~1e-8): the IMU truth comes from the analytic forms, so they must agree."""
    p = GroundPath(kind=kind, length_m=12.0)
    t, h = np.linspace(0.05, p.duration_s - 0.05, 97), 1e-4
    np.testing.assert_allclose((p.position(t + h) - p.position(t - h)) / (2 * h), p.velocity(t), atol=1e-7)
    np.testing.assert_allclose((p.velocity(t + h) - p.velocity(t - h)) / (2 * h), p.acceleration(t), atol=1e-6)
    R = p.rotation(t)
    W = np.swapaxes(R, -1, -2) @ (p.rotation(t + h) - p.rotation(t - h)) / (2 * h)
    omega = np.stack([W[:, 2, 1] - W[:, 1, 2], W[:, 0, 2] - W[:, 2, 0], W[:, 1, 0] - W[:, 0, 1]], axis=1) / 2
    np.testing.assert_allclose(omega, p.angular_velocity_body(t), atol=1e-7)


def test_the_loop_closes_after_tens_of_metres_and_drives_on_past_the_start():
    p = GroundPath(kind="loop", length_m=12.0)
    start, back = p.point([0.0, p.loop_m])
    np.testing.assert_allclose(back, start, atol=1e-9)  # the two U-turns' displacements cancel exactly
    psi, kappa = p.heading(np.array([0.0, p.loop_m]))
    assert psi[1] - psi[0] == pytest.approx(-2 * math.pi) and np.allclose(kappa, 0)
    # up the aisle at x = 0, across to the next aisle 4 m over, down it: the far end of the first straight
    np.testing.assert_allclose(p.point([12.0, 12.0 + p.turn_m, 24.0 + p.turn_m]), [[0, 12], [4, 12], [4, 0]], atol=1e-9)
    assert 40 < p.loop_m < 50 and p.total_m == pytest.approx(p.loop_m + 3.0)
    # the U-turns lie in headlands clear of the rows' trees (ground_layout_range keeps 2.5 m beyond the turns)
    y0, y1 = ground_layout_range(p)
    xy = p.point(np.linspace(0, p.total_m, 500))
    inside = (xy[:, 1] > y0) & (xy[:, 1] < y1)
    assert np.all(np.isclose(xy[inside, 0], 0, atol=1e-6) | np.isclose(xy[inside, 0], 4, atol=1e-6))


def test_the_rig_does_not_start_still():
    for kind in ("row", "loop"):
        p = GroundPath(kind=kind)
        speed = np.linalg.norm(p.velocity(np.linspace(0, p.duration_s, 400))[:, :2], axis=1)
        assert speed[0] == pytest.approx(1.15, abs=1e-9) and speed.min() > 0.8  # 1 m/s +- 15 %


def test_bmi270_noise_and_offsets_per_sample():
    """The densities of the BMI270 datasheet, turned into per-sample std at 200 Hz (density x sqrt(rate)); the
    drawn white noise has that std (within 3 % over 60 s x 3 axes)."""
    n = BMI270.per_sample(200.0)
    assert n.gyro_noise == pytest.approx(math.radians(0.007) * math.sqrt(200))  # 1.73e-3 rad/s
    assert n.accel_noise == pytest.approx(160e-6 * 9.80665 * math.sqrt(200))  # 0.0222 m/s^2
    assert n.gyro_bias_std == pytest.approx(math.radians(0.5)) and n.accel_bias_std == pytest.approx(0.196, abs=1e-3)
    walkless = ImuNoise(n.gyro_noise, n.gyro_bias_std, 0.0, n.accel_noise, n.accel_bias_std, 0.0)
    imu = imu_samples(GroundPath(kind="row", length_m=60.0), 200.0, walkless, np.random.default_rng(1))
    g = imu["gyro"] - imu["gyro_true"] - imu["gyro_bias"]
    a = imu["accel"] - imu["accel_true"] - imu["accel_bias"]
    assert g.std() == pytest.approx(n.gyro_noise, rel=0.03) and a.std() == pytest.approx(n.accel_noise, rel=0.03)


def test_imu_truth_preintegrates_to_the_path():
    """GTSAM preintegration of the noise-free IMU through the loop's first U-turn (12-18 s, up to 0.67 rad/s and
    0.6 m/s^2 of centripetal acceleration), from the true state, lands on the true body pose: within 2 cm and
    0.1 deg (what holding each 200 Hz sample until the next costs; 0.6 cm measured)."""
    import gtsam

    from hawkstereo.mapping.inertial import imu_params, preintegrate
    from hawkstereo.sequences.base import ImuSamples
    from hawkstereo.transforms import make_pose

    p = GroundPath(kind="loop", length_m=12.0)
    imu = imu_samples(p, 200.0, None)
    samples = ImuSamples(np.round(imu["t"] * 1e9).astype(np.int64), imu["gyro"], imu["accel"])
    t0, t1 = 12.0, 18.0
    pim = preintegrate(samples, int(t0 * 1e9), int(t1 * 1e9), imu_params())  # navigation frame = body
    start = gtsam.NavState(gtsam.Pose3(make_pose(p.rotation(t0), p.position(t0))), p.velocity(t0))
    end = pim.predict(start, gtsam.imuBias.ConstantBias())
    assert np.linalg.norm(end.pose().translation() - p.position(t1)) < 0.02
    turn = np.degrees(np.arccos(np.clip((np.trace(end.pose().rotation().matrix().T @ p.rotation(t1)) - 1) / 2, -1, 1)))
    assert turn < 0.1


def test_the_hover_turn_is_the_default_and_unchanged():
    traj, noise, layout = _path("turn", 12.0, 3.0, 0.0, None, 1.0, 200.0)
    assert traj == Trajectory(duration_s=12.0, start_m=(0.0, 0.0, 3.0)) and noise == ImuNoise() and layout is None
    with pytest.raises(HawkStereoError, match="--path 'spiral' is unknown"):
        _path("spiral", 12.0, 3.0, 0.0, None, 1.0, 200.0)
    with pytest.raises(HawkStereoError, match="--speed must be positive"):
        _path("row", 12.0, 1.0, 0.0, None, 0.0, 200.0)


def test_camera_poses_follow_the_ground_path():
    from hawkstereo.transforms import body_from_camera

    p = GroundPath(kind="row")
    T_bc = body_from_camera(10.0, (0.10, 0.0, 0.0))
    poses = camera_poses(p, np.array([0.0, 5.0]), T_bc)
    # the camera looks along the row (+y), 10 cm ahead of the body, 1 m up
    assert poses[0][:3, 2] @ [0, 1, 0] > 0.98 and poses[0][2, 3] == pytest.approx(1.0 + 0.01 * np.sin(0.4), abs=2e-3)


def test_a_tiny_loop_sequence_is_written(tmp_path):
    pytest.importorskip("mitsuba")
    from hawkstereo.sequences import open_sequence
    from hawkstereo.synth.sequence import generate_sequence

    info = generate_sequence(
        tmp_path / "seq",
        frames=2,
        path="loop",
        length_m=4.0,
        size_scale=0.125,
        spp=1,
        height_m=1.0,
        cache_dir=tmp_path / "cache",
        progress=False,
    )
    assert info["path"] == "loop" and info["trajectory"]["kind"] == "loop"
    assert info["imu_noise_densities"]["gyro_density"] == pytest.approx(math.radians(0.007))
    assert info["duration_s"] == pytest.approx(info["trajectory"]["total_m"], abs=1e-3)  # at 1 m/s
    seq = open_sequence(tmp_path / "seq")
    assert len(seq) == 2 and seq.imu is not None and seq.truth_poses is not None
    json.loads((tmp_path / "seq" / "sequence.json").read_text())
