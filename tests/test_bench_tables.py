"""The benchmark summaries behind the docs' tables, with exact answers on hand-written rows."""

import math

import numpy as np
import pytest

from hawkstereo.bench import batch, depth_survey, pipeline, postprocess, presets
from hawkstereo.cli import main


def test_bench_help_lists_every_benchmark(capsys):
    assert main(["bench", "--help"]) == 0
    out = capsys.readouterr().out
    for name in ("batch", "depth-survey", "lighting", "map", "pipeline", "postprocess", "presets", "ranging", "sr"):
        assert f"  {name} " in out, name


# batch


def test_batch_medians_and_speedup_over_one_worker():
    rows = batch.summarise(
        [
            batch.Measurement("local (in-process)", (6.0, 8.0, 7.0), (3.0, 1.0, 2.0)),
            batch.Measurement("dask, 1 worker", (4.0, 6.0, 5.0), (4.0, 5.0, 6.0)),
            batch.Measurement("dask, 2 workers", (11.0, 9.0, 10.0), (2.5, 2.0, 3.0)),
        ]
    )
    assert [(r.setting, r.frames_per_s, r.total_s, r.speedup_vs_1_worker) for r in rows] == [
        ("local (in-process)", 7.0, 2.0, 1.4),
        ("dask, 1 worker", 5.0, 5.0, 1.0),
        ("dask, 2 workers", 10.0, 2.5, 2.0),
    ]
    assert rows[2].runs == (11.0, 9.0, 10.0)  # every run kept, in order
    env = {"cpu_count": 2, "processor": "x86_64", "python": "3.11"}
    md = batch.markdown(rows, 4, "sgbm", 3, env, {"before": 0.5, "after": 1.0})
    assert md.startswith(
        "Batch throughput, 4 frames 640x400, `sgbm`, median of 3 runs, 2 CPU cores (x86_64, "
        "Python 3.11), 1-min load average 0.5 before / 1.0 after:\n\n"
    )
    assert "| setting | frames/s | x 1 worker | total s (incl. start-up) |\n|---|---|---|---|\n" in md
    assert "| dask, 2 workers | 10.00 | 2.00 | 2.50 |\n" in md


# pipeline


def test_pipeline_stage_medians_and_ratios_to_native_sgbm():
    runs = [
        {"upscale": 0.002, "match": 0.010, "total": 0.020},
        {"match": 0.030, "total": 0.040},
        {"upscale": 0.004, "match": 0.020, "total": 0.030},
    ]
    assert [pipeline.median_ms(runs, s) for s in pipeline.STAGES] == pytest.approx([2.0, 20.0, 30.0])
    times = [
        pipeline.StageTimes("sgbm", "none", 0.0, 40.0, 50.0),
        pipeline.StageTimes("sgbm-3way", "none", 0.0, 30.0, 40.0),
        pipeline.StageTimes("bm", "bicubic", 2.0, 190.0, 200.0),
    ]
    rows = pipeline.summarise(times)
    assert [(r.ratio_to_sgbm, r.ratio_to_sgbm3way) for r in rows] == [(1.0, 1.25), (0.8, 1.0), (4.0, 5.0)]
    md = pipeline.markdown(rows, 7)
    assert md.startswith(
        "Median of 7 runs, 640x400 grey pair (Motorcycle resampled), this machine.\n\n| matcher | "
        "upscale | upscale_ms | match_ms | total_ms | ratio_to_sgbm | ratio_to_sgbm3way |\n"
    )
    assert "| bm | bicubic | 2.00 | 190.00 | 200.00 | 4.00 | 5.00 |\n" in md


def test_pipeline_cases_skip_the_learned_preset_without_its_model():
    with_model = [c.matcher for c in pipeline.cases(True)]
    without = [c.matcher for c in pipeline.cases(False)]
    assert with_model[:4] == ["bm", "sgbm", "sgbm-3way", "sgbm-hh4"] and len(with_model) == 12 + 3
    assert without == [m for m in with_model if m != "preset best"]


