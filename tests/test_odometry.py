"""Stereo visual odometry and loop closure on exactly rendered rigs (tests/room.py), and through build_map."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hawkstereo.errors import HawkStereoError
from hawkstereo.sequences.base import StereoSequence
from hawkstereo.transforms import body_from_camera, invert, make_pose
from room import render_pair, rig_pose, room_calib, texture


class Rendered(StereoSequence):
    """A sequence held in memory (read() hands out the rendered pairs)."""

    pairs: list = []

    def read(self, index):
        return self.pairs[index]


def rendered_sequence(poses, pairs=None, calib=None) -> Rendered:
    calib = calib or room_calib()
    n = len(poses)
    seq = Rendered(
        name="room",
        root=Path("room"),
        layout="test",
        calib=calib,
        times_ns=np.arange(n, dtype=np.int64) * 100_000_000,
        left_paths=[Path(f"{k}.png") for k in range(n)],
        right_paths=[Path(f"{k}.png") for k in range(n)],
        T_body_camera=body_from_camera(),
        truth_poses=np.array(poses),
        truth_source="synthetic truth",
    )
    tex = texture()
    seq.pairs = pairs if pairs is not None else [render_pair(p, calib, tex) for p in poses]
    return seq


def errors(est: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Largest position error (m) and largest attitude error (deg) over the frames."""
    pos = np.linalg.norm(est[:, :3, 3] - truth[:, :3, 3], axis=1).max()
    rot = max(np.degrees(Rotation.from_matrix(a[:3, :3].T @ b[:3, :3]).magnitude()) for a, b in zip(est, truth))
    return float(pos), float(rot)


def test_a_known_path_is_recovered():
    """2 m forward, a sideways wave and a 20 deg turn in 16 frames: within 2.5 cm and 0.3 deg everywhere,
    with keyframes and per-frame counts reported."""
    from hawkstereo.mapping.odometry import estimate_trajectory

    n = 16
    truth = [rig_pose(-2 + 2 * k / (n - 1), 0.4 * np.sin(k / 5), 20 * k / (n - 1)) for k in range(n)]
    seq = rendered_sequence(truth)
    result = estimate_trajectory(seq, loops=False, anchor=(0, seq.truth_poses[0]))
    pos, rot = errors(result.poses, seq.truth_poses)
    assert pos < 0.025 and rot < 0.3
    report = result.report
    assert report["keyframes"][0] == 0 and len(report["keyframes"]) >= 2 and not report["tracking_losses"]
    assert all(f["inliers"] >= 100 for f in report["per_frame"][1:])
    json.dumps(report)  # JSON-safe: it goes into map.json


def test_a_bundle_adjustment_every_second_keyframe_recovers_the_path_too():
    """``ba_every=2`` (the keyframes between keep their PnP pose until the next window): the path of the test
    above within the same tolerance, with about half the adjustments and the last keyframe adjusted."""
    import dataclasses

    from hawkstereo.mapping.odometry import estimate_trajectory
    from hawkstereo.mapping.tracking import DEFAULT_CONFIG

    n = 16
    truth = [rig_pose(-2 + 2 * k / (n - 1), 0.4 * np.sin(k / 5), 20 * k / (n - 1)) for k in range(n)]
    seq = rendered_sequence(truth)
    every = estimate_trajectory(seq, loops=False, anchor=(0, seq.truth_poses[0]))
    second = estimate_trajectory(
        seq, loops=False, anchor=(0, seq.truth_poses[0]), config=dataclasses.replace(DEFAULT_CONFIG, ba_every=2)
    )
    pos, rot = errors(second.poses, seq.truth_poses)
    assert pos < 0.025 and rot < 0.3
    keyframes = len(second.report["keyframes"])
    assert keyframes == len(every.report["keyframes"]) and every.report["bundle_adjustments"] == keyframes - 1
    assert second.report["bundle_adjustments"] == (keyframes + 1) // 2  # every second one, and the last one left
    assert second.report["config"]["ba_every"] == 2


def test_without_anchor_the_world_is_the_first_body_frame():
    from hawkstereo.mapping.odometry import estimate_trajectory

    truth = [rig_pose(0.05 * k, 0, 0) for k in range(4)]
    result = estimate_trajectory(rendered_sequence(truth), loops=False)
    np.testing.assert_allclose(result.poses[0], body_from_camera(), atol=1e-9)  # camera axes into z-up
    # the rig drove 15 cm along body x (forward), which is world x here
    np.testing.assert_allclose(result.poses[3][:3, 3], [0.15, 0, 0], atol=0.01)


