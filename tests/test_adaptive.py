"""Enhancement only where it pays (enhance/adaptive.py): the lighting mismatch and the choice it drives."""

import numpy as np
import pytest

from hawkstereo.bench.relight import apply_change
from hawkstereo.enhance.adaptive import MISMATCH_THRESHOLD, adaptive_hehdr, choose_enhancer, lighting_mismatch
from hawkstereo.enhance.hehdr import hehdr
from hawkstereo.errors import HawkStereoError


def _grey(view):
    import cv2

    return cv2.cvtColor(view, cv2.COLOR_RGB2GRAY) if view.ndim == 3 else view


def test_mismatch_is_exact_on_known_level_maps():
    rng = np.random.default_rng(0)
    view = rng.integers(0, 256, (100, 200), dtype=np.uint8)
    assert lighting_mismatch(view, view) == 0.0
    shifted = np.roll(view, 7, axis=1)  # parallax moves pixels, not the grey-level distribution
    assert lighting_mismatch(view, shifted) == 0.0
    flat_a, flat_b = np.full((50, 50), 24, np.uint8), np.full((50, 50), 56, np.uint8)
    assert lighting_mismatch(flat_a, flat_b) == pytest.approx(np.log(64 / 32))  # (56 + 8) / (24 + 8)


def test_lit_alike_pair_is_left_alone_and_relit_ones_are_enhanced(motorcycle):
    left, right = _grey(motorcycle.left), _grey(motorcycle.right)
    name, alike = choose_enhancer(left, right)
    assert name == "none" and alike < MISMATCH_THRESHOLD / 2
    out = adaptive_hehdr(left, right)
    assert all(np.array_equal(a, b) for a, b in zip(out, (left, right)))
    for change in ("exposure0.4", "gamma2.0", "exposure2.5"):
        relit = _grey(apply_change(motorcycle.right, change, pair=motorcycle.name))
        name, mismatch = choose_enhancer(left, relit)
        assert name == "hehdr" and mismatch > 3 * MISMATCH_THRESHOLD, change
        out = adaptive_hehdr(left, relit)
        assert all(np.array_equal(a, b) for a, b in zip(out, hehdr(left, relit)))


def test_the_pipeline_records_what_the_pair_chose(motorcycle):
    from hawkstereo.evaluation import matching_calibration
    from hawkstereo.metrics import disparity_metrics
    from hawkstereo.pipeline import run_pipeline
    from hawkstereo.settings import PipelineSettings

    calib, _ = matching_calibration(motorcycle)
    relit = apply_change(motorcycle.right, "exposure0.4", pair=motorcycle.name)
    bad3 = {}
    for label, right in (("alike", motorcycle.right), ("relit", relit)):
        for enhance in ("auto", "none", "hehdr"):
            settings = PipelineSettings(preset=None, enhance=enhance, matcher="sgbm-3way", upscale="none")
            result = run_pipeline(motorcycle.left, right, calib, settings)
            bad3[label, enhance] = disparity_metrics(result.disparity.values, motorcycle.gt)["bad3"]
            if enhance == "auto":
                assert result.config["enhance_chosen"] == ("none" if label == "alike" else "hehdr")
                assert result.config["lighting_mismatch"] >= 0
    assert bad3["alike", "auto"] == bad3["alike", "none"]  # exactly native SGBM where the light is alike
    assert bad3["relit", "auto"] == bad3["relit", "hehdr"] < bad3["relit", "none"] - 5


def test_mismatch_refuses_colour_or_float_views():
    with pytest.raises(HawkStereoError, match="grey uint8"):
        lighting_mismatch(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4, 3), np.uint8))


def _row(pair, kind, change, mismatch, none, hehdr):
    from hawkstereo.bench.adaptive import CaseRow

    return CaseRow(pair, pair, kind, change, mismatch, none, hehdr)


def test_threshold_leave_one_out_on_hand_written_cases():
    from hawkstereo.bench.adaptive import best_threshold, leave_one_out, summarise

    rows = [
        _row("a", "real", "none", 0.02, 20.0, 21.0),  # lit alike: HEHDR costs a point
        _row("a", "real", "exposure0.4", 0.80, 40.0, 21.0),
        _row("b", "real", "none", 0.04, 10.0, 10.5),
        _row("b", "real", "gamma2.0", 0.60, 30.0, 12.0),
        _row("s", "synthetic", "none", 0.03, 12.0, 15.0),
    ]
    # the best thresholds lie between the lit-alike cases (<= 0.04) and the relit ones (>= 0.60); the one
    # candidate there is their midpoint
    assert best_threshold(rows) == pytest.approx(0.32)
    folds, held = leave_one_out(rows)
    assert set(folds) == {"a", "b", "s"} and len(held) == len(rows)
    summary = summarise(rows, shipped=0.1)
    real = summary["sets"]["real"]
    assert real["alike_bad3_gated"] == real["alike_bad3_native"] == 15.0
    assert real["differ_gain_hehdr"] == pytest.approx(18.5) and real["differ_gain_kept"] == pytest.approx(1.0)
    assert summary["sets"]["synthetic"]["alike_bad3_gated"] == 12.0
    assert summary["shipped_alike_enhanced"] == 0 and summary["shipped_alike_cases"] == 3