# postprocess


def _post_rows(fill_far_common=2.0):
    rows = []
    for base in postprocess.BASES:
        rows += [
            postprocess.PairRow("P", base, "none", 20.0, 5.0, 80.0, 0.1, 0.0, 2.0, 50.0, 40.0),
            postprocess.PairRow("Q", base, "none", 30.0, 6.0, 70.0, 0.3, 0.0),
            postprocess.PairRow("P", base, "fill", 10.0, 9.0, 100.0, 0.2, 0.01, fill_far_common, 4.0, 40.0),
            postprocess.PairRow("Q", base, "fill", 39.0, 12.0, 100.0, 0.4, 0.03),
        ]
    return rows


def test_postprocess_means_skip_pairs_without_a_far_field():
    summary = postprocess.summarise(_post_rows(), ("none", "fill"))
    assert [(s.base, s.postprocess) for s in summary][:2] == [("sgbm", "none"), ("sgbm", "fill")]
    fill = summary[1]
    assert (fill.bad3, fill.bad3_valid, fill.density, fill.far_common, fill.far_all) == (24.5, 10.5, 100.0, 2.0, 4.0)
    assert fill.ms_per_pair == pytest.approx(300.0) and fill.post_ms == pytest.approx(20.0)
    assert math.isnan(postprocess.mean([None, float("nan")]))


def test_postprocess_rule_needs_half_a_point_on_every_base_and_no_far_field_loss():
    assert postprocess.wins(postprocess.summarise(_post_rows(), ("none", "fill"))) == {"fill": True}  # 25 -> 24.5
    assert postprocess.wins(postprocess.summarise(_post_rows(2.06), ("none", "fill"))) == {"fill": False}
    rows = [
        r
        if not (r.base == "hawk" and r.postprocess == "fill" and r.pair == "Q")
        else postprocess.PairRow("Q", "hawk", "fill", 39.5, 12.0, 100.0, 0.4, 0.03)
        for r in _post_rows()
    ]
    assert postprocess.wins(postprocess.summarise(rows, ("none", "fill"))) == {"fill": False}  # one base short


def test_postprocess_tables():
    rows = _post_rows()
    assert "far_rel_err_common" not in postprocess.row_dict(rows[1])  # no far field: blank, not n/a
    summary = postprocess.summarise(rows, ("none", "fill"))
    from dataclasses import asdict

    md = postprocess.markdown(
        {
            "environment": {"date_utc": "D"},
            "far_threshold_px": 10.0,
            "pairs": ["P", "Q"],
            "rows": [postprocess.row_dict(r) for r in rows],
            "summary": [asdict(s) for s in summary],
            "wins": postprocess.wins(summary),
        }
    )
    assert (
        "| base | postprocess | bad3 | bad3_valid | density | far_common | far_all | ms_per_pair | post_ms |\n"
        "|---|---|---|---|---|---|---|---|---|\n| sgbm | none | 25.00 | 5.50 | 75.00 | 2.00 | 50.00 | 200.00 | "
        "0.00 |\n"
    ) in md
    assert "Winners under the rule: fill.\n" in md
    assert "| Q | sgbm | none | 30.00 | 6.00 | 70.00 |  |  | 0.30 |\n" in md


# presets

NATIVE = {"enhance": "none", "matcher": "sgbm-3way", "upscale": "none"}
CANDS = {
    "none/bm": {**NATIVE, "matcher": "bm"},
    "none/sgbm-3way": NATIVE,
    "hehdr/sgbm-3way": {**NATIVE, "enhance": "hehdr"},
    "hehdr/sgbm-3way/bicubic-fovea10": {**NATIVE, "enhance": "hehdr", "upscale": "bicubic", "fovea_px": 10.0},
    "none/hitnet": {**NATIVE, "matcher": "hitnet"},
}


