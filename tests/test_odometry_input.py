"""Bad input to the pose sources (issue 17's "Bad input"): too little texture, an IMU that does not cover the
frames, time stamps that do not increase, an IMU at an implausible rate, and a declared camera-IMU time offset.
Each gives the best source that works with a warning, or one line (exit 2) when nothing can."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hawkstereo.errors import HawkStereoError
from hawkstereo.sequences.base import ImuSamples
from hawkstereo.transforms import body_from_camera
from room import render_pair, rig_pose, room_calib, texture
from test_odometry import analytic_body, analytic_imu, rendered_sequence


def flat_sequence(n=4, imu=True):
    flat = np.full((200, 320), 128, np.uint8)
    seq = rendered_sequence([rig_pose(0.05 * k, 0, 0) for k in range(n)], pairs=[(flat, flat)] * n)
    seq.truth_poses = None  # a recording without truth: what `auto` has to choose for
    if imu:
        seq.imu = analytic_imu(0.1 * n)
    return seq


def choose(seq, requested="auto"):
    from hawkstereo.mapping.build import choose_poses, resolve_pose_source

    return choose_poses(seq, requested, resolve_pose_source(seq, requested), list(range(len(seq))))


def test_auto_falls_back_to_the_imu_when_nothing_can_be_tracked():
    seq = flat_sequence()
    source, prior, _, odometry, warnings = choose(seq)
    assert source == "imu" and odometry is None and np.isfinite(prior).all()
    assert warnings == [
        "--poses auto: at most 0 corners with a stereo match in any frame (need 20), too little texture to track: "
        "poses from the IMU attitude (position held), so the map smears wherever the rig moved"
    ]
    from hawkstereo.mapping.odometry import NoTexture

    with pytest.raises(NoTexture, match="too little texture to track"):  # asked for by name: no fallback
        choose(seq, "vio")


def test_auto_with_no_source_that_works_is_one_line():
    seq = flat_sequence(imu=False)
    with pytest.raises(HawkStereoError) as info:
        choose(seq)
    message = str(info.value)
    assert "\n" not in message and message.startswith("room: no pose source works: too little texture to track")
    assert "--poses imu needs IMU samples" in message


def _without_truth(frames: int, imu_s: float):
    """A rendered rig moving 5 cm a frame, with no truth poses and an IMU of ``imu_s`` seconds."""
    seq = rendered_sequence([rig_pose(0.05 * k, 0, 0) for k in range(frames)])
    seq.truth_poses = None
    seq.imu = analytic_imu(imu_s)
    return seq


def test_an_imu_that_does_not_cover_the_frames_leaves_auto_with_vo_and_a_warning():
    seq = _without_truth(3, 0.1)  # the IMU ends at 0.1 s; the frames run to 0.2 s
    source, prior, _, odometry, warnings = choose(seq)
    assert source == "vo" and odometry["frames_estimated"] == 3
    assert len(warnings) == 1 and warnings[0].startswith("--poses auto: vio not used (room: visual-inertial odometry")
    assert "IMU samples covering the frames (0..200000000 ns on the IMU clock)" in warnings[0]
    with pytest.raises(HawkStereoError, match="covering the frames .*\\(use --poses vo\\)"):
        choose(seq, "vio")


def test_frame_times_that_go_back_refuse_vio_and_auto_says_so():
    seq = _without_truth(4, 0.4)
    seq.times_ns = np.array([0, 200_000_000, 100_000_000, 300_000_000], np.int64)
    source, _, _, _, warnings = choose(seq)
    assert source == "vo"
    assert "frame times do not increase (frame 2 at 100000000 ns after 200000000 ns)" in warnings[0]
    with pytest.raises(HawkStereoError, match="frame times do not increase \\(frame 2"):
        choose(seq, "vio")


def test_an_imu_at_an_implausible_rate_leaves_auto_with_vo():
    seq = _without_truth(3, 0.3)
    seq.imu = ImuSamples(seq.imu.t_ns * 1000, seq.imu.gyro, seq.imu.accel)  # ns read as us: 0.2 Hz
    source, _, _, _, warnings = choose(seq)
    assert source == "vo" and "the IMU logs at 0.2 Hz, outside 50-5000 Hz" in warnings[0]


def write_folder(root, n=3, imu_rows=None, info=None):
    from hawkstereo.calib import write_middlebury_calib
    from hawkstereo.imageio import write_image

    calib, tex = room_calib(), texture()
    for k in range(n):
        left, right = render_pair(rig_pose(0.05 * k, 0, 0), calib, tex)
        write_image(root / "left" / f"{k:04d}.png", left)
        write_image(root / "right" / f"{k:04d}.png", right)
    write_middlebury_calib(calib, root / "calib.txt")
    (root / "times.csv").write_text("".join(f"{k * 100_000_000}\n" for k in range(n)))
    if imu_rows is not None:
        (root / "imu.csv").write_text("t_ns,gx,gy,gz,ax,ay,az\n" + "".join(imu_rows))
    if info is not None:
        (root / "sequence.json").write_text(json.dumps(info))


def imu_rows(t_ns):
    return [f"{t},0,0,0,0,0,9.81\n" for t in t_ns]


def test_imu_stamps_that_go_back_leave_the_imu_out_with_the_reason(tmp_path):
    from hawkstereo.mapping.build import resolve_pose_source
    from hawkstereo.sequences import open_sequence

    t = list(np.arange(-50, 60) * 5_000_000)
    t[70], t[71] = t[71], t[70]  # two samples swapped
    write_folder(tmp_path, imu_rows=imu_rows(t))
    seq = open_sequence(tmp_path)
    assert seq.imu is None and seq.imu_refused.endswith(
        "imu.csv: IMU time stamps do not increase (sample 71: 105000000 then 100000000 ns); IMU not used"
    )
    assert seq.imu_refused in seq.notes
    with pytest.raises(HawkStereoError, match="IMU time stamps do not increase .*: use --poses vo"):
        resolve_pose_source(seq, "vio")
    with pytest.raises(HawkStereoError, match="IMU time stamps do not increase"):
        resolve_pose_source(seq, "imu")
    source, _, _, _, warnings = choose(seq)
    assert source == "vo" and "IMU time stamps do not increase" in warnings[0]


def test_a_declared_time_offset_is_read(tmp_path):
    from hawkstereo.sequences import open_sequence

    rows = imu_rows(np.arange(-50, 60) * 5_000_000)
    write_folder(tmp_path / "json", imu_rows=rows, info={"timeshift_cam_imu": 0.0125})
    assert open_sequence(tmp_path / "json").imu_time_offset_ns == 12_500_000
    write_folder(tmp_path / "kalibr", imu_rows=rows)
    (tmp_path / "kalibr" / "run-camchain-imucam.yaml").write_text(
        "cam0:\n  camera_model: pinhole\n  timeshift_cam_imu: -0.0031\ncam1:\n  timeshift_cam_imu: -0.0031\n"
    )
    seq = open_sequence(tmp_path / "kalibr")
    assert seq.imu_time_offset_ns == -3_100_000
    np.testing.assert_array_equal(seq.imu_frame_times(), seq.times_ns - 3_100_000)
    (tmp_path / "kalibr" / "sequence.json").write_text(json.dumps({"timeshift_cam_imu": 0.002}))
    with pytest.raises(HawkStereoError, match="declared camera-IMU time offsets disagree"):
        open_sequence(tmp_path / "kalibr")
    write_folder(tmp_path / "unit", imu_rows=rows, info={"timeshift_cam_imu": 12.5})  # ms written as s
    with pytest.raises(HawkStereoError, match="timeshift_cam_imu 12.5 s is implausible"):
        open_sequence(tmp_path / "unit")
    assert open_sequence(tmp_path / "json").describe()  # the rest of the reader is unchanged


def test_vio_applies_the_declared_time_offset():
    """The analytic motion's IMU logged on a clock 80 ms ahead of the cameras' (IMU time = camera time + 80 ms):
    with the offset declared, vio looks up exactly the samples of the unshifted log and gives the same poses;
    left undeclared, its IMU factors are 80 ms off and the trajectory moves."""
    from hawkstereo.mapping.odometry import estimate_trajectory

    n = 10
    times = np.arange(n) * 0.1
    seq = rendered_sequence([analytic_body(t) @ body_from_camera() for t in times])
    imu = analytic_imu(times[-1] + 0.2)
    anchor = (0, seq.truth_poses[0])
    seq.imu = imu
    reference = estimate_trajectory(seq, loops=False, vio=True, anchor=anchor).poses
    seq.imu = ImuSamples(imu.t_ns + 80_000_000, imu.gyro, imu.accel)
    seq.imu_time_offset_ns = 80_000_000
    declared = estimate_trajectory(seq, loops=False, vio=True, anchor=anchor).poses
    np.testing.assert_array_equal(declared, reference)
    seq.imu_time_offset_ns = 0
    ignored = estimate_trajectory(seq, loops=False, vio=True, anchor=anchor).poses
    assert np.abs(ignored[:, :3, 3] - reference[:, :3, 3]).max() > 1e-3


def write_flat_folder(root, imu: bool):
    from hawkstereo.calib import write_middlebury_calib
    from hawkstereo.imageio import write_image

    flat = np.full((200, 320), 128, np.uint8)
    for k in range(4):
        write_image(root / "left" / f"{k:04d}.png", flat)
        write_image(root / "right" / f"{k:04d}.png", flat)
    write_middlebury_calib(room_calib(), root / "calib.txt")
    (root / "times.csv").write_text("".join(f"{k * 100_000_000}\n" for k in range(4)))
    if imu:
        a = analytic_imu(0.4)
        rows = (f"{t},{g[0]},{g[1]},{g[2]},{x[0]},{x[1]},{x[2]}\n" for t, g, x in zip(a.t_ns, a.gyro, a.accel))
        (root / "imu.csv").write_text("t_ns,gx,gy,gz,ax,ay,az\n" + "".join(rows))


def test_hawkstereo_map_on_a_textureless_recording(tmp_path, capsys):
    """`hawkstereo map` (auto): with an IMU the map is made on its attitude and map.json says why; without one,
    exit 2 with one line and nothing written."""
    from hawkstereo.cli import main

    write_flat_folder(tmp_path / "imu", imu=True)
    assert main(["map", str(tmp_path / "imu"), "--out", str(tmp_path / "a"), "--no-progress", "--preset", "fast"]) == 0
    summary = json.loads((tmp_path / "a" / "map.json").read_text())
    assert summary["pose_source"] == "imu"
    poses = [w["message"] for w in summary["warnings"] if w["check"] == "poses"]
    assert len(poses) == 1 and "too little texture to track: poses from the IMU attitude" in poses[0]
    capsys.readouterr()
    write_flat_folder(tmp_path / "bare", imu=False)
    assert main(["map", str(tmp_path / "bare"), "--out", str(tmp_path / "b"), "--no-progress", "--preset", "fast"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no pose source works: too little texture to track" in err[0]
    assert not (tmp_path / "b").exists()
