import cv2
import numpy as np
import pytest

from hawkstereo.calib import StereoCalibration
from hawkstereo.errors import HawkStereoError
from hawkstereo.imageio import read_disparity, read_pfm, write_pfm
from hawkstereo.metrics import disparity_metrics, far_field_depth_error, ranging_stats
from hawkstereo.types import Disparity


def test_pfm_round_trip_keeps_orientation_and_inf(tmp_path):
    a = np.arange(12, dtype=np.float32).reshape(3, 4)
    a[1, 2] = np.inf
    write_pfm(tmp_path / "a.pfm", a)
    b = read_pfm(tmp_path / "a.pfm")
    np.testing.assert_array_equal(a, b)
    d = read_disparity(tmp_path / "a.pfm")
    assert np.isnan(d[1, 2]) and d[2, 3] == 11
    assert not list(tmp_path.glob(".*tmp"))  # atomic write leaves no temporary


def test_every_gt_encoding(tmp_path):
    raw8 = np.array([[0, 8, 40]], np.uint8)
    cv2.imwrite(str(tmp_path / "g8.png"), raw8)
    np.testing.assert_array_equal(read_disparity(tmp_path / "g8.png", png_scale=4), [[np.nan, 2.0, 10.0]])
    np.testing.assert_array_equal(read_disparity(tmp_path / "g8.png", png_scale=1), [[np.nan, 8.0, 40.0]])
    with pytest.raises(HawkStereoError, match="scale"):
        read_disparity(tmp_path / "g8.png")
    cv2.imwrite(str(tmp_path / "g16.png"), np.array([[0, 256 * 3 + 128]], np.uint16))
    np.testing.assert_array_equal(read_disparity(tmp_path / "g16.png"), [[np.nan, 3.5]])
    np.savez(tmp_path / "g.npz", np.array([[1.5, np.nan, np.inf]], np.float32))
    np.testing.assert_array_equal(read_disparity(tmp_path / "g.npz"), [[1.5, np.nan, np.nan]])
    (tmp_path / "bad.pfm").write_bytes(b"Pf\n10 10\n-1\n" + b"\0" * 8)
    with pytest.raises(HawkStereoError, match="truncated"):
        read_pfm(tmp_path / "bad.pfm")


def test_disparity_metrics_exact():
    gt = np.array([[10, 10, 10, 10, 10, np.nan]], np.float32)
    pred = np.array([[10.2, 11.5, 13.5, np.nan, 10, 99]], np.float32)
    m = disparity_metrics(pred, gt)
    assert m["n_gt"] == 5 and m["density"] == pytest.approx(80.0)
    assert m["bad0.5"] == pytest.approx(60.0)  # 11.5, 13.5, invalid
    assert m["bad3"] == pytest.approx(40.0) and m["accuracy"] == pytest.approx(60.0)
    assert m["bad3_valid"] == pytest.approx(25.0)
    assert m["epe"] == pytest.approx((0.2 + 1.5 + 3.5 + 0) / 4, rel=1e-5)
    masked = disparity_metrics(pred, gt, mask=np.array([[1, 1, 0, 0, 1, 1]], bool))
    assert masked["bad3"] == 0.0 and masked["n_gt"] == 3


def test_far_field_error_exact():
    calib = StereoCalibration(fx=100, fy=100, cx=0, cy=0, baseline_m=1.0)
    gt = np.array([[2.0, 4.0, 50.0]], np.float32)  # depths 50, 25, 2 m
    pred = np.array([[2.5, np.nan, 50.0]], np.float32)
    far = far_field_depth_error(pred, gt, calib, max_gt_disparity=5)
    assert far["n_far"] == 2 and far["far_coverage"] == pytest.approx(50.0)
    assert far["far_rel_err_median"] == pytest.approx(100 * abs(40 - 50) / 50)


def test_ranging_stats():
    s = ranging_stats(np.array([20.0, 22.0, np.nan]), 21.0)
    assert s["tau"] == pytest.approx(0.0) and s["n"] == 2 and s["std_m"] == pytest.approx(np.sqrt(2))


def test_disparity_to_native_block_mean_and_nan():
    fine = np.full((4, 6), 8.0, np.float32)
    fine[0, 0] = fine[0, 1] = fine[1, 0] = np.nan  # 3 of 4 invalid -> invalid
    fine[2, 2] = np.nan  # 1 of 4 invalid -> mean of the rest
    fine[3, 3] = 10.0
    native = Disparity(fine, 2.0).to_native((2, 3))
    assert native.eta == 1.0 and native.shape == (2, 3)
    assert np.isnan(native.values[0, 0])
    assert native.values[1, 1] == pytest.approx((8 + 8 + 10) / 3 / 2)
    assert native.values[0, 2] == 4.0
    with pytest.raises(HawkStereoError):
        Disparity(np.zeros((2, 2), np.float64))


def test_roughness_bins_are_searchsorted_s_answer():
    """`uncertainty.bin_index` counts edges by comparison: the bins of a search over the edges, NaN in bin 0,
    values on an edge in the bin above it, infinity in the last."""
    from hawkstereo import uncertainty

    rng = np.random.default_rng(0)
    rough = rng.gamma(0.5, 1.0, (200, 300)).astype(np.float32)
    rough[rng.random(rough.shape) < 0.1] = np.nan
    rough[0, :12] = np.array([*uncertainty.ROUGHNESS_EDGES[:-1], np.inf], np.float32)
    edges = np.asarray(uncertainty.ROUGHNESS_EDGES[1:-1], np.float32)
    expected = np.searchsorted(edges, np.nan_to_num(rough, nan=0.0), side="right")
    got = uncertainty.bin_index(rough)
    assert got.dtype == np.int16 and np.array_equal(got, expected)
    assert got[0, :12].tolist() == [0, *range(1, 11), 10]