def _summary(**changes):
    s = {
        "none/bm": (30.0, 3.0, 40.0, 0.8),
        "none/sgbm-3way": (21.0, 2.6, 50.0, 1.0),
        "hehdr/sgbm-3way": (20.5, 2.4, 51.0, 1.02),
        "hehdr/sgbm-3way/bicubic-fovea10": (20.6, 2.3, 150.0, 3.0),
        "none/hitnet": (15.0, 2.5, 900.0, 18.0),
    }
    s.update(changes)
    return {n: presets.CandidateSummary(bad3, 80.0, far, 50.0, ms, ratio) for n, (bad3, far, ms, ratio) in s.items()}


def test_presets_rules_pick_fast_hawk_best():
    assert presets.choose(_summary(), CANDS) == presets.Choice(
        "none/sgbm-3way", "hehdr/sgbm-3way/bicubic-fovea10", "none/hitnet"
    )
    # far-field tie within 0.05 points: the quicker
    assert presets.choose(_summary(**{"hehdr/sgbm-3way": (20.5, 2.34, 51.0, 1.02)}), CANDS).hawk == "hehdr/sgbm-3way"
    # over 3x native SGBM 3-way's time (issue 19's target): out of hawk's reach
    slow = {"hehdr/sgbm-3way/bicubic-fovea10": (20.6, 2.3, 170.0, 3.1)}
    assert presets.choose(_summary(**slow), CANDS).hawk == "hehdr/sgbm-3way"
    # fast: a native candidate just over 1 point behind the best native one is out
    assert presets.choose(_summary(**{"none/sgbm-3way": (21.6, 2.6, 50.0, 1.0)}), CANDS).fast == "hehdr/sgbm-3way"


def test_best_is_the_most_accurate_field_within_one_point_and_twenty_times_sgbm():
    cands = {**CANDS, "none/hitnet-tiled": {**NATIVE, "matcher": "hitnet-tiled"}}
    cands["none/hitnet-tiled-gate"] = {**cands["none/hitnet-tiled"], "matcher_params": {"gate": 0.2}}
    base = {"none/hitnet-tiled": (4.0, 2.0, 1500.0, 30.0), "none/hitnet-tiled-gate": (4.8, 2.2, 850.0, 17.0)}
    # the lowest bad-3 costs 30x: the gated one, 0.8 points behind at 17x, is chosen over it
    assert presets.choose(_summary(**base), cands).best == "none/hitnet-tiled-gate"
    # 1.2 points behind: out of the margin, and no other candidate within it is that quick: the lowest far error
    behind = {**base, "none/hitnet-tiled-gate": (5.2, 2.2, 850.0, 17.0)}
    assert presets.choose(_summary(**behind), cands).best == "none/hitnet-tiled"
    # within the margin and quick enough, the lowest far-field error wins, not the quickest
    quicker = {**base, "none/hitnet": (4.9, 2.5, 300.0, 6.0)}
    assert presets.choose(_summary(**quicker), cands).best == "none/hitnet-tiled-gate"


def _loo_rows():
    bad3 = {"none/sgbm-3way": {"A": 20.0, "B": 26.0, "C": 20.0}, "hehdr/sgbm-3way": {"A": 20.0, "B": 20.0, "C": 20.0}}
    return [presets.PairRow(p, n, v, 5.0, 80.0, 1.0, 0.1, None) for n, by in bad3.items() for p, v in by.items()]