def test_pure_rotation():
    """A 72 deg turn on the spot: the position stays within 2 cm, the attitude within 0.3 deg."""
    from hawkstereo.mapping.odometry import estimate_trajectory

    n = 13
    seq = rendered_sequence([rig_pose(0, 0, 72 * k / (n - 1)) for k in range(n)])
    result = estimate_trajectory(seq, loops=False, anchor=(0, seq.truth_poses[0]))
    pos, rot = errors(result.poses, seq.truth_poses)
    assert pos < 0.02 and rot < 0.3


def test_loop_closure_removes_an_injected_drift():
    """Keyframes round a 1.5 m circle back past the start; their poses carry an injected drift (yaw and
    position growing to 2 deg and 0.14 m, an odometry drifting by 1.5 % of the 9.4 m path). The detector must
    find the revisit (and no other) and verify it, and the pose graph must take every keyframe to under half
    its drift (the loops are seen 8 deg turned, so their two-view covariance lets the chain keep a part)."""
    from hawkstereo.mapping.loops import LoopConfig, LoopDetector

    calib, tex = room_calib(), texture()
    angles = np.radians(np.append(np.arange(0, 360, 16), 368))  # 24 keyframes, the last 8 deg past the start
    truth = [rig_pose(1.5 * np.cos(a) - 1.5, 1.5 * np.sin(a), np.degrees(a) + 90) for a in angles]
    share = np.linspace(0, 1, len(truth))
    drift = [
        make_pose(Rotation.from_euler("z", 2 * s, degrees=True).as_matrix(), [0.12 * s, -0.08 * s, 0]) for s in share
    ]
    drifted = {k: drift[k] @ T for k, T in enumerate(truth)}
    detector = LoopDetector(calib, LoopConfig(exclude_recent=8))
    for k, T in enumerate(truth):
        detector.add(k, k, *render_pair(T, calib, tex))
    corrected, report = detector.close(drifted, list(range(len(truth))))
    last = len(truth) - 1
    # measured: keyframes 22 and 23 (8 deg before and past the start) close on keyframe 0, 93 and 87 inliers
    assert report["accepted"] and all(x["frame"] >= 21 and x["match_frame"] <= 1 for x in report["accepted"])
    assert min(x["inliers"] for x in report["accepted"]) >= 60 and not report["pose_graph"]["loops_dropped"]
    before = np.linalg.norm(drifted[last][:3, 3] - truth[last][:3, 3])
    after = np.linalg.norm(corrected[last][:3, 3] - truth[last][:3, 3])
    assert after < before / 2  # measured 0.139 m -> 0.045 m
    worst_before = max(np.linalg.norm(drifted[k][:3, 3] - truth[k][:3, 3]) for k in drifted)
    worst_after = max(np.linalg.norm(corrected[k][:3, 3] - truth[k][:3, 3]) for k in corrected)
    assert worst_after < worst_before / 2  # measured 0.161 m -> 0.051 m


def test_a_false_loop_is_rejected_by_pnp_and_a_wrong_one_by_the_graph():
    from hawkstereo.mapping.loops import LoopDetector, optimise_pose_graph

    calib = room_calib()
    detector = LoopDetector(calib)
    here = detector.describe(0, 0, *render_pair(rig_pose(0, 0, 0), calib, texture()))
    elsewhere = detector.describe(1, 9, *render_pair(rig_pose(0, 0, 180), calib, texture()))  # the far wall
    T, _, inliers, reason = detector.verify(elsewhere, here)
    assert T is None and "need" in reason
    poses = {k: rig_pose(0.5 * k, 0, 3 * k) for k in range(6)}
    good = invert(poses[0]) @ poses[5]
    wrong = good @ make_pose(np.eye(3), [2.0, 0, 0])  # a loop 2 m off: what a false match would claim
    corrected, info = optimise_pose_graph(poses, [(0, 5, good), (1, 5, wrong)])
    assert info["loops"] == 1 and info["loops_dropped"][0]["loop"] == 1
    np.testing.assert_allclose(corrected[5], poses[5], atol=1e-6)


def test_pose_graph_of_a_consistent_chain_changes_nothing():
    from hawkstereo.mapping.loops import optimise_pose_graph

    poses = {k: rig_pose(0.5 * k, 0, 3 * k) for k in range(6)}
    loop = invert(poses[0]) @ poses[5]  # an exact loop measurement
    corrected, info = optimise_pose_graph(poses, [(0, 5, loop)])
    for k in poses:
        np.testing.assert_allclose(corrected[k], poses[k], atol=1e-6)
    assert info["final_error"] < 1e-9


