"""The ranging benchmark's method list: presets as rows, padding for fixed-tile matchers, skips with a reason."""

from __future__ import annotations

import numpy as np
import pytest

from hawkstereo.bench.ranging import (
    HITNET_TILE,
    METHODS,
    Method,
    RangingConfig,
    _crop_calibrations,
    _pad_pair,
    available_methods,
    markdown_tables,
    run_method,
)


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
    np.testing.assert_array_equal(pl[y0:y0 + 120, x0:x0 + 192], left)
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
    ok, skipped = available_methods(cfg, [Method("Raw", "none", "none"), Method("best", preset="best",
                                                                             pad_to=HITNET_TILE)])
    assert [m.name for m in ok] == ["Raw"]
    assert "HITNet model not found" in skipped["best"]
    text = markdown_tables({"methods": ["Raw"], "skipped": skipped, "scenes": {}})
    assert "best: HawkStereoError: HITNet model not found" in text


def test_best_needs_the_pad_on_the_crop():
    from hawkstereo.stereo.learned import default_hitnet_path

    if not default_hitnet_path().is_file():
        pytest.skip("HITNet model not present")
    cfg = RangingConfig()
    left, right, lr = _pair(cfg)
    ok, skipped = available_methods(cfg, [Method("unpadded", preset="best")])
    assert not ok and "larger than the image" in skipped["unpadded"]
    z = run_method(Method("best", preset="best", pad_to=HITNET_TILE), left, right, lr, "sgbm")
    assert z.shape == left.shape
    truth = lr.fx * lr.baseline_m / 3.0
    assert abs(np.nanmedian(z[20:100, 40:150]) - truth) < 0.05 * truth