def test_presets_summary_and_leave_one_out():
    cands = {n: CANDS[n] for n in ("none/sgbm-3way", "hehdr/sgbm-3way")}
    rows, names, pairs = _loo_rows(), list(cands), ["A", "B", "C"]
    times = {"none/sgbm-3way": 50.0, "hehdr/sgbm-3way": 51.0}
    summary = presets.summarise(rows, names, pairs, times, 50.0, {"none/sgbm-3way": None, "hehdr/sgbm-3way": 0.25})
    native, hehdr = summary["none/sgbm-3way"], summary["hehdr/sgbm-3way"]
    assert (native.bad3, native.density, native.time_ms, native.ratio, native.fovea_area_640x400) == (
        22.0,
        80.0,
        50.0,
        1.0,
        None,
    )
    assert math.isnan(native.far_common) and math.isnan(native.far_all)  # no pair with a far field
    assert (hehdr.bad3, hehdr.ratio, hehdr.fovea_area_640x400) == (20.0, 1.02, 0.25)
    chosen = presets.choose(summary, cands)
    assert chosen == presets.Choice("hehdr/sgbm-3way", "hehdr/sgbm-3way", "hehdr/sgbm-3way")
    folds = presets.leave_one_out(rows, names, pairs, times, 50.0, cands)
    # without B, both tie on bad-3 (and on the far field: no far pair): the quicker / the first wins
    assert folds == [
        presets.Fold("A", *["hehdr/sgbm-3way"] * 3),
        presets.Fold("B", *["none/sgbm-3way"] * 3),
        presets.Fold("C", *["hehdr/sgbm-3way"] * 3),
    ]
    assert presets.fold_agreement(folds, chosen) == {"fast": 2, "hawk": 2, "best": 2}


def test_presets_sets_weigh_alike_and_poses_are_held_out_together():
    # two real pairs and three rendered ones (two lightings of pose p0, one of p1)
    bad3 = {"A": 10.0, "B": 20.0, "p0/dusk": 40.0, "p0/noon": 20.0, "p1/noon": 30.0}
    rows = [presets.PairRow(p, "none/sgbm-3way", v, 5.0, 80.0, 1.0, 0.1, None) for p, v in bad3.items()]
    assert presets.set_of("p0/dusk") == "synthetic" and presets.set_of("A") == "real"
    assert presets.group_of("p0/dusk") == presets.group_of("p0/noon") == "p0"
    assert presets.set_mean(rows, "bad3") == (15.0 + 30.0) / 2  # not the mean of the five (24.0)
    assert presets.set_mean(rows[:2], "bad3") == 15.0  # one set: its own mean
    cands = {"none/sgbm-3way": CANDS["none/sgbm-3way"]}
    folds = presets.leave_one_out(rows, list(cands), list(bad3), {"none/sgbm-3way": 50.0}, 50.0, cands)
    assert [f.held_out for f in folds] == ["A", "B", "p0", "p1"]
    table = presets.set_summaries(rows, list(cands))[0]
    assert (table["real_bad3"], table["synthetic_bad3"]) == (15.0, 30.0)


def test_synthetic_orchard_pairs_are_named_by_pose_and_lighting(tmp_path):
    from hawkstereo.calib import StereoCalibration, write_middlebury_calib
    from hawkstereo.datasets import synthetic_orchard_pairs
    from hawkstereo.imageio import write_image, write_pfm

    for lighting in ("dusk", "noon"):
        d = tmp_path / "set" / "400p" / f"orchard_orderly_s0_{lighting}_001"
        view = np.full((8, 12), 100, np.uint8)
        write_image(d / "im0.png", view)
        write_image(d / "im1.png", view)
        write_pfm(d / "disp0GT.pfm", np.full((8, 12), 2.0, np.float32))
        write_middlebury_calib(StereoCalibration(10.0, 10.0, 6.0, 4.0, 0.075, width=12, height=8), d / "calib.txt")
    pairs = synthetic_orchard_pairs(tmp_path)
    assert [p.name for p in pairs] == ["orchard_orderly_s0_001/dusk", "orchard_orderly_s0_001/noon"]
    assert pairs[0].gt.shape == (8, 12) and pairs[0].calib.baseline_m == 0.075
    assert synthetic_orchard_pairs(tmp_path / "set" / "800p") == []