def test_bundle_adjustment_pulls_a_perturbed_keyframe_back():
    """Exact stereo observations of 200 points from two keyframes, the second moved by 5 cm: GTSAM's LM
    with the first held puts it back to 1 mm."""
    from hawkstereo.mapping.tracking import OdometryConfig, bundle_adjust

    calib = room_calib()
    rng = np.random.default_rng(3)
    cam = np.column_stack([rng.uniform(-2, 2, 200), rng.uniform(-1, 1, 200), rng.uniform(2, 6, 200)])
    poses = {0: np.eye(4), 1: make_pose(Rotation.from_euler("y", 3, degrees=True).as_matrix(), [0.3, 0, 0.2])}
    observations = []
    for kf, T in poses.items():
        p = (cam - T[:3, 3]) @ T[:3, :3]  # camera-frame points of that keyframe
        ul = calib.fx * p[:, 0] / p[:, 2] + calib.cx
        v = calib.fy * p[:, 1] / p[:, 2] + calib.cy
        ur = ul - calib.fx * calib.baseline_m / p[:, 2]
        observations += [(kf, i, ul[i], ur[i], v[i]) for i in range(len(cam))]
    start = {0: poses[0], 1: poses[1] @ make_pose(np.eye(3), [0.05, 0, 0])}
    points = {i: cam[i] + rng.normal(0, 0.02, 3) for i in range(len(cam))}
    refined, _, info = bundle_adjust(start, points, observations, calib, 0, OdometryConfig(ba_iterations=20))
    assert np.linalg.norm(refined[1][:3, 3] - poses[1][:3, 3]) < 1e-3
    assert info["final_error"] < info["initial_error"] / 100


def test_a_fast_turn_is_tracked_with_the_gyro_and_lost_without():
    """15 deg per frame on the spot (58 px of image motion here): without the IMU the KLT pyramid does not reach
    from the start and the loss is reported; with the gyro predicting each turn every frame is tracked (within
    3 cm and 0.3 deg; measured 1.7 cm, 0.16 deg)."""
    from hawkstereo.mapping.odometry import estimate_trajectory
    from hawkstereo.sequences.base import ImuSamples

    n, step = 10, 15
    seq = rendered_sequence([rig_pose(0, 0, step * k) for k in range(n)])
    t = np.arange(-50, 20 * n + 1) * 5_000_000  # 200 Hz from 0.25 s before the first frame, which is still
    gyro = np.zeros((len(t), 3))
    gyro[t >= 0, 2] = np.radians(step) / 0.1  # body z is up: a yaw at 150 deg/s
    seq.imu = ImuSamples(t.astype(np.int64), gyro, np.tile([0, 0, 9.81], (len(t), 1)))
    anchor = (0, seq.truth_poses[0])
    blind = estimate_trajectory(seq, loops=False, anchor=anchor)
    assert blind.report["tracking_losses"][0]["frame"] == 1  # reported (and relocalised by ORB + PnP)
    aided = estimate_trajectory(seq, loops=False, imu=True, anchor=anchor)
    assert not aided.report["tracking_losses"]
    pos, rot = errors(aided.poses, seq.truth_poses)
    assert pos < 0.03 and rot < 0.3


def test_a_fast_turn_without_an_imu_is_lost_only_before_the_velocity_is_known():
    """15 deg a frame on the spot, no IMU: frame 1 has no velocity to predict from (lost, reported); from then on
    the constant-velocity model predicts the turn, KLT starts from it, and no other frame is lost (within 4 cm
    and 0.5 deg, the relocalised frame 1 included; measured 2.8 cm, 0.30 deg)."""
    from hawkstereo.mapping.odometry import estimate_trajectory

    seq = rendered_sequence([rig_pose(0, 0, 15 * k) for k in range(10)])
    result = estimate_trajectory(seq, loops=False, anchor=(0, seq.truth_poses[0]))
    assert [x["frame"] for x in result.report["tracking_losses"]] == [1]
    assert all(f["inliers"] >= 100 for f in result.report["per_frame"][2:])
    pos, rot = errors(result.poses, seq.truth_poses)
    assert pos < 0.04 and rot < 0.5


def gyro_imu(n: int, step_deg: float):
    """200 Hz from 0.25 s before the first frame (still, level), then a yaw of ``step_deg`` per 0.1 s frame."""
    from hawkstereo.sequences.base import ImuSamples

    t = np.arange(-50, 20 * n + 1) * 5_000_000
    gyro = np.zeros((len(t), 3))
    gyro[t >= 0, 2] = np.radians(step_deg) / 0.1  # body z is up
    return ImuSamples(t.astype(np.int64), gyro, np.tile([0, 0, 9.81], (len(t), 1)))


