"""The map room: frame conventions, fusion of a known pose chain, IMU attitude, readers, outputs, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import shared, textured
from hawkstereo.calib import StereoCalibration, write_middlebury_calib
from hawkstereo.errors import HawkStereoError
from hawkstereo.imageio import write_image
from hawkstereo.mapping.fusion import VoxelMap
from hawkstereo.sequences import open_sequence
from hawkstereo.transforms import (
    body_from_camera,
    interpolate_poses,
    invert,
    make_pose,
    pose_from_quaternion,
    quaternion_wxyz,
    transform_points,
)


def random_pose(rng) -> np.ndarray:
    return make_pose(Rotation.random(random_state=rng).as_matrix(), rng.normal(0, 3, 3))


# ---------------------------------------------------------------- frames


def test_camera_body_axes():
    T = body_from_camera()
    # camera z (forward) is body x, camera x (right) is body -y, camera y (down) is body -z
    np.testing.assert_allclose(T[:3, :3] @ [0, 0, 1], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3] @ [1, 0, 0], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3] @ [0, 1, 0], [0, 0, -1], atol=1e-12)
    pitched = body_from_camera(10.0)  # looking 10 deg down: the optical axis has a negative z
    assert pitched[2, 2] == pytest.approx(-np.sin(np.radians(10)))


def test_pose_round_trips():
    rng = np.random.default_rng(0)
    for _ in range(20):
        T = random_pose(rng)
        np.testing.assert_allclose(invert(invert(T)), T, atol=1e-12)
        np.testing.assert_allclose(invert(T) @ T, np.eye(4), atol=1e-12)
        back = pose_from_quaternion(T[:3, 3], quaternion_wxyz(T[:3, :3]))
        np.testing.assert_allclose(back, T, atol=1e-12)
        p = rng.normal(size=(10, 3))
        np.testing.assert_allclose(transform_points(invert(T), transform_points(T, p)), p, atol=1e-5)


def test_interpolated_poses_exact_at_samples_nan_outside():
    rng = np.random.default_rng(1)
    poses = np.array([random_pose(rng) for _ in range(4)])
    times = np.array([0, 100, 200, 300]) * 1_000_000
    out = interpolate_poses(times, poses, np.array([100, 150, 400]) * 1_000_000)
    np.testing.assert_allclose(out[0], poses[1], atol=1e-9)
    assert np.isfinite(out[1]).all() and np.isnan(out[2]).all()
    # a gap longer than max_gap leaves its inside empty, but the samples at its ends still hold
    sparse = interpolate_poses(times, poses, np.array([100, 150]) * 1_000_000, max_gap_ns=50e6)
    np.testing.assert_allclose(sparse[0], poses[1], atol=1e-9)
    assert np.isnan(sparse[1]).all()
    mid = (poses[1][:3, 3] + poses[2][:3, 3]) / 2
    np.testing.assert_allclose(out[1][:3, 3], mid, atol=1e-9)


# ---------------------------------------------------------------- fusion


def test_known_pose_chain_fuses_to_the_exact_map():
    """World points at voxel centres, seen from a chain of poses: the map holds exactly those points."""
    rng = np.random.default_rng(2)
    voxel = 0.1
    world = (rng.integers(-40, 40, (3000, 3)) + 0.5) * voxel
    world = np.unique(world, axis=0)
    vmap = VoxelMap(voxel)
    seen_by = np.zeros(len(world), int)
    for k in range(5):
        T = random_pose(rng)
        seen = rng.random(len(world)) < 0.7  # each frame sees part of the world
        seen_by += seen
        cam = transform_points(invert(T), world[seen])  # what the camera measures
        vmap.integrate(transform_points(T, cam), np.full(len(cam), 10.0 * k))
    xyz, intensity, frames = vmap.points(1)
    ref = world[seen_by > 0]
    order, ref_order = (np.lexsort(np.floor(a / voxel).T) for a in (xyz, ref))
    np.testing.assert_allclose(xyz[order], ref[ref_order], atol=1e-5)
    np.testing.assert_array_equal(frames[order], seen_by[seen_by > 0][ref_order])
    assert frames.max() <= 5 and frames.min() >= 1
    # multi-view rule: voxels seen by >= 3 frames are a subset, and the count is what the frames agree on
    assert len(vmap.points(3)[0]) < len(xyz)


def test_fusion_averages_noise_with_inverse_variance_weights():
    vmap = VoxelMap(1.0)
    vmap.integrate(np.array([[0.2, 0.5, 0.5]]), np.array([0.0]), np.array([0.1]))
    vmap.integrate(np.array([[0.8, 0.5, 0.5]]), np.array([100.0]), np.array([0.2]))
    xyz, intensity, frames = vmap.points(2)
    w1, w2 = 1 / 0.01, 1 / 0.04
    assert xyz[0, 0] == pytest.approx((0.2 * w1 + 0.8 * w2) / (w1 + w2))
    assert intensity[0] == pytest.approx(100.0 * w2 / (w1 + w2))
    assert frames.tolist() == [2]


def test_precision_gate_range():
    from hawkstereo.mapping.clouds import CloudGate, max_range_m

    calib = StereoCalibration(441.25, 441.25, 319.5, 199.5, 0.075)
    gate = CloudGate(sigma_d_px=0.25, max_relative_sigma=0.05)
    assert max_range_m(calib, gate) == pytest.approx(0.05 * 441.25 * 0.075 / 0.25)
    assert max_range_m(calib, gate, eta=2.0) == pytest.approx(2 * max_range_m(calib, gate))


# ---------------------------------------------------------------- IMU attitude


def test_imu_attitude_recovers_the_turn():
    from hawkstereo.mapping.poses import imu_attitude
    from hawkstereo.sequences.base import ImuSamples, StereoSequence
    from hawkstereo.synth.sequence import ImuNoise, Trajectory, camera_poses, imu_samples

    traj = Trajectory(duration_s=12.0, wobble_deg=0.0)  # the hover wobble's rates would pass for bias
    imu = imu_samples(traj, 200.0, ImuNoise(), np.random.default_rng(3))
    times = np.arange(12) * 1.0
    T_bc = body_from_camera(10.0, (0.1, 0, 0))
    truth = camera_poses(traj, times, T_bc)
    seq = StereoSequence(
        "imu",
        Path("."),
        "test",
        StereoCalibration(400, 400, 100, 80, 0.075),
        (times * 1e9).astype(np.int64),
        [],
        [],
        T_bc,
        truth_poses=truth,
        imu=ImuSamples((imu["t"] * 1e9).astype(np.int64), imu["gyro"], imu["accel"]),
    )
    att = imu_attitude(seq, anchor=(0, truth[0]))
    assert att.still
    err = [np.degrees(Rotation.from_matrix(a[:3, :3].T @ t[:3, :3]).magnitude()) for a, t in zip(att.poses, truth)]
    # this draw's gyro bias (about 6 mrad/s) gives 4 deg over the turn uncorrected; the still-start
    # estimate removes most of it (the turn's own start leaks about 1.5 mrad/s into it)
    assert max(err) < 1.2
    body = np.array([T @ invert(T_bc) for T in att.poses])  # the body's position is held, not the camera's
    np.testing.assert_allclose(body[:, :3, 3], np.repeat(body[:1, :3, 3], 12, axis=0), atol=1e-9)


# ---------------------------------------------------------------- a folder sequence with exact geometry


def plane_sequence(
    root: Path, frames: int = 4, shift_px: int = 12, z_m: float = 4.0, poses: bool = True, size=(96, 160)
):
    """A textured fronto-parallel plane at z_m, the rig sliding right by shift_px of image per frame."""
    calib = StereoCalibration(
        200.0, 200.0, (size[1] - 1) / 2, (size[0] - 1) / 2, 0.1, width=size[1], height=size[0], max_disparity=16
    )
    d = int(round(calib.fx * calib.baseline_m / z_m))  # 5 px
    wide = textured((size[0], size[1] + frames * shift_px + d + 4), seed=4)
    lines = ["t_ns,px,py,pz,qw,qx,qy,qz"]
    for k in range(frames):
        x0 = k * shift_px  # the rig slides right: the scene slides left in the image
        write_image(root / "left" / f"{k:04d}.png", wide[:, x0 : x0 + size[1]])
        write_image(root / "right" / f"{k:04d}.png", wide[:, x0 + d : x0 + d + size[1]])  # right(x) = left(x + d)
        lines.append(f"{k * 100_000_000},{k * shift_px * z_m / calib.fx:.6f},0,0,1,0,0,0")
    write_middlebury_calib(calib, root / "calib.txt")
    if poses:
        (root / "poses.csv").write_text("\n".join(lines) + "\n")
    return calib, z_m


def test_folder_sequence_maps_a_plane(tmp_path):
    from hawkstereo.mapping.build import MapConfig, build_map

    plane_sequence(tmp_path / "seq")
    seq = open_sequence(tmp_path / "seq")
    assert seq.layout == "hawkstereo folder" and len(seq) == 4 and seq.truth_poses is not None
    # 6 cm voxels: the plane at 4.0 m lies inside one layer of them; at 5 cm it lies on a voxel face, where a deep
    # fovea's sub-pixel steps (`--fovea-matcher bm`: 1/32 px, 1.3 cm here) split it into two layers that fail the
    # two-frame rule apart
    result = build_map(seq, MapConfig(min_frames=2, voxel_m=0.06))
    assert result.pose_source == "gt" and not result.skipped
    z = result.xyz[:, 2]
    assert len(z) > 500
    assert np.median(np.abs(z - 4.0)) < 0.05  # the plane, where the truth puts it
    # the fused map spans more than one frame: the rig slid 3 x 0.24 m, and the strips at both ends
    # that only one frame saw (0.24 m each) fail the two-frame rule
    # (1st-99th percentile spans: a few wrong matches at one frame's image border, kept or dropped by the
    # enhancement, must not set them: with min-max the gain was 0.17 with HEHDR and -0.02 without)
    span = lambda x: np.percentile(x, 99) - np.percentile(x, 1)  # noqa: E731
    gain = span(result.xyz[:, 0]) - span(result.first_cloud_world[:, 0])
    assert 0.15 < gain < 0.35


def test_missing_right_frame_and_unknown_layout(tmp_path):
    plane_sequence(tmp_path / "seq")
    (tmp_path / "seq" / "right" / "0002.png").unlink()
    with pytest.raises(HawkStereoError, match="0002.png"):
        open_sequence(tmp_path / "seq")
    (tmp_path / "other").mkdir()
    with pytest.raises(HawkStereoError, match="no known sequence layout"):
        open_sequence(tmp_path / "other")


def test_frames_without_pose_are_skipped_and_reported(tmp_path):
    from hawkstereo.cli import main

    plane_sequence(tmp_path / "seq", frames=5)
    lines = (tmp_path / "seq" / "poses.csv").read_text().splitlines()
    (tmp_path / "seq" / "poses.csv").write_text("\n".join(lines[:4]) + "\n")  # frames 3, 4 have no pose
    (tmp_path / "seq" / "times.csv").write_text("".join(f"{k * 100_000_000}\n" for k in range(5)))
    out = tmp_path / "map"
    assert main(["map", str(tmp_path / "seq"), "--out", str(out), "--no-progress", "--poses", "gt"]) == 0
    summary = json.loads((out / "map.json").read_text())
    assert summary["frames_used"] == 3
    assert [s["frame"] for s in summary["frames_skipped"]] == [3, 4]
    for name in ("map.ply", "map.pcd", "map.las", "trajectory.csv", "map_top.png", "map_view.png"):
        assert (out / name).is_file(), name


def test_bad_pose_requests_exit_2(tmp_path, capsys):
    """Each bad request is one line naming what is missing, exit 2, and no output folder."""
    from hawkstereo.cli import main

    plane_sequence(tmp_path / "seq", poses=False)
    for out, extra, needle in (
        ("a", ["--poses", "gt"], "--poses gt needs poses"),
        ("b", ["--poses", "imu"], "--poses imu needs IMU samples"),
        ("c", ["--frames", "a:b"], "--frames 'a:b'"),
        ("d", ["--poses", "slam"], "--poses 'slam' is unknown"),
    ):
        assert main(["map", str(tmp_path / "seq"), "--out", str(tmp_path / out), "--no-progress", *extra]) == 2
        err = capsys.readouterr().err
        assert needle in err and len(err.strip().splitlines()) == 1, err
        assert not (tmp_path / out).exists()
    assert main(["map", str(tmp_path / "nowhere"), "--no-progress"]) == 2
    assert "nowhere" in capsys.readouterr().err


# ---------------------------------------------------------------- outputs re-read by their own libraries


def test_las_pcd_ply_reread(tmp_path):
    import laspy
    import open3d as o3d

    from hawkstereo.mapping.export import write_las, write_open3d_cloud

    rng = np.random.default_rng(5)
    xyz = rng.uniform(-50, 50, (1000, 3)) + [4000.0, -1200.0, 115.0]  # survey-like coordinates
    grey = rng.integers(0, 256, 1000).astype(float)
    write_las(tmp_path / "m.las", xyz, grey, np.full(1000, 3))
    las = laspy.read(tmp_path / "m.las")
    np.testing.assert_allclose(np.stack([las.x, las.y, las.z], axis=1), xyz, atol=0.0006)  # mm scale
    assert np.array_equal(np.asarray(las.intensity) // 257, grey.astype(int))
    for suffix in ("pcd", "ply"):
        write_open3d_cloud(tmp_path / f"m.{suffix}", xyz, grey)
        back = o3d.io.read_point_cloud(str(tmp_path / f"m.{suffix}"))
        np.testing.assert_allclose(np.asarray(back.points), xyz, atol=1e-9)
        np.testing.assert_allclose(np.asarray(back.colors)[:, 0] * 255, grey, atol=0.6)


# ---------------------------------------------------------------- real recordings


def test_euroc_reader_and_map(tmp_path):
    from hawkstereo.cli import main

    seq = open_sequence(shared("euroc_V1_01_easy_micro"))
    assert seq.layout == "euroc" and len(seq) == 30 and len(seq.imu) > 600
    covered = np.isfinite(seq.truth_poses).all(axis=(1, 2))
    assert covered.sum() == 29  # the micro crop's ground truth starts one frame late
    left, right = seq.read(5)
    assert left.shape == (480, 752) and left.dtype == np.uint8
    out = tmp_path / "euroc"
    assert (
        main(
            [
                "map",
                str(shared("euroc_V1_01_easy_micro")),
                "--out",
                str(out),
                "--poses",
                "imu",
                "--frames",
                "0:10",
                "--no-progress",
            ]
        )
        == 0
    )
    summary = json.loads((out / "map.json").read_text())
    # EuRoC's gyro bias (about 0.08 rad/s about z) is found on the still start; attitude then stays
    # within a fraction of a degree of the truth
    assert summary["pose_error"]["ate_rotation_deg"]["rmse"] < 0.5
    assert summary["points_in_map"] > 5000


def test_karlsruhe_reader():
    seq = open_sequence(shared("karlsruhe_2010_03_09_drive_0023"))
    assert seq.layout == "karlsruhe" and len(seq) == 15 and seq.truth_source == "INS"
    steps = np.linalg.norm(np.diff(seq.truth_poses[:, :3, 3], axis=0), axis=1)
    assert 1.0 < np.median(steps) < 1.6  # about 12.6 m/s at 10 Hz
    # the camera looks along the direction of travel
    heading = seq.truth_poses[0, :3, 2]
    travel = seq.truth_poses[-1, :3, 3] - seq.truth_poses[0, :3, 3]
    assert heading @ travel / np.linalg.norm(travel) > 0.99


def test_rerun_recording(tmp_path):
    from hawkstereo.cli import main

    pytest.importorskip("rerun", reason="rerun-sdk (the 'rerun' extra) is not installed")
    plane_sequence(tmp_path / "seq")
    rrd = tmp_path / "map.rrd"
    assert main(["map", str(tmp_path / "seq"), "--out", str(tmp_path / "m"), "--rerun", str(rrd), "--no-progress"]) == 0
    data = rrd.read_bytes()
    assert data[:4] == b"RRF2"  # Rerun's file magic
    n = json.loads((tmp_path / "m" / "map.json").read_text())["points_in_map"]
    assert len(data) > 12 * n  # the map's points are in it


def test_bench_map_summaries_on_hand_written_rows():
    from hawkstereo.bench.map import consistency_row, method_means, report_markdown

    rows = [
        {"method": "Raw", "surface_median_m": 0.1, "points": 100, "trunk_detection_rate": None},
        {"method": "Raw", "surface_median_m": 0.3, "points": 300, "trunk_detection_rate": 0.5},
        {"method": "Fovea", "surface_median_m": 0.2, "points": 50},
    ]
    means = {m["method"]: m for m in method_means(rows)}
    assert means["Raw"]["surface_median_m"] == pytest.approx(0.2) and means["Raw"]["points"] == 200
    assert means["Raw"]["trunk_detection_rate"] == 0.5  # sequences without a value do not count
    assert means["Fovea"]["sequences"] == 1 and means["Fovea"]["trunk_detection_rate"] is None
    summary = {
        "frames_used": 3,
        "points_in_map": 10,
        "timings_s": {"total": 1.0},
        "frames": [
            {"frame": 0},
            {"consistency": {"median_m": 0.02, "p90_m": 0.05, "overlap": 0.9}, "icp": {"accepted": True}},
            {"consistency": {"median_m": 0.04, "p90_m": 0.07, "overlap": 0.7}, "icp": {"accepted": False}},
        ],
    }
    row = consistency_row("seq", "gt+icp", summary)
    assert row["residual_median_m"] == pytest.approx(0.03) and row["residual_p90_m"] == pytest.approx(0.06)
    assert row["overlap"] == pytest.approx(0.8) and row["icp_accepted"] == "1/2"
    md = report_markdown({"methods": rows, "poses": [], "real": [row], "scale": []})
    assert "| Raw | 2 | 0.200 |" in md and "1/2" in md


@pytest.mark.slow
def test_synthetic_orchard_pass_maps_trunks(tmp_path):
    """Render a short low pass through a Mitsuba orchard, map it from the CLI, score it against truth."""
    pytest.importorskip("mitsuba", reason="needs the synth extra (Mitsuba 3)")
    from hawkstereo.cli import main
    from hawkstereo.synth.sequence import generate_sequence

    seq = tmp_path / "seq"
    generate_sequence(
        seq, frames=12, duration_s=12.0, height_m=1.0, move_m=1.0, spp=4, cache_dir=tmp_path / "cache", progress=False
    )
    out = tmp_path / "map"
    assert main(["map", str(seq), "--out", str(out), "--trunks", "--no-progress"]) == 0
    summary = json.loads((out / "map.json").read_text())
    assert summary["sequence"]["layout"] == "hawkstereo folder" and summary["pose_source"] == "gt"
    assert summary["surface_distance"]["median_m"] < 0.15  # the map lies on the true surface
    assert summary["hfov_deg"]["map_measured"] > summary["hfov_deg"]["frame_measured"] + 90
    score = summary["trunks"]["score"]
    assert score["matched"] >= 3 and score["position_error_m"]["median"] < 0.3
    assert (out / "trunks.csv").is_file() and (out / "map_trunks.png").is_file()


def test_pixel_sigma_gates_and_weights():
    from hawkstereo.mapping.clouds import CloudGate, frame_cloud

    calib = StereoCalibration(400.0, 400.0, 4.5, 4.5, 0.1, width=10, height=10)
    depth = np.full((10, 10), 5.0, np.float32)
    sigma = np.full((10, 10), 0.1, np.float32)
    sigma[:5] = 1.0  # 20 % of the depth: dropped by the 5 % rule
    left = textured((10, 10))
    plain = frame_cloud(depth, calib, left, CloudGate(min_texture=0))
    gated = frame_cloud(depth, calib, left, CloudGate(min_texture=0, use_pixel_sigma=True), sigma_m=sigma)
    assert len(plain) == 100 and len(gated) == 50
    np.testing.assert_allclose(gated.sigma_m, 0.1)
    np.testing.assert_allclose(plain.sigma_m, 25.0 * 0.25 / 40.0)  # Z^2 sigma_d / (f B)


def test_a_corrupt_frame_is_skipped_and_the_map_still_written(tmp_path):
    from hawkstereo.cli import main

    plane_sequence(tmp_path / "seq", frames=5)
    (tmp_path / "seq" / "left" / "0002.png").write_bytes(b"not a png")
    out = tmp_path / "map"
    assert main(["map", str(tmp_path / "seq"), "--out", str(out), "--no-progress"]) == 0
    summary = json.loads((out / "map.json").read_text())
    assert summary["frames_used"] == 4
    assert summary["frames_skipped"][0]["frame"] == 2 and "0002.png" in summary["frames_skipped"][0]["file"]
    assert (out / "map.ply").is_file()


@pytest.mark.slow
def test_map_on_two_dask_workers_is_the_in_process_map(tmp_path):
    """The depth on a Dask LocalCluster, the fusion here in frame order: the same map, voxel for voxel, and a
    frame that fails on a worker is skipped and reported as it is in-process."""
    pytest.importorskip("distributed")
    from hawkstereo.mapping.build import MapConfig, build_map

    plane_sequence(tmp_path / "seq", frames=5)
    (tmp_path / "seq" / "left" / "0003.png").write_bytes(b"not a png")
    seq = open_sequence(tmp_path / "seq")
    local = build_map(seq, MapConfig(mesh=False))
    dask = build_map(seq, MapConfig(mesh=False, scheduler="processes", workers=2))
    assert "2 worker processes" in dask.stats["depth_computed"] and local.stats["depth_computed"].startswith("local")
    order = lambda r: np.lexsort(r.xyz.T)  # noqa: E731 - the hash map lists its voxels in no fixed order
    np.testing.assert_array_equal(dask.xyz[order(dask)], local.xyz[order(local)])
    np.testing.assert_array_equal(dask.n_frames[order(dask)], local.n_frames[order(local)])
    assert [s["frame"] for s in dask.skipped] == [s["frame"] for s in local.skipped] == [3]
    assert "0003.png" in dask.skipped[0]["reason"] or "0003.png" in dask.skipped[0]["file"]


def test_drop_occluded_keeps_a_plane_whole_and_says_so(tmp_path):
    """`map` (--drop-occluded by default) on the plane: nothing stands in front of it from any camera, so no
    point goes; map.json records the option and the count, and --keep-occluded turns it off."""
    from hawkstereo.cli import main

    plane_sequence(tmp_path / "seq")
    got = {}
    for drop, flag in ((True, []), (False, ["--keep-occluded"])):
        out = tmp_path / f"map{len(flag)}"
        assert main(["map", str(tmp_path / "seq"), "--out", str(out), "--no-progress", "--no-mesh", *flag]) == 0
        got[drop] = json.loads((out / "map.json").read_text())
    assert got[True]["config"]["map"]["drop_occluded"] and not got[False]["config"]["map"]["drop_occluded"]
    assert got[True]["voxels_occluded"] == got[False]["voxels_occluded"] == 0
    assert got[True]["points_in_map"] == got[False]["points_in_map"] > 500
