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
    assert name == "none" and alike < MISMATCH_THRESHOLD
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


def test_docs_figures_are_the_committed_run():
    """Every figure docs/hehdr.md section 7 quotes comes from docs/bench_adaptive.json, and the shipped
    threshold is that run's choice on all cases, rounded."""
    import json
    from pathlib import Path

    docs = Path(__file__).resolve().parents[1] / "docs"
    run = json.loads((docs / "bench_adaptive.json").read_text())
    text = (docs / "hehdr.md").read_text().split("## 7. Enhancement only where it pays")[1].split("## Data")[0]
    s = run["summary"]
    assert MISMATCH_THRESHOLD == round(s["threshold_all"], 3) == s["shipped_threshold"]
    assert f"{s['threshold_all']:.4f}" in text and f"({MISMATCH_THRESHOLD:g})" in text
    agree = sum(abs(t - s["threshold_all"]) < 1e-9 for t in s["folds"].values())
    assert f"{agree} of the {len(s['folds'])} folds" in text
    real, synth = s["sets"]["real"], s["sets"]["synthetic"]
    row_real = (
        f"| real ({real['lit_alike_cases']} alike, {real['differ_cases']} relit) | {real['alike_bad3_native']:.2f} | "
        f"{real['alike_bad3_hehdr']:.2f} | {real['alike_bad3_gated']:.2f} | "
        f"+{real['alike_worst_gated_minus_native']:.2f} | {real['differ_gain_hehdr']:.2f} | "
        f"{real['differ_gain_gated']:.2f} | {100 * real['differ_gain_kept']:.1f} % |"
    )
    row_synth = (
        f"| rendered orchards ({synth['lit_alike_cases']} alike) | {synth['alike_bad3_native']:.2f} | "
        f"{synth['alike_bad3_hehdr']:.2f} | {synth['alike_bad3_gated']:.2f} | "
        f"+{synth['alike_worst_gated_minus_native']:.2f} |"
    )
    assert row_real in text and row_synth in text
    assert f"from {synth['alike_bad3_native']:.2f} to {synth['alike_bad3_hehdr']:.2f} %" in text
    alike = [r for r in run["rows"] if r["change"] == "none"]
    enhanced = sum(r["mismatch"] > MISMATCH_THRESHOLD for r in alike)
    assert enhanced == s["shipped_alike_enhanced"] and f"{enhanced} of the {len(alike)} lit-alike" in text
    orchard = [r["mismatch"] for r in alike if r["kind"] == "synthetic"]
    assert f"orchards {min(orchard):.3f}-{max(orchard):.3f}" in text
    nearest = min(run["recordings"], key=lambda r: abs(r["mismatch"] - MISMATCH_THRESHOLD))
    assert nearest["recording"].endswith("selfie") and f"{abs(nearest['mismatch'] - MISMATCH_THRESHOLD):.3f}" in text


def test_presets_note_is_the_committed_run():
    import json
    from pathlib import Path

    docs = Path(__file__).resolve().parents[1] / "docs"
    means = json.loads((docs / "bench_adaptive.json").read_text())["summary"]["as_recorded_set_mean_bad3"]
    note = (docs / "presets.md").read_text().replace("\n  ", " ")
    assert f"native {means['native']:.2f}, hehdr {means['hehdr']:.2f}, auto {means['auto']:.2f}" in note
