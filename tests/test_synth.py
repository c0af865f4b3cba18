"""Synthetic orchards: exact GT, binning/calibration, lightings, determinism, IMU. Tiny renders only."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

from hawkstereo.errors import HawkStereoError
from hawkstereo.synth.camera import SensorModel, bin2x2, oakd_calibration
from hawkstereo.synth.sequence import Trajectory, imu_samples, integrate_yaw, quaternion_wxyz

pytest.importorskip("mitsuba")

SCALE = 1.0 / 16.0  # 1280x800 -> 80x50 "HR", 40x25 "LR"


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("synth_cache")


@pytest.fixture(scope="module")
def small_layout():
    from hawkstereo.synth.scene import make_layout

    return make_layout(3, "orderly", n_rows=2, y_range_m=(0.0, 40.0), board_y_m=20.0)


def _tiny(res="800p"):
    return oakd_calibration("800p").scaled(SCALE) if res == "800p" else oakd_calibration("800p").scaled(SCALE / 2)


def test_oakd_calibration_is_centred_and_binning_is_scaled_half():
    hr, lr = oakd_calibration("800p"), oakd_calibration("400p")
    assert (hr.width, hr.height, lr.width, lr.height) == (1280, 800, 640, 400)
    assert hr.cx == 639.5 and hr.cy == 399.5 and lr.cx == 319.5 and lr.cy == 199.5
    assert lr.cx == pytest.approx(0.5 * (hr.cx + 0.5) - 0.5) and lr.fx == pytest.approx(hr.fx / 2)
    assert math.degrees(2 * math.atan(hr.width / 2 / hr.fx)) == pytest.approx(71.9)
    assert hr.baseline_m == 0.075 and hr.doffs == 0.0


def test_depth_aov_gives_exact_z_on_a_fronto_parallel_plane():
    from hawkstereo.synth import require_mitsuba
    from hawkstereo.synth.render import look_pose, render_depth

    mi_ = require_mitsuba()
    T = mi_.ScalarTransform4f
    # Camera at the origin looking along +y; a wall at y = 7.5 m facing it, much wider than the view.
    wall = T().translate([0, 7.5, 0]).rotate([1, 0, 0], 90).scale(50)
    scene = mi_.load_dict({"type": "scene", "wall": {"type": "rectangle", "to_world": wall}})
    calib = _tiny()
    z = render_depth(scene, look_pose([0, 0, 0], 90.0), calib)
    assert np.all(np.isfinite(z))
    np.testing.assert_allclose(z, 7.5, rtol=2e-6)  # z, not range along the ray (corners: range is 1.27 z)


def test_gt_disparity_is_fB_over_Z_and_target_depth_is_L(small_layout, cache):
    from hawkstereo.bench.ranging import RangingConfig, _pose, _target_pixels
    from hawkstereo.synth.render import gt_disparity, render_depth
    from hawkstereo.synth.scene import load_scene, sun_sky

    scene = load_scene(small_layout, sun_sky("noon"), cache, max_bounces=2)
    lr = oakd_calibration("400p")
    cfg = RangingConfig(board_y_m=20.0)
    crop = (320 - 8, 200 - 6, 16, 12)
    for L, j in ((6.0, 0), (21.0, 1)):
        z = render_depth(scene, _pose(cfg, L, j), lr, crop=crop)
        rows, cols = _target_pixels((16, 12))
        assert np.abs(z[rows, cols] - L).max() < 2e-3 * L  # jitter has no component along the line of sight
        d = gt_disparity(z, lr)
        np.testing.assert_array_equal(d, (lr.fx * lr.baseline_m / z.astype(np.float64)).astype(np.float32))
    sky = gt_disparity(np.array([[np.inf, 10.0]], np.float32), lr)
    assert np.isinf(sky[0, 0]) and sky[0, 1] == pytest.approx(lr.fx * 0.075 / 10.0)


def test_binned_grid_matches_scaled_calibration(cache):
    """Ground plane only: HR GT disparity averaged over 2x2 blocks / 2 equals the LR GT exactly
    (disparity is linear in the image on a plane), which holds only if LR = calib.scaled(0.5)."""
    from hawkstereo.synth.render import gt_disparity, look_pose, render_depth
    from hawkstereo.synth.scene import OrchardLayout, load_scene, sun_sky

    scene = load_scene(OrchardLayout(seed=0, planting="orderly", trees=[]), sun_sky("noon"), cache)
    hr = _tiny("800p")
    lr = hr.scaled(0.5)
    T = look_pose([0, 0, 1.5], 90.0, pitch_deg=-15.0, roll_deg=3.0)
    d_hr = gt_disparity(render_depth(scene, T, hr), hr)
    d_lr = gt_disparity(render_depth(scene, T, lr), lr)
    binned = bin2x2(d_hr) / 2.0
    ground = np.isfinite(binned) & np.isfinite(d_lr)
    assert ground.mean() > 0.5
    np.testing.assert_allclose(binned[ground], d_lr[ground], rtol=1e-4, atol=1e-5)
    # The half-pixel convention matters: a 0.5 px shift of cy would break this by far more.
    assert np.abs(binned[ground] - d_lr[ground]).max() < 1e-3


def test_lightings_differ_measurably(small_layout, cache):
    from hawkstereo.synth.render import look_pose, render_radiance
    from hawkstereo.synth.scene import load_scene, sun_sky

    T = look_pose([0, 8, 1.5], 90.0)
    calib = oakd_calibration("400p").scaled(0.25)  # 160x100
    stats = {}
    for name in ("dusk", "noon", "mixed"):
        rad = render_radiance(load_scene(small_layout, sun_sky(name), cache, max_bounces=2), T, calib, spp=2)
        p5, p95 = np.percentile(rad, [5, 95])
        stats[name] = (rad.mean(), p95 / max(p5, 1e-9))
    assert stats["dusk"][0] < 0.1 * stats["noon"][0]  # dim
    assert stats["noon"][0] > 1.2 * stats["mixed"][0] or stats["mixed"][0] > 1.2 * stats["noon"][0]
    ranges = sorted(s[1] for s in stats.values())
    assert ranges[-1] > 1.2 * ranges[0]  # dynamic ranges differ


def test_same_seed_same_images(small_layout, cache):
    from hawkstereo.synth.orchard import capture_pair, render_pair
    from hawkstereo.synth.render import look_pose
    from hawkstereo.synth.scene import load_scene, sun_sky

    scene = load_scene(small_layout, sun_sky("mixed"), cache, max_bounces=2)
    T = look_pose([0.5, 5, 1.6], 92.0)
    out = []
    for _ in range(2):
        pair = render_pair(scene, T, spp=2, seed=4, calib_hr=_tiny())
        out.append(capture_pair(pair, SensorModel(), np.random.default_rng(7), binning=True)[:2])
    np.testing.assert_array_equal(out[0][0], out[1][0])
    np.testing.assert_array_equal(out[0][1], out[1][1])
    assert out[0][0].shape == (25, 40)


def test_sensor_saturates_quantises_and_bins():
    sensor = SensorModel()
    rad = np.full((4, 6), 10.0)
    exp = sensor.auto_exposure(np.full((4, 6), 0.05))
    assert exp.gain == 1.0 and 0 < exp.time_ms < sensor.max_exposure_ms
    frame = sensor.capture(rad, exp, np.random.default_rng(0), binning=True)
    assert frame.shape == (2, 3) and frame.dtype == np.uint8 and np.all(frame == 255)
    dark = sensor.auto_exposure(np.full((4, 6), 1e-6))
    assert dark.time_ms == sensor.max_exposure_ms and dark.gain == sensor.max_gain
    # Binning halves the shot-noise std.
    rng = np.random.default_rng(1)
    flat = np.full((400, 400), 0.02)
    e = sensor.auto_exposure(flat)
    hr = sensor.capture(flat, e, rng).astype(float)
    lr = sensor.capture(flat, e, rng, binning=True).astype(float)
    assert lr.std() < 0.65 * hr.std()


def test_gyro_integration_reproduces_the_yaw_turn():
    traj = Trajectory(duration_s=12.0)
    imu = imu_samples(traj, 200.0, rng=np.random.default_rng(3))
    assert imu["gyro"].shape == (2401, 3)
    R0 = traj.rotation(0.0)
    assert math.degrees(integrate_yaw(imu["t"], imu["gyro_true"], R0)) == pytest.approx(360.0, abs=1e-3)
    noisy = math.degrees(integrate_yaw(imu["t"], imu["gyro"], R0))
    # Error budget: constant bias (std 0.003 rad/s) over 12 s, 3 sigma, plus white noise.
    assert abs(noisy - 360.0) < math.degrees(3 * 0.003 * 12.0) + 0.5
    # Hovering: the accelerometer reads about +g on body z.
    assert imu["accel_true"][:, 2].mean() == pytest.approx(9.81, abs=0.05)


def test_quaternion_roundtrip():
    from scipy.spatial.transform import Rotation

    q = quaternion_wxyz(Rotation.from_euler("z", 90.0, degrees=True).as_matrix())
    np.testing.assert_allclose(q, [math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)], atol=1e-9)


def test_tiny_sequence_is_written(tmp_path, cache):
    from hawkstereo.synth.sequence import generate_sequence

    info = generate_sequence(
        tmp_path / "seq", frames=2, duration_s=2.0, size_scale=0.125, spp=1, cache_dir=cache, progress=False
    )
    seq = tmp_path / "seq"
    for name in (
        "left/000000.png",
        "right/000001.png",
        "depth/000000.npy",
        "calib.txt",
        "poses.csv",
        "imu.csv",
        "imu_truth.csv",
        "trunks.csv",
        "sequence.json",
    ):
        assert (seq / name).is_file(), name
    assert len((seq / "poses.csv").read_text().splitlines()) == 3
    assert len((seq / "imu.csv").read_text().splitlines()) == 1 + 401
    assert info["size"] == [80, 50]


def test_missing_mitsuba_names_the_extra(monkeypatch):
    import hawkstereo.synth as synth

    monkeypatch.setitem(sys.modules, "mitsuba", None)
    with pytest.raises(HawkStereoError, match="synth"):
        synth.require_mitsuba()


def test_rendered_pair_is_rectified_and_matches_to_the_true_range(small_layout, cache):
    """End to end: board at 6 m, HR window rendered, binned through the sensor, SGBM -> ~6 m."""
    from hawkstereo.bench.ranging import RangingConfig, _crop_calibrations, _target_pixels, render_view
    from hawkstereo.pipeline import run_pipeline
    from hawkstereo.synth.camera import Exposure
    from hawkstereo.synth.scene import load_scene, sun_sky

    cfg = RangingConfig(board_y_m=20.0, crop_lr=(96, 64), spp=4)
    scene = load_scene(small_layout, sun_sky("noon"), cache, max_bounces=2)
    view = render_view(cfg, lambda _: scene, "noon", 6.0, 0, cache)
    sensor = SensorModel()
    exposure = Exposure(**view.exposure)
    rng = np.random.default_rng(0)
    left = sensor.capture(view.radiance_left, exposure, rng, binning=True)
    right = sensor.capture(view.radiance_right, exposure, rng, binning=True)
    lr_crop, _ = _crop_calibrations(cfg)
    depth = run_pipeline(left, right, lr_crop, matcher="sgbm").depth_m
    rows, cols = _target_pixels(cfg.crop_lr)
    assert abs(np.nanmean(depth[rows, cols]) - 6.0) < 0.3
