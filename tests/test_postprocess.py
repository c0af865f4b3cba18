"""Disparity post-processors (hawkstereo.postprocess): exact synthetic answers and the measured WLS effect."""

import json

import numpy as np
import pytest

from conftest import measured
from hawkstereo.calib import StereoCalibration
from hawkstereo.cli import main
from hawkstereo.errors import HawkStereoError
from hawkstereo.metrics import disparity_metrics
from hawkstereo.pipeline import run_pipeline
from hawkstereo.postprocess import POSTPROCESSORS, apply, check_supported, fill_rows, median_valid


def test_every_named_postprocessor_runs_and_none_is_the_identity():
    """Each name `--postprocess` offers has an implementation that keeps the grid and the valid values'
    range; an unknown name is refused in one line."""
    from hawkstereo.postprocess import check_name

    rng = np.random.default_rng(0)
    left = rng.integers(0, 255, (48, 64), dtype=np.uint8)
    right = np.roll(left, -4, axis=1)
    disp = np.full(left.shape, 4.0, np.float32)
    disp[10:14, 20:30] = np.nan
    calib = StereoCalibration(100, 100, 32, 24, 0.1, width=64, height=48)
    for name in POSTPROCESSORS:
        out = apply(name, disp, left, right, matcher="sgbm", calib=calib, params={})
        assert out.shape == disp.shape and np.nanmin(out) >= 0 and np.nanmax(out) <= 8, name
    np.testing.assert_array_equal(apply("none", disp, left, right, matcher="sgbm", calib=calib, params={}), disp)
    with pytest.raises(HawkStereoError, match="blur"):
        check_name("blur")


def test_median_keeps_nan_and_removes_an_isolated_spike():
    d = np.full((40, 50), 10.0, np.float32)
    d[20, 25] = 50.0  # isolated spike
    d[5:8, 30:33] = np.nan  # a hole, next to valid pixels
    d[0, 0] = np.nan  # a corner hole (border windows)
    out = median_valid(d)
    nan = np.isnan(d)
    assert np.array_equal(np.isnan(out), nan)
    assert out[20, 25] == 10.0
    assert np.all(out[~nan] == 10.0)  # windows with invalid pixels take the median of their valid ones


def test_median_of_an_empty_map_is_empty():
    d = np.full((10, 10), np.nan, np.float32)
    assert np.isnan(median_valid(d)).all()


def test_fill_fills_a_hole_in_a_plane_with_the_plane_value():
    d = np.full((30, 40), 7.25, np.float32)
    d[10:20, 12:25] = np.nan
    d[:, :3] = np.nan  # the left band no match reaches: filled from the right
    out = fill_rows(d)
    assert np.all(out == 7.25)


def test_fill_takes_the_background_and_leaves_empty_rows_empty():
    d = np.full((3, 10), np.nan, np.float32)
    d[0, :4], d[0, 6:] = 20.0, 5.0  # foreground left, background right of a hole
    out = fill_rows(d)
    assert np.all(out[0, 4:6] == 5.0) and np.all(out[0, :4] == 20.0)
    assert np.isnan(out[1:]).all()


def test_unknown_name_is_refused(motorcycle):
    with pytest.raises(HawkStereoError, match="unknown postprocess 'blur'"):
        apply("blur", motorcycle.gt, motorcycle.left, motorcycle.right, matcher="sgbm", calib=motorcycle.calib)
    with pytest.raises(HawkStereoError, match="unknown postprocess"):
        run_pipeline(motorcycle.left, motorcycle.right, motorcycle.calib, matcher="sgbm", postprocess="blur")


def test_wls_needs_a_classic_matcher():
    with pytest.raises(HawkStereoError, match="classic OpenCV matcher") as info:
        check_supported("wls", "hitnet-tiled")
    assert "\n" not in str(info.value)
    check_supported("wls", "sgbm-3way")
    check_supported("median", "hitnet-tiled")