def test_a_uav_turning_while_it_slides_is_tracked_by_the_world_velocity_model():
    """A UAV sliding 0.3 m a frame along world y while it yaws 20 deg a frame (the synthetic turn path's kind of
    motion): the last step repeated in the camera frame (a car's model) would put the next position 0.1 m off,
    the step repeated in the world is exact. With the gyro's turn every frame is tracked, within 3 cm and
    0.3 deg, and once two steps are known the world model is the one KLT started from."""
    from hawkstereo.mapping.odometry import estimate_trajectory

    n = 9
    seq = rendered_sequence([rig_pose(0.5, -1.2 + 0.3 * k, 20 * k) for k in range(n)])
    seq.imu = gyro_imu(n, 20)
    result = estimate_trajectory(seq, loops=False, imu=True, anchor=(0, seq.truth_poses[0]))
    assert not result.report["tracking_losses"]
    pos, rot = errors(result.poses, seq.truth_poses)
    assert pos < 0.03 and rot < 0.3
    models = [f["model"] for f in result.report["per_frame"][3:]]
    assert all(m.startswith("world") for m in models), models


def test_the_motion_models_are_exact_for_their_kind_of_motion():
    """Three poses of a car on a circular arc (velocity turning with it) and of a UAV sliding straight while it
    yaws: from the first two, the body model predicts the car's third pose and the world model the UAV's."""
    from hawkstereo.mapping.odometry import _motion_models

    r, step = 4.0, np.radians(12)
    car = [rig_pose(r * np.sin(k * step), r - r * np.cos(k * step), np.degrees(k * step)) for k in range(3)]
    uav = [rig_pose(0.2 * k, 0.1 * k, 12 * k) for k in range(3)]
    turn = (invert(car[1]) @ car[2])[:3, :3]  # what the gyro would give (the same for both)
    for poses, exact, other in ((car, "body", "world"), (uav, "world", "body")):
        models = _motion_models(poses[1], poses[0], turn)
        np.testing.assert_allclose(models[exact], poses[2], atol=1e-12)
        assert np.linalg.norm(models[other][:3, 3] - poses[2][:3, 3]) > 0.02
    # one pose only: at rest, turned by the gyro
    only = _motion_models(car[0], None, turn)
    assert list(only) == ["body"]
    np.testing.assert_allclose(only["body"][:3, :3], car[0][:3, :3] @ turn, atol=1e-12)
    np.testing.assert_allclose(only["body"][:3, 3], car[0][:3, 3], atol=1e-12)


def test_bundle_adjustment_with_a_factor_cache_gives_the_same_answer():
    """The stereo factors kept over windows (one per keyframe and landmark) give the same refined poses and
    points as factors made afresh, and the cache then holds exactly one factor per observation."""
    from hawkstereo.mapping.tracking import OdometryConfig, bundle_adjust

    calib = room_calib()
    rng = np.random.default_rng(5)
    cam = np.column_stack([rng.uniform(-2, 2, 80), rng.uniform(-1, 1, 80), rng.uniform(2, 6, 80)])
    poses = {
        k: make_pose(Rotation.from_euler("y", 2 * k, degrees=True).as_matrix(), [0.2 * k, 0, 0.1 * k]) for k in range(3)
    }
    observations = []
    for kf, T in poses.items():
        p = (cam - T[:3, 3]) @ T[:3, :3]
        ul = calib.fx * p[:, 0] / p[:, 2] + calib.cx + rng.normal(0, 0.3, len(p))
        v = calib.fy * p[:, 1] / p[:, 2] + calib.cy
        ur = ul - calib.fx * calib.baseline_m / p[:, 2]
        observations += [(kf, i, ul[i], ur[i], v[i]) for i in range(len(cam))]
    start = {0: poses[0], 1: poses[1] @ make_pose(np.eye(3), [0.03, 0, 0]), 2: poses[2]}
    points = {i: cam[i] + rng.normal(0, 0.02, 3) for i in range(len(cam))}
    cfg = OdometryConfig()
    fresh = bundle_adjust(start, points, observations, calib, 0, cfg)
    cache: dict = {}
    bundle_adjust(start, points, observations[: len(cam)], calib, 0, cfg, factors=cache)  # a first, smaller window
    cached = bundle_adjust(start, points, observations, calib, 0, cfg, factors=cache)
    assert len(cache) == len(observations)
    for k in poses:
        np.testing.assert_allclose(cached[0][k], fresh[0][k], atol=1e-12)
    for i in points:
        np.testing.assert_allclose(cached[1][i], fresh[1][i], atol=1e-12)
    assert cached[2]["final_error"] == pytest.approx(fresh[2]["final_error"], rel=1e-12)