def test_presets_two_sigma_coverage_and_shipped_names():
    table = {"sources": {"sgbm": {"sigma_d_px": [1.0, 2.0]}}}
    e = np.array([1.5, 2.5, 3.9, 4.1], np.float32)
    assert presets.coverage(table, {"sgbm": (np.array([0, 0, 1, 1]), e, e)}) == (50.0, 4)
    assert presets.shipped_presets(presets.candidates()) == {
        "fast": "none/sgbm-3way",
        "hawk": "auto/sgbm-3way/bicubic-fovea10",
        "best": "none/hitnet-tiled-gate0.2+sgbm-3way/bicubic-fovea10",
    }


def test_presets_markdown():
    from dataclasses import asdict

    rows = [presets.PairRow("A", "hehdr/sgbm-3way", 20.0, 5.0, 80.0, 1.0, 0.1, None, 2.0, 50.0, 30.0)]
    summary = {"hehdr/sgbm-3way": asdict(presets.CandidateSummary(20.0, 80.0, 2.0, 50.0, 51.0, 1.02, None))}
    choice = {"fast": "hehdr/sgbm-3way", "hawk": "hehdr/sgbm-3way", "best": "hehdr/sgbm-3way"}
    md = presets.markdown(
        {
            "environment": {"date_utc": "D"},
            "far_threshold_px": 10.0,
            "rows": [presets.row_dict(r) for r in rows],
            "summary": summary,
            "base_sgbm3way_ms": 50.0,
            "chosen": choice,
            "folds": [{"held_out": "A", **choice}],
            "fold_agreement": {"fast": 1, "hawk": 1, "best": 1},
            "shipped_presets": {},
            "coverage": [asdict(presets.CoverageRow(k, "hehdr/sgbm-3way", "A", 95.0, 96.0, 10)) for k in choice],
            "uncertainty_table": {"sources": {"sgbm": {"sigma_d_px": [1.0, 2.0]}}, "roughness_edges_px": [0, 1, 9]},
        }
    )
    assert (
        "| candidate | chosen as | bad3 | density | far_common | far_all | ms_640x400 | x_sgbm3way | sr_area |\n"
        "|---|---|---|---|---|---|---|---|---|\n"
        "| hehdr/sgbm-3way | best | 20.00 | 80.00 | 2.00 | 50.00 | 51.00 | 1.02 | n/a |\n"
    ) in md
    assert "folds that pick the same candidate: fast 1/1, hawk 1/1, best 1/1" in md
    assert "- fast: leave-one-out coverage 95.0-95.0 %, mean 95.0 %" in md
    assert "| source | b0 | b1 |\n|---|---|---|\n| sgbm | 1.00 | 2.00 |" in md


# depth survey


def test_depth_survey_cases_and_table(tmp_path):
    (tmp_path / "middeval3_trainingQ" / "Teddy").mkdir(parents=True)
    (tmp_path / "middeval3_trainingQ" / "Teddy" / "calib.txt").write_text("")
    oak = tmp_path / "oakd_stereodemo"
    oak.mkdir()
    (oak / "desk_left.png").write_bytes(b"")
    ka = tmp_path / "karlsruhe_2010_03_09_drive_0023" / "images"
    ka.mkdir(parents=True)
    for k in range(5):
        (ka / f"I1_{k:06d}.png").write_bytes(b"")
    cases = depth_survey.calibrated_pairs(tmp_path)
    assert [c.pair for c in cases] == [
        "MiddEval3Q-Teddy",
        "OAK-D-desk",
        "Karlsruhe-000000",
        "Karlsruhe-000001",
        "Karlsruhe-000002",
    ]
    assert cases[1].right == oak / "desk_right.png" and cases[2].right == ka / "I2_000000.png"
    rows = [depth_survey.SurveyRow("T", 0, 100, 81.5, 1.5, 2.25, 120.0), depth_survey.SurveyRow("X", 2)]
    md = depth_survey.markdown(rows, "none", "none", "sgbm")
    assert md.startswith(
        "`hawkstereo depth --enhance none --upscale none --matcher sgbm`\n\n"
        "| pair | exit | points | density | median_depth_m | p95_depth_m | total_ms |\n"
    )
    assert "| T | 0 | 100 | 81.50 | 1.50 | 2.25 | 120.00 |\n| X | 2 |  |  |  |  |  |\n" in md


