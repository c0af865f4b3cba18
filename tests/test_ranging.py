"""The ranging benchmark's method list (presets as rows, padding for fixed-tile matchers, skips with a reason),
its crop window and its target reading."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from hawkstereo.bench.ranging import (
    HITNET_TILE,
    METHODS,
    Method,
    RangingConfig,
    _crop_calibrations,
    _pad_pair,
    _target_pixels,
    available_methods,
    crop_window,
    crop_window_hr,
    markdown_tables,
    ranging_cases,
    run_method,
    target_depth,
    target_depth_hr,
    unavailable_reason,
)
from hawkstereo.upscale import UPSCALERS


def _pair(cfg, shift=3):
    lr, _ = _crop_calibrations(cfg)
    rng = np.random.default_rng(1)
    left = rng.integers(0, 255, (lr.height, lr.width), dtype=np.uint8)
    return left, np.roll(left, -shift, axis=1), lr


def test_methods_keep_the_legacy_rows_and_add_the_presets():
    names = [m.name for m in METHODS]
    assert names[:7] == ["Raw", "HEHDR", "HESR", "HEHDR+HESR", "HEHDR+HESR fovea", "SR+HE", "Bicubic x2"]
    assert tuple(METHODS[0]) == ("Raw", "none", "none", None)  # legacy 4-tuple unpacking still works
    presets = {m.name: m for m in METHODS if m.preset}
    assert presets["hawk"].preset == "hawk" and presets["hawk"].pad_to is None
    assert presets["best"].preset == "best" and presets["best"].pad_to == HITNET_TILE


def test_pad_pair_centres_the_crop_and_shifts_the_principal_point():
    cfg = RangingConfig()
    left, right, lr = _pair(cfg)
    pl, pr, calib, (y0, x0) = _pad_pair(left, right, lr, (320, 240))
    assert pl.shape == pr.shape == (240, 320) and (y0, x0) == (60, 64)
    np.testing.assert_array_equal(pl[y0 : y0 + 120, x0 : x0 + 192], left)
    assert calib.cx == lr.cx + 64 and calib.cy == lr.cy + 60 and (calib.width, calib.height) == (320, 240)
    assert calib.fx == lr.fx and calib.baseline_m == lr.baseline_m


def test_preset_row_runs_on_the_crop_and_reads_the_true_shift():
    cfg = RangingConfig()
    left, right, lr = _pair(cfg)
    z = run_method(Method("hawk", preset="hawk"), left, right, lr, "sgbm")
    assert z.shape == left.shape
    truth = lr.fx * lr.baseline_m / 3.0
    assert abs(np.nanmedian(z[20:100, 40:150]) - truth) < 0.02 * truth


def test_best_is_skipped_with_the_reason_when_hitnet_is_missing(monkeypatch, tmp_path):
    monkeypatch.setenv("HAWKSTEREO_HITNET", str(tmp_path / "missing.onnx"))
    cfg = RangingConfig()
    ok, skipped = available_methods(
        cfg, [Method("Raw", "none", "none"), Method("best", preset="best", pad_to=HITNET_TILE)]
    )
    assert [m.name for m in ok] == ["Raw"]
    assert skipped["best"] == f"HITNet model not found at {tmp_path / 'missing.onnx'}"
    text = markdown_tables({"methods": ["Raw"], "skipped": skipped, "scenes": {}})
    assert "Skipped methods (stage not available): best: HITNet model not found at" in text


def test_unavailable_reasons_are_found_without_running_the_pipeline(monkeypatch):
    import hawkstereo.pipeline as pipeline

    def refuse(*args, **kwargs):
        raise AssertionError("available_methods must not run the pipeline")

    monkeypatch.setattr(pipeline, "run_pipeline", refuse)
    cfg = RangingConfig()
    assert unavailable_reason(Method("Raw", "none", "none"), cfg) is None
    assert unavailable_reason(Method("x", "nope", "none"), cfg).startswith("unknown enhancer 'nope'")
    assert unavailable_reason(Method("x", preset="nope"), cfg).startswith("unknown preset 'nope'")
    assert unavailable_reason(Method("x", "none", "none"), replace(cfg, matcher="onnx:/no/such.onnx")) == (
        "ONNX matcher model not found at /no/such.onnx"
    )
    ok, skipped = available_methods(cfg, [Method("Raw", "none", "none"), Method("bad", "none", "nope")])
    assert [m.name for m in ok] == ["Raw"] and skipped == {
        "bad": f"unknown upscaler 'nope'; known: {', '.join(UPSCALERS.names())}"
    }


def test_tile_reason_counts_the_pad_and_the_x2_grid(monkeypatch, tmp_path):
    model = tmp_path / "hitnet.onnx"
    model.write_bytes(b"")  # only its presence is checked
    monkeypatch.setenv("HAWKSTEREO_HITNET", str(model))
    cfg = RangingConfig()
    reason = unavailable_reason(Method("unpadded", preset="best"), cfg)
    assert reason == (
        "the 320x240 px tile of hitnet-tiled is larger than the 192x120 px image it would match; "
        "pad the crop (Method.pad_to)"
    )
    assert unavailable_reason(Method("best", preset="best", pad_to=HITNET_TILE), cfg) is None
    assert unavailable_reason(Method("x2", "none", "bicubic"), replace(cfg, matcher="hitnet-tiled")) is None  # 384x240


def test_crop_window_is_centred_and_doubles_on_the_800p_grid():
    assert crop_window((192, 120)) == (224, 140, 192, 120)
    assert crop_window_hr((192, 120)) == (448, 280, 384, 240)
    lr, hr = _crop_calibrations(RangingConfig())
    assert (lr.width, lr.height, hr.width, hr.height) == (192, 120, 384, 240)
    assert (lr.max_disparity, hr.max_disparity) == (16.0, 32.0)


def test_target_depth_on_both_grids():
    rows, cols = _target_pixels((6, 4))  # centre (row 2, col 3): neighbours (2, 2), (2, 4), (1, 3), (3, 3)
    lr = np.full((4, 6), np.nan)
    lr[2, 2], lr[2, 4], lr[1, 3] = 10.0, 12.0, 14.0
    assert target_depth(lr, rows, cols) == 12.0
    assert np.isnan(target_depth(np.full((4, 6), np.nan), rows, cols))
    hr = np.full((8, 12), np.nan)
    hr[4:6, 4:6] = [[10.0, 11.0], [np.nan, 12.0]]  # LR (2, 2): block mean 11
    hr[2, 6] = 20.0  # LR (1, 3): one valid pixel
    assert target_depth_hr(hr, rows, cols) == 15.5


def test_ranging_cases_cover_every_lighting_and_distance_in_order():
    cases = ranging_cases(RangingConfig(distances=(6.0, 21.0), lightings=("dusk", "noon")))
    assert [(c.lighting, c.lighting_index, c.distance_m) for c in cases] == [
        ("dusk", 0, 6.0),
        ("dusk", 0, 21.0),
        ("noon", 1, 6.0),
        ("noon", 1, 21.0),
    ]


def test_best_needs_the_pad_on_the_crop():
    from hawkstereo.stereo.learned import default_hitnet_path

    if not default_hitnet_path().is_file():
        pytest.skip("HITNet model not present")
    cfg = RangingConfig()
    left, right, lr = _pair(cfg)
    ok, skipped = available_methods(cfg, [Method("unpadded", preset="best")])
    assert not ok and "larger than the 192x120 px image" in skipped["unpadded"]
    z = run_method(Method("best", preset="best", pad_to=HITNET_TILE), left, right, lr, "sgbm")
    assert z.shape == left.shape
    truth = lr.fx * lr.baseline_m / 3.0
    assert abs(np.nanmedian(z[20:100, 40:150]) - truth) < 0.05 * truth


def test_a_burst_of_identical_frames_reads_as_one_frame():
    from conftest import shifted_pair
    from hawkstereo.bench.ranging import run_method_burst
    from hawkstereo.calib import StereoCalibration

    left, right = shifted_pair(6, shape=(120, 192))
    calib = StereoCalibration(441.25, 441.25, 96.0, 60.0, 0.075, width=192, height=120, max_disparity=16)
    method = Method("hawk temporal x3", preset="hawk", frames=3)
    one = run_method(method, left, right, calib, "sgbm")
    burst = run_method_burst(method, [(left, right)] * 3, calib, "sgbm")
    np.testing.assert_allclose(burst, one, rtol=1e-6)
    assert np.isfinite(one).mean() > 0.5