def test_the_gyro_integrates_to_the_sample_by_sample_product_and_the_exact_angle():
    """The prefix-scan integration equals composing the 3000 midpoint steps one by one (to 1e-9 deg), and a
    constant rate about one axis gives exactly rate x time."""
    from hawkstereo.transforms import integrate_gyro

    rng = np.random.default_rng(2)
    t = np.cumsum(rng.integers(4_000_000, 6_000_000, 3001)).astype(np.int64)
    gyro = rng.normal(0, 2.0, (3001, 3))
    steps = Rotation.from_rotvec(0.5 * (gyro[1:] + gyro[:-1]) * (np.diff(t) * 1e-9)[:, None])
    one_by_one = [Rotation.identity()]
    for step in steps:
        one_by_one.append(one_by_one[-1] * step)
    scanned = integrate_gyro(t, gyro)
    assert len(scanned) == len(t)
    assert np.degrees((scanned.inv() * Rotation.concatenate(one_by_one)).magnitude()).max() < 1e-9
    t = np.arange(1001, dtype=np.int64) * 5_000_000  # 5 s at 200 Hz
    spin = integrate_gyro(t, np.tile([0.0, 0.0, 0.3], (len(t), 1)))
    np.testing.assert_allclose(spin[-1].as_rotvec(), [0, 0, 1.5], atol=1e-12)


def test_a_textureless_wall_is_refused():
    from hawkstereo.mapping.odometry import estimate_trajectory

    flat = np.full((200, 320), 128, np.uint8)
    seq = rendered_sequence([rig_pose(0.1 * k, 0, 0) for k in range(3)], pairs=[(flat, flat)] * 3)
    with pytest.raises(HawkStereoError, match="too little texture to track"):
        estimate_trajectory(seq)


def test_a_camera_at_rest_is_reported_and_held():
    from hawkstereo.mapping.odometry import estimate_trajectory

    pair = render_pair(rig_pose(0, 0, 10), room_calib(), texture())
    seq = rendered_sequence([rig_pose(0, 0, 10)] * 6, pairs=[pair] * 6)
    result = estimate_trajectory(seq, loops=False)
    np.testing.assert_allclose(result.poses, np.broadcast_to(result.poses[0], result.poses.shape), atol=1e-4)
    assert result.report["still_frames"] == 5 and result.report["keyframes"] == [0]
    assert any("at rest" in w for w in result.report["warnings"])


def test_a_tracking_loss_is_reported_and_tracking_restarts():
    """Two blank frames in the middle: both are reported as losses (constant-velocity guesses), tracking
    starts again on the next textured frame, and every frame has a pose."""
    from hawkstereo.mapping.odometry import estimate_trajectory

    calib, tex = room_calib(), texture()
    truth = [rig_pose(0.06 * k, 0, 0) for k in range(10)]
    pairs = [render_pair(T, calib, tex) for T in truth]
    flat = np.full((200, 320), 90, np.uint8)
    pairs[4] = pairs[5] = (flat, flat)
    seq = rendered_sequence(truth, pairs=pairs)
    result = estimate_trajectory(seq, loops=False, anchor=(0, seq.truth_poses[0]))
    assert [x["frame"] for x in result.report["tracking_losses"]] == [4, 5]
    assert np.isfinite(result.poses).all()
    assert 6 in result.report["keyframes"]
    assert any("tracking lost" in w for w in result.report["warnings"])
    # the guesses keep the constant velocity of the frames before: the restart is near the truth
    assert np.linalg.norm(result.poses[9][:3, 3] - truth[9][:3, 3]) < 0.03


def write_room_sequence(root: Path, truth, poses_csv: bool = True):
    from hawkstereo.calib import write_middlebury_calib
    from hawkstereo.imageio import write_image
    from hawkstereo.transforms import quaternion_wxyz

    calib, tex = room_calib(), texture()
    lines = ["t_ns,px,py,pz,qw,qx,qy,qz"]
    for k, T in enumerate(truth):
        left, right = render_pair(T, calib, tex)
        write_image(root / "left" / f"{k:04d}.png", left)
        write_image(root / "right" / f"{k:04d}.png", right)
        lines.append(f"{k * 100_000_000}," + ",".join(f"{x:.9f}" for x in (*T[:3, 3], *quaternion_wxyz(T[:3, :3]))))
    write_middlebury_calib(calib, root / "calib.txt")
    if poses_csv:
        (root / "poses.csv").write_text("\n".join(lines) + "\n")