def test_presets_docs_are_the_report_of_the_committed_rows():
    """docs/presets.md's generated part is `markdown` of the run's rows (docs/bench_presets.json), unchanged."""
    import json
    from pathlib import Path

    docs = Path(__file__).resolve().parents[1] / "docs"
    payload = json.loads((docs / "bench_presets.json").read_text())
    assert presets.markdown(payload) in (docs / "presets.md").read_text()
    rows = [presets.PairRow(**{k: r.get(k) for k in presets.PairRow.__dataclass_fields__}) for r in payload["rows"]]
    names = list(payload["candidates"])
    summary = presets.summarise(
        rows, names, [r.pair for r in rows], payload["time_640x400_ms"], payload["base_sgbm3way_ms"]
    )
    assert presets.choose(summary, payload["candidates"]) == presets.Choice(**payload["chosen"])
    assert presets.set_summaries(rows, names) == payload["set_summary"]


def test_presets_reading_quotes_the_committed_run():
    """The numbers of docs/presets.md's hand-written Reading, re-derived from docs/bench_presets.json."""
    import json
    from pathlib import Path

    docs = Path(__file__).resolve().parents[1] / "docs"
    p = json.loads((docs / "bench_presets.json").read_text())
    reading = " ".join((docs / "presets.md").read_text().split("## Reading", 1)[1].split())
    s, sets = p["summary"], {r["candidate"]: r for r in p["set_summary"]}
    hawk, sgbm_fovea = "auto/sgbm-3way+bm/bicubic-fovea10", "auto/sgbm-3way/bicubic-fovea10"
    best = "none/hitnet-tiled-gate0.2+bm/bicubic-fovea10"
    gated, tiles = "none/hitnet-tiled-gate0.2+sgbm-3way/bicubic-fovea10", "none/hitnet-tiled+sgbm-3way/bicubic-fovea10"
    n = len(p["folds"])

    def pair(field, a, b, fmt=".2f", table=s):
        return f"{table[a][field]:{fmt}} against {table[b][field]:{fmt}}"

    expected = [
        ", ".join(f"{k} = `{v}`" for k, v in p["chosen"].items()),
        ", ".join(f"{k} {v}/{n}" for k, v in p["fold_agreement"].items()),
        f"bad-3 {pair('bad3', hawk, sgbm_fovea)} (real {sets[hawk]['real_bad3']:.2f} / "
        f"{sets[sgbm_fovea]['real_bad3']:.2f}, orchards {sets[hawk]['synthetic_bad3']:.2f} / "
        f"{sets[sgbm_fovea]['synthetic_bad3']:.2f}), far field {pair('far_common', hawk, sgbm_fovea)} % (real "
        f"{sets[hawk]['real_far_common']:.2f} / {sets[sgbm_fovea]['real_far_common']:.2f}, orchards "
        f"{sets[hawk]['synthetic_far_common']:.2f} / {sets[sgbm_fovea]['synthetic_far_common']:.2f}), "
        f"{s[hawk]['ratio']:.2f}x against {s[sgbm_fovea]['ratio']:.2f}x native SGBM 3-way on this frame "
        f"({s[hawk]['time_ms']:.1f} / {s[sgbm_fovea]['time_ms']:.1f} ms",
        f"bad-3 {pair('bad3', best, gated)} with the SGBM 3-way fovea and {s[tiles]['bad3']:.2f} with HITNet on "
        f"every tile, far field {pair('far_common', best, gated)} and {s[tiles]['far_common']:.2f} %, "
        f"{s[best]['ratio']:.1f}x native SGBM 3-way per 640x400 frame ({s[best]['time_ms']:.0f} against "
        f"{s[gated]['time_ms']:.0f} ms with the SGBM 3-way fovea, {s[tiles]['time_ms']:.0f} with every tile)",
        f"+{s[best]['bad3'] - s[tiles]['bad3']:.2f} points at {s[best]['ratio']:.1f}x",
        f"({pair('time_ms', 'hehdr/sgbm-3way', 'none/sgbm-3way', '.1f')} ms for `none/sgbm-3way`, bad-3 "
        f"{pair('bad3', 'hehdr/sgbm-3way', 'none/sgbm-3way')})",
        f"native SGBM 3-way's pipeline {p['base_sgbm3way_ms']:.1f} ms",
    ]
    for preset in p["chosen"]:
        loo = [c["coverage_loo"] for c in p["coverage"] if c["preset"] == preset]
        expected.append(f"{preset} {np.mean(loo):.1f} %")
    for line in expected:
        assert line in reading, line
    # best meets issue 19's target in this run; hawk is within its 3x on the presets' frame
    assert s[best]["ratio"] <= presets.RULES.best_max_ratio
    assert s[best]["bad3"] - s[tiles]["bad3"] <= presets.RULES.best_bad3_margin
    assert s[hawk]["ratio"] <= presets.RULES.hawk_max_ratio


