"""Gravity and the accelerometer bias re-estimated from vision's poses and the IMU (mapping/inertial.py)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from hawkstereo.transforms import GRAVITY, make_pose
from test_odometry import analytic_body, analytic_imu


def test_gravity_alignment_separates_a_tilted_world_from_the_accelerometer_bias():
    """The analytic motion (accelerating, turning 135 deg in 3 s), its IMU with a 20-50 mg bias, and body poses
    in a world tilted by 1 deg (what levelling by a biased accelerometer gives): the alignment recovers the
    tilted gravity, the bias and the true velocities (exact samples: to 1e-3 of each)."""
    from hawkstereo.mapping.inertial import gravity_alignment

    imu = analytic_imu(3.1)
    bias = np.array([0.25, -0.1, 0.4])
    imu.accel[:] += bias
    times = np.arange(0, 3.01, 0.1)
    tilt = Rotation.from_euler("x", 1.0, degrees=True).as_matrix()
    poses = np.array([make_pose(tilt, np.zeros(3)) @ analytic_body(t) for t in times])
    found = gravity_alignment(poses, np.round(times * 1e9).astype(np.int64), imu)
    np.testing.assert_allclose(found.gravity, tilt @ [0, 0, -GRAVITY], atol=1e-3)
    np.testing.assert_allclose(found.accel_bias, bias, atol=1e-3)
    assert abs(found.tilt_deg - 1.0) < 1e-3
    np.testing.assert_allclose(found.rotation @ tilt, np.eye(3), atol=1e-5)  # the world turned level again
    velocity = np.array([tilt @ (np.array([0.5, 0.2, 0.0]) * t) for t in times])  # ACC t, in the tilted world
    np.testing.assert_allclose(found.velocities, velocity, atol=1e-3)


def test_gravity_alignment_needs_three_poses():
    from hawkstereo.mapping.inertial import gravity_alignment

    times = np.array([0, 100_000_000], np.int64)
    assert gravity_alignment(np.array([np.eye(4)] * 2), times, analytic_imu(0.2)) is None


def test_vio_relevels_a_start_tilted_by_the_accelerometer_bias(monkeypatch):
    """The rig of the analytic motion in the room, turning 126 deg in 2.9 s, its accelerometer biased by
    [0.3, -0.2, 0.3] m/s^2: levelled by that accelerometer the world is tilted by atan(0.36 / g) = 2.1 deg, and
    stays so without the re-levelling. With it, once the heading has turned a quarter turn, gravity and the
    bias are re-estimated and the whole trajectory turned: every frame's up is the truth's to within a quarter
    of that tilt, and the bias is found."""
    from hawkstereo.mapping import inertial
    from hawkstereo.mapping.odometry import estimate_trajectory
    from hawkstereo.transforms import body_from_camera
    from room import render_pair, room_calib, texture
    from test_odometry import rendered_sequence

    times = np.arange(30) * 0.1
    truth = [analytic_body(t) @ body_from_camera() for t in times]
    calib, tex = room_calib(), texture()
    seq = rendered_sequence(truth, pairs=[render_pair(T, calib, tex) for T in truth])
    seq.imu = analytic_imu(times[-1] + 0.05)
    bias = np.array([0.3, -0.2, 0.3])
    seq.imu.accel[:] += bias

    def tilts(poses):  # the angle between the estimate's world up and the truth's, seen from each camera
        a = np.einsum("nji,j->ni", poses[:, :3, :3], [0, 0, 1.0])
        b = np.einsum("nji,j->ni", np.array(truth)[:, :3, :3], [0, 0, 1.0])
        return np.degrees(np.arccos(np.clip(np.sum(a * b, 1), -1, 1)))

    levelled = result = estimate_trajectory(seq, loops=False, vio=True)
    applied = [a for a in result.report["gravity_alignments"] if a["applied"]]
    assert applied and np.allclose(applied[-1]["accel_bias"], bias, atol=0.05)
    monkeypatch.setattr(inertial, "RELEVEL_TURN_RAD", np.inf)
    tilted = estimate_trajectory(seq, loops=False, vio=True)
    assert not tilted.report["gravity_alignments"]
    start = np.degrees(np.arctan(np.linalg.norm(bias[:2]) / GRAVITY))
    assert abs(tilts(tilted.poses)[0] - start) < 0.1
    assert tilts(levelled.poses).max() < start / 4