def test_build_map_with_vo_poses(tmp_path):
    """`--poses vo` through build_map: the odometry's poses (anchored at the first true pose) are the map's,
    within 2 cm of the truth, and its report lands in the map's stats; `auto` picks vo without truth."""
    from hawkstereo.mapping.build import MapConfig, build_map, resolve_pose_source
    from hawkstereo.sequences import open_sequence

    truth = [rig_pose(-1 + 0.08 * k, 0, 2 * k) for k in range(6)]
    write_room_sequence(tmp_path / "seq", truth)
    seq = open_sequence(tmp_path / "seq")
    from hawkstereo.settings import PipelineSettings

    config = MapConfig(pipeline=PipelineSettings(preset="fast"), poses="vo", min_frames=2, voxel_m=0.05)
    result = build_map(seq, config)
    assert result.pose_source == "vo" and not result.skipped
    pos, rot = errors(result.poses, seq.truth_poses)
    assert pos < 0.02 and rot < 0.3
    odometry = result.stats["odometry"]
    assert odometry["keyframes"][0] == 0 and odometry["frames_estimated"] == 6
    json.dumps(odometry)
    # the map's points lie on the room's walls/floor (within 10 cm of a face)
    from room import ROOM

    to_face = np.min(np.abs(result.xyz[:, :, None] - ROOM[None]), axis=(2,)).min(axis=1)
    assert np.median(to_face) < 0.1
    write_room_sequence(tmp_path / "bare", truth[:2], poses_csv=False)
    assert resolve_pose_source(open_sequence(tmp_path / "bare"), "auto") == "vo"
    with pytest.raises(HawkStereoError, match="--poses vio needs IMU samples"):
        resolve_pose_source(open_sequence(tmp_path / "bare"), "vio")
    # with an IMU that covers the frames, auto is the visual-inertial odometry
    (tmp_path / "bare" / "times.csv").write_text("0\n100000000\n")
    imu = analytic_imu(0.2)
    rows = "".join(
        f"{t},{g[0]},{g[1]},{g[2]},{a[0]},{a[1]},{a[2]}\n"
        for t, g, a in zip(imu.t_ns + 250_000_000, imu.gyro, imu.accel)
    )
    (tmp_path / "bare" / "imu.csv").write_text("t_ns,gx,gy,gz,ax,ay,az\n" + rows)
    assert resolve_pose_source(open_sequence(tmp_path / "bare"), "auto") == "vio"


@pytest.mark.slow
def test_the_full_odometry_closes_a_loop_round_a_circle():
    """37 frames round a 1.5 m circle back to the start through estimate_trajectory: the revisit is found and
    the pose graph takes the end nearer and the worst attitude error down; positions stay within 1 cm of the open
    loop's. The odometry's drift here is already under the loop's own two-view uncertainty, so the loop need
    not bring every position nearer. Measured with guided loop verification and the one-level KLT start: loops 35
    and 36 to frame 0; worst attitude 0.56 -> 0.24 deg, end attitude 0.52 -> 0.03 deg, end position 1.5 -> 0.2
    cm, worst position 2.11 -> 2.17 cm (the worst attitude is left mid-circle, where the odometry jumped at
    frame 18, which one loop at the end cannot place)."""
    from hawkstereo.mapping.odometry import estimate_trajectory

    angles = np.radians(np.arange(0, 370, 10))
    seq = rendered_sequence([rig_pose(1.5 * np.cos(a) - 1.5, 1.5 * np.sin(a), np.degrees(a) + 90) for a in angles])
    anchor = (0, seq.truth_poses[0])
    open_loop = estimate_trajectory(seq, loops=False, anchor=anchor)
    closed = estimate_trajectory(seq, loops=True, anchor=anchor)
    loops = closed.report["loops"]
    assert loops["accepted"] and all(x["match_frame"] <= 2 for x in loops["accepted"])
    end = len(seq) - 1
    drift = np.linalg.norm(open_loop.poses[end][:3, 3] - seq.truth_poses[end][:3, 3])
    after = np.linalg.norm(closed.poses[end][:3, 3] - seq.truth_poses[end][:3, 3])
    assert after < drift
    (pos_open, rot_open), (pos_closed, rot_closed) = (
        errors(open_loop.poses, seq.truth_poses),
        errors(closed.poses, seq.truth_poses),
    )
    assert rot_closed < rot_open / 2 and pos_closed < pos_open + 0.01
    end_rot = [errors(p[-1:], seq.truth_poses[-1:])[1] for p in (open_loop.poses, closed.poses)]
    assert end_rot[1] < end_rot[0] / 4