# verify


def test_verify_summary_ranges_each_kind_and_counts_undecided():
    from hawkstereo.bench import verify

    def row(kind, full, half, s320, s160, preset="fast"):
        r = {"kind": kind, "preset": preset, "agreement_full": full, "agreement_half": half}
        r |= {"agreement_full_ms": 30.0, "agreement_half_ms": 10.0}
        if preset == "fast":
            r |= {"swap_320": s320, "swap_160": s160, "swap_320_ms": 40.0, "swap_160_ms": 8.0}
        return r

    rows = [
        row("real", 0.9, 0.92, 0.0, 0.01),
        row("real", 0.6, 0.7, 0.1, None),
        row("real, views swapped", 0.3, 0.35, 0.95, 1.0),
        row("noise", 0.0, 0.05, None, None),
        row("real", 0.5, 0.55, None, None, preset="best"),
    ]
    got = {e["check"]: e for e in verify.summarise(rows)}
    assert list(got) == [
        "agreement, full resolution, fast",
        "agreement, half resolution, fast",
        "agreement, full resolution, best",
        "agreement, half resolution, best",
        "swap fraction, copy 320 px wide",
        "swap fraction, copy 160 px wide",
    ]
    half = got["agreement, half resolution, fast"]
    assert (half["real"], half["real, views swapped"], half["noise"], half["median_ms"]) == (
        "0.700-0.920",
        "0.350-0.350",
        "0.050-0.050",
        10.0,
    )
    assert got["agreement, full resolution, best"]["real"] == "0.500-0.500"
    s160 = got["swap fraction, copy 160 px wide"]
    got_160 = (s160["real"], s160["real undecided"], s160["noise"], s160["noise undecided"])
    assert got_160 == ("0.010-0.010", 1, "none", 1)
    assert s160["threshold"] == 0.75 and s160["median_ms"] == 8.0


# fovea-tiles


def _tile_rows(far_by_case: dict, area_by_case: dict, bad3: float = 10.0):
    from hawkstereo.bench.fovea_tiles import Row

    pairs = ("Teddy-2003", "orchard_orderly_s0_000/noon", "orchard_orderly_s0_001/noon")
    return [
        Row(pair, case, bad3, far + (0.2 if "/" in pair else 0.0), area_by_case[case])
        for pair in pairs
        for case, far in far_by_case.items()
    ]


