import numpy as np
import pytest

from conftest import measured, shifted_pair
from hawkstereo.calib import StereoCalibration
from hawkstereo.errors import HawkStereoError
from hawkstereo.metrics import disparity_metrics
from hawkstereo.pipeline import check_rectified, run_pipeline
from hawkstereo.stereo import MATCHERS
from hawkstereo.stereo.classic import SGBM_PARAMS, params_markdown, resolve_params

CALIB = StereoCalibration(fx=400, fy=400, cx=119.5, cy=59.5, baseline_m=0.1, width=240, height=120, max_disparity=32)


@pytest.mark.parametrize("matcher", ["bm", "sgbm", "sgbm-3way", "sgbm-hh", "sgbm-hh4"])
@pytest.mark.parametrize("upscale", ["none", "bicubic"])
def test_constant_shift_is_recovered_on_both_grids(matcher, upscale):
    left, right = shifted_pair(12)
    result = run_pipeline(left, right, CALIB, matcher=matcher, upscale=upscale)
    d = result.disparity.values
    inner = d[10:-10, 50:-10]  # away from the left band no match can reach
    assert result.disparity.eta == 1.0 and d.shape == left.shape and d.dtype == np.float32
    assert np.isfinite(inner).mean() > 0.9
    assert np.nanmedian(np.abs(inner - 12)) < 0.25
    eta = 2.0 if upscale == "bicubic" else 1.0
    assert result.disparity_fine.eta == eta and result.disparity_fine.shape == (120 * eta, 240 * eta)
    # depth uses the native calibration: Z = f B / d
    assert np.nanmedian(result.depth_m[10:-10, 50:-10]) == pytest.approx(400 * 0.1 / 12, rel=0.02)
    assert set(result.timings_s) >= {"enhance", "upscale", "match", "total"}


def test_pixel_parameters_scale_with_eta():
    native = resolve_params(SGBM_PARAMS, {}, CALIB, 1.0, 240)
    fine = resolve_params(SGBM_PARAMS, {}, CALIB.scaled(2), 2.0, 480)
    assert native["num_disparities"] == 32 and fine["num_disparities"] == 64
    assert native["block_size"] == 5 and fine["block_size"] == 11  # odd(2 * 5)
    assert fine["speckle_window"] == 4 * native["speckle_window"]
    assert fine["speckle_range"] == 2 * native["speckle_range"]
    assert fine["disp12_max_diff"] == 2 * native["disp12_max_diff"]
    assert fine["uniqueness_ratio"] == native["uniqueness_ratio"]
    assert "num_disparities" in params_markdown()


def test_bad_parameters_and_names_are_clear_errors():
    left, right = shifted_pair(8)
    with pytest.raises(HawkStereoError, match="unknown matcher parameter"):
        run_pipeline(left, right, CALIB, matcher_params={"blocksize": 3})
    with pytest.raises(HawkStereoError, match=r"outside"):
        run_pipeline(left, right, CALIB, matcher_params={"block_size": 999})
    with pytest.raises(HawkStereoError, match="known: .*sgbm"):
        MATCHERS.get("psmnet")
    with pytest.raises(HawkStereoError, match="differ in size"):
        run_pipeline(left, right[:, :-1], CALIB)
    with pytest.raises(HawkStereoError, match="calibration is for"):
        run_pipeline(left[:, :-2], right[:, :-2], CALIB)


def test_inputs_are_not_mutated(motorcycle):
    left, right = motorcycle.left.copy(), motorcycle.right.copy()
    run_pipeline(left, right, motorcycle.calib, enhance="he", upscale="bicubic")
    np.testing.assert_array_equal(left, motorcycle.left)
    np.testing.assert_array_equal(right, motorcycle.right)