def test_an_unreadable_frame_has_no_pose_and_is_reported():
    from hawkstereo.mapping.odometry import estimate_trajectory

    class Broken(Rendered):
        def read(self, index):
            if index == 2:
                raise HawkStereoError("frame 2 is not a png")
            return self.pairs[index]

    seq = rendered_sequence([rig_pose(0.05 * k, 0, 0) for k in range(5)])
    seq.__class__ = Broken
    result = estimate_trajectory(seq, loops=False, anchor=(0, seq.truth_poses[0]))
    assert [x["frame"] for x in result.report["unreadable"]] == [2]
    assert np.isnan(result.poses[2]).all() and np.isfinite(result.poses[[0, 1, 3, 4]]).all()
    assert np.linalg.norm(result.poses[4][:3, 3] - seq.truth_poses[4][:3, 3]) < 0.01


def test_odometry_docs_are_the_report_of_the_committed_rows():
    """docs/odometry.md is `markdown` of docs/bench_odometry.json, unchanged (regenerate with
    `hawkstereo bench odometry`), and its verdict lines follow from the rows."""
    from hawkstereo.bench import odometry

    docs = Path(__file__).resolve().parents[1] / "docs"
    payload = json.loads((docs / "bench_odometry.json").read_text())
    assert odometry.markdown(payload) == (docs / "odometry.md").read_text()
    for row in payload["rows"]:
        if row["ate_m"] is not None and row["path_m"] > 0.05:
            assert row["ate_pct"] == pytest.approx(100 * row["ate_m"] / row["path_m"], rel=1e-3)


# ---------------------------------------------------------------- visual-inertial: an analytic motion

ACC, ALPHA = np.array([0.5, 0.2, 0.0]), np.radians(30.0)  # m/s^2 (world), rad/s^2 about world z, from rest at t=0


def analytic_body(t: float) -> np.ndarray:
    """World-from-body at t (s): from rest at (-1, 0, 0), constant acceleration, constant yaw acceleration."""
    from hawkstereo.transforms import make_pose

    yaw = 0.5 * ALPHA * t**2
    return make_pose(Rotation.from_euler("z", yaw).as_matrix(), np.array([-1.0, 0, 0]) + 0.5 * ACC * t**2)


def analytic_imu(t_end: float, rate_hz: float = 200.0):
    """Gyroscope and accelerometer (specific force, body frame) of that motion, still for 0.25 s before t=0."""
    from hawkstereo.sequences.base import ImuSamples
    from hawkstereo.transforms import GRAVITY

    t = np.arange(-0.25, t_end + 0.01, 1 / rate_hz)
    moving = t >= 0
    gyro = np.zeros((len(t), 3))
    gyro[:, 2] = np.where(moving, ALPHA * t, 0.0)
    accel = np.zeros((len(t), 3))
    for i, ti in enumerate(t):
        R = Rotation.from_euler("z", 0.5 * ALPHA * max(ti, 0) ** 2).as_matrix()
        accel[i] = R.T @ ((ACC if ti >= 0 else 0) + np.array([0, 0, GRAVITY]))
    return ImuSamples(np.round(t * 1e9).astype(np.int64), gyro, accel)


def test_imu_preintegration_against_the_analytic_motion():
    """GTSAM preintegration of the analytic IMU over 1 s, in the body (the IMU's navigation frame), predicts the
    true pose and velocity (to 5 mm, 0.1 deg, 1 cm/s), and the camera's pose through T_body_camera. The samples
    are held between 200 Hz instants: that alone lags the yaw by alpha T dt / 2 = 0.075 deg."""
    import gtsam

    from hawkstereo.mapping.inertial import imu_params, preintegrate

    imu = analytic_imu(1.2)
    T_bc = body_from_camera()
    pim = preintegrate(imu, 0, 1_000_000_000, imu_params())
    end = pim.predict(gtsam.NavState(gtsam.Pose3(analytic_body(0.0)), np.zeros(3)), gtsam.imuBias.ConstantBias())
    truth = analytic_body(1.0)
    assert np.linalg.norm(end.pose().translation() - truth[:3, 3]) < 0.005
    turn = Rotation.from_matrix(end.pose().rotation().matrix().T @ truth[:3, :3]).magnitude()
    assert np.degrees(turn) == pytest.approx(np.degrees(ALPHA * 1.0 * 0.005 / 2), abs=0.01)
    assert np.linalg.norm(end.velocity() - ACC * 1.0) < 0.01
    camera = end.pose().matrix() @ T_bc
    assert np.linalg.norm(camera[:3, 3] - (truth @ T_bc)[:3, 3]) < 0.005