def test_wls_on_motorcycle_is_measured(motorcycle):
    # Measured (OpenCV 4.14, lambda 8000, sigma 1.5): SGBM bad-3 20.2 % -> 21.5 % with WLS (density 84 -> 89 %):
    # WLS does not lower bad-3 here; assert it is not better by a 0.5-point margin, and that it densifies.
    base = run_pipeline(motorcycle.left, motorcycle.right, motorcycle.calib, matcher="sgbm")
    wls = run_pipeline(motorcycle.left, motorcycle.right, motorcycle.calib, matcher="sgbm", postprocess="wls")
    b, w = (
        disparity_metrics(base.disparity.values, motorcycle.gt),
        disparity_metrics(wls.disparity.values, motorcycle.gt),
    )
    assert w["bad3"] == measured(21.54, 0.05) and w["density"] == measured(89.38, 0.02)
    assert w["bad3"] > b["bad3"] + 0.5 and w["density"] > b["density"] + 2.0
    assert wls.config["postprocess"] == "wls" and "postprocess" in wls.timings_s
    assert np.isfinite(wls.depth_m).sum() == np.isfinite(wls.disparity.values).sum()


def test_fill_and_median_through_the_pipeline(motorcycle):
    base = run_pipeline(motorcycle.left, motorcycle.right, motorcycle.calib, matcher="sgbm")
    med = run_pipeline(motorcycle.left, motorcycle.right, motorcycle.calib, matcher="sgbm", postprocess="median")
    fill = run_pipeline(motorcycle.left, motorcycle.right, motorcycle.calib, matcher="sgbm", postprocess="fill")
    assert med.disparity.density == base.disparity.density
    assert fill.disparity.density > base.disparity.density
    keep = np.isfinite(base.disparity.values)
    assert np.array_equal(fill.disparity.values[keep], base.disparity.values[keep])


def test_cli_postprocess(motorcycle, tmp_path, capsys):
    from hawkstereo.calib import write_middlebury_calib
    from hawkstereo.imageio import write_image

    write_image(tmp_path / "im0.png", motorcycle.left)
    write_image(tmp_path / "im1.png", motorcycle.right)
    write_middlebury_calib(motorcycle.calib, tmp_path / "calib.txt")
    args = ["depth", str(tmp_path / "im0.png"), str(tmp_path / "im1.png"), "--calib", str(tmp_path / "calib.txt")]
    code = main([*args, "--out", str(tmp_path / "bad"), "--postprocess", "blur"])
    _, err = capsys.readouterr()
    assert code == 2 and "unknown postprocess 'blur'" in err and not (tmp_path / "bad" / "summary.json").exists()
    code = main([*args, "--out", str(tmp_path / "out"), "--preset", "fast", "--postprocess", "median"])
    capsys.readouterr()
    assert code == 0
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["settings"]["postprocess"] == "median"


def test_temporal_filter_exact():
    from hawkstereo.postprocess import temporal_filter

    first = np.array([[10.0, 10.0, np.nan, 5.0]], np.float32)
    second = np.array([[11.0, 12.5, 4.0, np.nan]], np.float32)
    assert np.array_equal(temporal_filter(None, first), first, equal_nan=True)
    out = temporal_filter(first, second, alpha=0.4, delta_px=1.0)
    # blended where both are valid within 1 px; a 2.5 px jump (an edge, motion) restarts; NaN stays NaN
    np.testing.assert_allclose(out, [[0.4 * 11 + 0.6 * 10, 12.5, 4.0, np.nan]], rtol=1e-6)
    assert np.array_equal(temporal_filter(first, second, alpha=1.0), second, equal_nan=True)
    # a still scene's noise: the filtered value's spread falls as the frames add up
    rng = np.random.default_rng(0)
    state = None
    for _ in range(30):
        state = temporal_filter(state, (5.0 + rng.normal(0, 0.2, (200, 200))).astype(np.float32))
    assert float(np.std(state)) == pytest.approx(0.1, rel=0.1)  # sqrt(alpha / (2 - alpha)) * 0.2 for alpha 0.4
    with pytest.raises(HawkStereoError, match="alpha"):
        temporal_filter(first, second, alpha=0.0)
    with pytest.raises(HawkStereoError, match="one rig, one size"):
        temporal_filter(first, second[:, :2])