def test_sgbm_on_bundled_motorcycle_stays_under_measured_bad3(motorcycle):
    # Measured 2026-12-15 (OpenCV 4.14): SGBM bad-3 20.19 %, density 84.39 %, EPE 1.112 px; BM bad-3 29.79 %.
    raw = run_pipeline(motorcycle.left, motorcycle.right, motorcycle.calib, matcher="sgbm")
    m = disparity_metrics(raw.disparity.values, motorcycle.gt)
    assert m["bad3"] == measured(20.19, 0.05) and m["density"] == measured(84.39, 0.02) and m["epe"] == measured(1.112)
    bm = disparity_metrics(
        run_pipeline(motorcycle.left, motorcycle.right, motorcycle.calib, matcher="bm").disparity.values, motorcycle.gt
    )
    assert m["bad3"] < bm["bad3"]  # SGBM's smoothness term must help on this scene


def test_depth_of_known_pixels_matches_gt_within_geometry(motorcycle):
    calib = motorcycle.calib
    result = run_pipeline(motorcycle.left, motorcycle.right, calib, matcher="sgbm")
    z_gt = calib.depth_from_disparity(motorcycle.gt)
    ok = np.isfinite(z_gt) & np.isfinite(result.depth_m)
    err_m = np.abs(result.depth_m[ok] - z_gt[ok])
    # dZ = Z^2 dd / (f B): a well-matched pixel (|dd| <= 1 px) must be within one disparity quantum of depth
    quantum = z_gt[ok] ** 2 / (calib.fx * calib.baseline_m)
    good = np.abs(result.disparity.values[ok] - motorcycle.gt[ok]) <= 1.0
    assert np.all(err_m[good] <= 1.05 * quantum[good])
    assert np.median(err_m) < 0.5 * np.median(quantum)  # typical match is sub-pixel
    assert np.median(z_gt[ok]) == pytest.approx(
        calib.fx * calib.baseline_m / (np.nanmedian(motorcycle.gt) + calib.doffs), rel=0.05
    )


def test_vertical_offset_check_refuses_unrectified_pair(motorcycle):
    check_rectified(motorcycle.left, motorcycle.right)  # a rectified pair passes
    shifted = np.roll(motorcycle.right, 9, axis=0)
    with pytest.raises(HawkStereoError, match="not look rectified"):
        check_rectified(motorcycle.left, shifted)


def test_deep_fovea_keeps_near_field_and_gains_far_field(motorcycle):
    from hawkstereo.metrics import far_field_depth_error

    calib = motorcycle.calib

    def score(**kwargs):
        r = run_pipeline(motorcycle.left, motorcycle.right, calib, matcher="sgbm", **kwargs)
        return (
            disparity_metrics(r.disparity.values, motorcycle.gt)["bad3"],
            far_field_depth_error(r.disparity.values, motorcycle.gt, calib, 10)["far_rel_err_median"],
            r,
        )

    native_bad3, native_far, native = score()
    fovea_bad3, fovea_far, fovea = score(upscale="bicubic", fovea_px=10.0)
    # Measured: bad-3 20.17 -> 20.17, far-field median depth error 0.73 % -> 0.61 % (0.48 % when a tile needed
    # 2 % of far pixels, not half: Motorcycle's background is a strip that most of its tiles only touch)
    assert abs(fovea_bad3 - native_bad3) < 0.3
    assert fovea_far < native_far - 0.08
    near = native.disparity.values > 12
    np.testing.assert_array_equal(fovea.disparity.values[near], native.disparity.values[near])
    assert fovea.disparity_fine.eta == 2.0 and fovea.config["fovea_px"] == 10.0


def test_depth_is_the_same_from_either_grid():
    from hawkstereo.geometry import depth_map, point_cloud

    left, right = shifted_pair(12)
    result = run_pipeline(left, right, CALIB, matcher="sgbm", upscale="bicubic")
    fine_depth = depth_map(result.disparity_fine, CALIB)  # x2 grid, scaled calibration inside
    assert fine_depth.shape == (240, 480)
    assert np.nanmedian(fine_depth[20:-20, 100:-20]) == pytest.approx(
        np.nanmedian(result.depth_m[10:-10, 50:-10]), rel=0.01
    )
    cloud = point_cloud(result.disparity, CALIB, left)
    assert np.allclose(np.median(cloud.xyz[:, 2]), 400 * 0.1 / 12, rtol=0.02)