def test_the_body_is_the_navigation_frame_because_a_lever_arm_breaks_gtsams_camera_frame():
    """The rig spinning up (30 deg/s^2, from rest) with the camera 0.3 m from the IMU: preintegrated in the body,
    the camera lands within 2 mm after 1 s (0.5 mm measured); with the camera as GTSAM's navigation frame and the
    IMU in it (body_P_sensor), the lever arm's velocity (omega x r, 0.16 m/s at the end) is not carried and the
    camera lands 7.9 cm off. Why `inertial.imu_params` has no body_P_sensor."""
    import gtsam

    from hawkstereo.mapping.inertial import imu_params, preintegrate
    from hawkstereo.transforms import invert, make_pose

    imu = analytic_imu(1.2)
    T_bc = make_pose(body_from_camera()[:3, :3], np.array([0.3, 0.0, 0.0]))
    truth = analytic_body(1.0) @ T_bc
    body = preintegrate(imu, 0, 1_000_000_000, imu_params())
    end = body.predict(gtsam.NavState(gtsam.Pose3(analytic_body(0.0)), np.zeros(3)), gtsam.imuBias.ConstantBias())
    assert np.linalg.norm((end.pose().matrix() @ T_bc)[:3, 3] - truth[:3, 3]) < 0.002
    params = imu_params()
    params.setBodyPSensor(gtsam.Pose3(invert(T_bc)))  # the IMU in the camera frame: the formulation before
    camera = preintegrate(imu, 0, 1_000_000_000, params)
    start = gtsam.NavState(gtsam.Pose3(analytic_body(0.0) @ T_bc), np.zeros(3))  # at rest: the camera too
    off = camera.predict(start, gtsam.imuBias.ConstantBias()).pose().translation() - truth[:3, 3]
    assert np.linalg.norm(off) > 0.01


def test_vio_follows_the_analytic_motion_through_a_blackout():
    """The rig accelerates and turns (from rest) in the room; frames 6-8 are blank. Both odometries report the
    loss and guess across it; after it the visual one keeps its guess's error, the visual-inertial one is pulled
    back onto the motion by the IMU factors between the keyframes before and after the gap."""
    from hawkstereo.mapping.odometry import estimate_trajectory

    n = 14
    times = np.arange(n) * 0.1
    truth = [analytic_body(t) @ body_from_camera() for t in times]
    calib, tex = room_calib(), texture()
    pairs = [render_pair(T, calib, tex) for T in truth]
    flat = np.full((200, 320), 100, np.uint8)
    for k in (6, 7, 8):
        pairs[k] = (flat, flat)
    seq = rendered_sequence(truth, pairs=pairs)
    seq.imu = analytic_imu(times[-1] + 0.05)
    anchor = (0, seq.truth_poses[0])
    vo = estimate_trajectory(seq, loops=False, imu=True, anchor=anchor)
    vio = estimate_trajectory(seq, loops=False, vio=True, anchor=anchor)
    assert [x["frame"] for x in vio.report["tracking_losses"]] == [6, 7, 8]
    after = slice(9, n)  # once tracking restarts, the IMU factors pull the new keyframes onto the motion
    err_vo, _ = errors(vo.poses[after], seq.truth_poses[after])
    err_vio, rot_vio = errors(vio.poses[after], seq.truth_poses[after])
    assert err_vio < 0.025 and rot_vio < 0.5 and err_vio < err_vo / 2  # measured 1.9 cm against 5.0 cm
    assert "IMU preintegration" in vio.report["method"]


def test_vio_refuses_an_imu_that_does_not_cover_the_frames_or_logs_at_an_odd_rate():
    from hawkstereo.mapping.odometry import estimate_trajectory
    from hawkstereo.sequences.base import ImuSamples

    seq = rendered_sequence([rig_pose(0.05 * k, 0, 0) for k in range(3)])
    imu = analytic_imu(0.1)  # ends at 0.1 s; the frames run to 0.2 s
    seq.imu = imu
    with pytest.raises(HawkStereoError, match="IMU samples covering the frames"):
        estimate_trajectory(seq, vio=True)
    seq.imu = ImuSamples(imu.t_ns // 1000, imu.gyro, imu.accel)  # microseconds read as nanoseconds
    with pytest.raises(HawkStereoError, match="outside 50-5000 Hz"):
        estimate_trajectory(seq, vio=True)