def test_fovea_tiles_rule_takes_the_least_deep_area_among_far_field_ties():
    from hawkstereo.bench import fovea_tiles

    far = {"0.02": 2.40, "0.1": 2.38, "0.5": 2.42, "1": 2.50, fovea_tiles.NO_FOVEA: 2.80}
    area = {"0.02": 0.5, "0.1": 0.45, "0.5": 0.40, "1": 0.25, fovea_tiles.NO_FOVEA: 0.0}
    rows = _tile_rows(far, area)
    s = fovea_tiles.summary(rows)
    assert s["0.1"]["far"]["real"] == pytest.approx(2.38) and s["0.1"]["far"]["synthetic"] == pytest.approx(2.58)
    assert s["0.1"]["far"]["mean"] == pytest.approx(2.48)
    # within 0.05 points of the lowest (0.1): 0.02 and 0.5; the least area of them; 1 is 0.12 behind
    assert fovea_tiles.choose(rows) == "0.5"
    assert set(fovea_tiles.folds(rows).values()) == {"0.5"}
    # with 0.5 out of the tie, the least area of the rest (the no-fovea row is never a candidate)
    assert fovea_tiles.choose(_tile_rows({**far, "0.5": 2.44}, area)) == "0.1"


def test_fovea_tiles_rule_keeps_within_the_bad3_margin():
    from hawkstereo.bench import fovea_tiles

    rows = _tile_rows({"0.02": 2.40, "0.5": 2.41}, {"0.02": 0.5, "0.5": 0.4})
    rows = [
        r if r.case != "0.5" else fovea_tiles.Row(r.pair, r.case, 11.0, r.far_rel_err_common, r.fovea_area_fraction)
        for r in rows
    ]
    assert fovea_tiles.choose(rows) == "0.02"  # 1 bad-3 point behind: out, however cheap


def test_fovea_tiles_ships_the_cheapest_tie_whose_maps_keep_the_trunks():
    from hawkstereo.bench import fovea_tiles

    rows = _tile_rows({"0.02": 2.40, "0.2": 2.40, "0.5": 2.41}, {"0.02": 0.5, "0.2": 0.45, "0.5": 0.4})

    def mapped(case, precision, radius, sequence="a"):
        scores = {"recall": 0.75, "position_error_median_m": 0.07, "surface_median_m": 0.028}
        return {"sequence": sequence, "case": case, "precision": precision, "radius_error_median_m": radius, **scores}

    maps = [mapped("0.02", 0.95, 0.017), mapped("0.2", 0.955, 0.0175), mapped("0.5", 0.93, 0.021)]
    assert fovea_tiles.choose(rows) == "0.5"  # the pairs alone
    assert fovea_tiles.ship(rows, maps, "0.02") == "0.2"  # 0.5 loses 0.02 of precision and 4 mm of radius
    assert fovea_tiles.ship(rows, [], "0.02") == "0.5"
    maps.append(mapped("0.5", 0.97, 0.015, sequence="b"))  # a second pass evens it out: means 0.95, 18 mm
    maps += [mapped("0.02", 0.95, 0.017, sequence="b"), mapped("0.2", 0.955, 0.0175, sequence="b")]
    assert fovea_tiles.ship(rows, maps, "0.02") == "0.5"
    no_trunks = [{**m, "radius_error_median_m": None} for m in maps if m["case"] == "0.5"]
    assert fovea_tiles.ship(rows, [m for m in maps if m["case"] != "0.5"] + no_trunks, "0.02") == "0.2"


def test_fovea_tiles_docs_are_the_committed_run_and_ship_its_choice():
    import json
    from pathlib import Path

    from hawkstereo.bench import fovea_tiles
    from hawkstereo.pipeline import FOVEA_TILE_MIN_FRACTION

    docs = Path(__file__).resolve().parents[1] / "docs"
    payload = json.loads((docs / "bench_fovea_tiles.json").read_text())
    assert fovea_tiles.markdown(payload) in (docs / "fovea_tiles.md").read_text()
    rows = [fovea_tiles.Row(**r) for r in payload["rows"]]
    assert fovea_tiles.choose(rows) == payload["chosen"]
    assert fovea_tiles.ship(rows, payload["maps"], payload["shipped_at_run"]) == payload["ship"]
    assert fovea_tiles.case_name(FOVEA_TILE_MIN_FRACTION) == payload["ship"]
