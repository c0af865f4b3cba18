"""The benchmark summaries behind the headline numbers of README.md and docs/, with exact answers.

Each summary is tested on small hand-written rows; where a benchmark's rows are committed (docs/bench_map.json,
docs/bench_ranging.json) or printed in the docs (the lighting per-pair table), the summary and report are rerun
on them and must give the committed tables. The slow tests rerun the cheap benchmarks on the shared data.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from hawkstereo.bench import lighting, ranging, sr
from hawkstereo.bench import map as bench_map

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
DATA = ROOT.parent / "shared" / "data"


def _doc_lines(name: str) -> set[str]:
    return set((DOCS / name).read_text().splitlines())


def _table_after(text: str, heading: str) -> list[list[str]]:
    """The cells of the first markdown table after ``heading`` (header row first, separator dropped)."""
    lines = text[text.index(heading) :].splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("|"))
    rows = []
    for line in lines[start:]:
        if not line.startswith("|"):
            break
        if not line.startswith("|---"):
            rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows


# ---------------------------------------------------------------- lighting


def _row(pair, condition, bad3, matcher="sgbm", enhance="none", kind="gt"):
    return lighting.Row(pair, condition, kind, matcher, enhance, bad3, 100.0 - bad3, 90.0, 1.0)


LIGHTING_ROWS = [
    _row("A", "none", 10.0),
    _row("B", "none", 20.0),
    _row("A", "gamma2.0", 30.0),
    _row("B", "gamma2.0", 50.0),
    _row("A", "shadows", 12.0),
    _row("AdirondackE", "real", 40.0),
    _row("PianoL", "real", 7.0, kind="agreement"),
    _row("A", "none", 9.0, enhance="hehdr"),
    _row("B", "none", 21.5, enhance="hehdr"),
    _row("A", "gamma2.0", 11.0, enhance="hehdr"),
    _row("AdirondackE", "real", 20.0, enhance="hehdr"),
    _row("A", "none", 30.0, matcher="bm"),
]


def test_lighting_aggregate_means_and_deltas_against_raw():
    s = lighting.summarise(LIGHTING_ROWS)
    assert list(s) == ["sgbm", "bm"] and list(s["sgbm"]) == ["none", "hehdr"]
    raw, h = s["sgbm"]["none"], s["sgbm"]["hehdr"]
    assert raw == {
        "fine_mean": 15.0,
        "fine_delta_vs_raw": 0.0,
        "fine_worst_delta_vs_raw": 0.0,
        "changed_mean": 33.0,
        "per_condition": {"gamma2.0": 40.0, "shadows": 12.0, "real": 40.0},
        "AdirondackE": 40.0,
        "agreement_bad3_mean": 7.0,
        "n_fine": 2,
        "n_changed": 4,
    }
    # AdirondackE (a real change, with GT) counts as a changed pair too
    assert h["fine_mean"] == 15.25 and h["fine_delta_vs_raw"] == 0.25 and h["fine_worst_delta_vs_raw"] == 1.5
    assert h["changed_mean"] == 15.5 and h["per_condition"] == {"gamma2.0": 11.0, "real": 20.0}
    assert h["AdirondackE"] == 20.0
    assert math.isnan(h["agreement_bad3_mean"])  # no agreement row: NaN, shown as n/a
    assert s["bm"]["none"]["fine_delta_vs_raw"] == 0.0  # each matcher against its own raw


def test_lighting_ablations_use_the_same_aggregation():
    abl = [
        lighting.AblationRow(
            r.pair,
            r.condition,
            r.kind,
            "sgbm",
            "hehdr",
            r.bad3,
            r.accuracy,
            r.density,
            r.epe,
            variant="G",
            params={"alpha": 1.0},
        )
        for r in LIGHTING_ROWS
        if r.matcher == "sgbm" and r.enhance == "hehdr"
    ]
    (out,) = lighting.summarise_ablations(abl, LIGHTING_ROWS)
    assert out["variant"] == "G" and out["enhance"] == "hehdr" and out["params"] == {"alpha": 1.0}
    expected = lighting.summarise(LIGHTING_ROWS)["sgbm"]["hehdr"]
    same = {k: v for k, v in out.items() if k in expected}
    assert json.dumps(same, sort_keys=True) == json.dumps(expected, sort_keys=True)  # NaN included


def _summary(**hehdr):
    base = {"changed_mean": 20.0, "AdirondackE": 20.0, "fine_delta_vs_raw": 0.5}
    return {
        "sgbm": {
            "hehdr": {**base, **hehdr},
            "he": {"changed_mean": 25.0, "AdirondackE": 20.5, "fine_delta_vs_raw": -0.5},
            "clahe": {"changed_mean": 21.0, "AdirondackE": 31.0},
        }
    }


def test_lighting_targets_against_the_named_limits():
    timing = {"hehdr": {"ms_per_image": 10.0}}
    t = lighting.targets(_summary(), timing)
    assert t["changed_mean"] == {"hehdr": 20.0, "he": 25.0, "clahe": 21.0, "met": True}
    assert t["AdirondackE"]["met"] and t["fine_delta_vs_raw"] == {"hehdr": 0.5, "he": -0.5, "limit": 0.5, "met": True}
    assert t["time_ms_640x400"] == {"hehdr": 10.0, "limit": 10.0, "met": True}  # the limits are inclusive
    t = lighting.targets(
        _summary(changed_mean=21.0, AdirondackE=20.5, fine_delta_vs_raw=0.51), {"hehdr": {"ms_per_image": 10.01}}
    )
    assert not any(t[k]["met"] for k in ("changed_mean", "AdirondackE", "fine_delta_vs_raw", "time_ms_640x400"))
    strict = lighting.targets(_summary(), timing, lighting.Limits(fine_delta_max=0.0, time_ms_max=5.0))
    assert not strict["fine_delta_vs_raw"]["met"] and strict["time_ms_640x400"]["limit"] == 5.0
    assert lighting.targets({"bm": {}}, timing) == {"available": False}


def test_lighting_markdown_rows():
    rows = LIGHTING_ROWS
    payload = {
        "conditions": ["none", "gamma2.0", "shadows"],
        "enhancers": ["none", "hehdr"],
        "summary": lighting.summarise(rows),
        "ablations_sgbm": [],
        "targets_hehdr_sgbm": lighting.targets(_summary(), {"hehdr": {"ms_per_image": 4.281}}),
        "timing_enhancers_640x400": {"image": "x", "results": {"he": {"ms_per_image": 0.18, "ratio_to_he": 1}}},
        "results": [vars(r) for r in rows],
    }
    summary = lighting.summary_section(payload)
    assert summary[2:5] == [
        "| matcher | enhance | fine | fine vs raw | changed | gamma2.0 | shadows | AdirondackE | no-GT disagreement |",
        "|---|---|---|---|---|---|---|---|---|",
        "| sgbm | none | 15.00 | +0.00 | 33.00 | 40.0 | 12.0 | 40.00 | 7.00 |",
    ]
    assert summary[5] == "| sgbm | hehdr | 15.25 | +0.25 | 15.50 | 11.0 | n/a | 20.00 | n/a |"
    targets = lighting.targets_section(payload)
    assert targets[4] == "| changed-lighting pairs, mean bad-3 | 20.00 | 25.00 | 21.00 | True |"
    assert targets[6] == "| fine pairs, mean bad-3 change vs raw (<= +0.5) | 0.50 | -0.50 | | True |"
    assert targets[7] == "| time per 640x400 image, ms (<= 10) | 4.28 | 0.18 | | True |"
    per_pair = lighting.per_pair_section(payload)
    assert "| A | none | sgbm | 10.0 / 90.0 | 9.0 / 91.0 |" in per_pair
    assert "| A | shadows | sgbm | 12.0 / 88.0 | |" in per_pair  # no hehdr row: an empty cell


def _lighting_doc_payload() -> dict:
    """docs/bench_lighting.md read back: its summary and timing tables, and its per-pair rows as `Row`s."""
    text = (DOCS / "bench_lighting.md").read_text()
    head, *body = _table_after(text, "## Summary: mean bad-3")
    conds = head[5:-2]
    num = lambda c: float("nan") if c == "n/a" else float(c)  # noqa: E731
    summary: dict = {}
    for cells in body:
        m, e, fine, delta, changed, *per, real, agreement = cells
        summary.setdefault(m, {})[e] = {
            "fine_mean": num(fine),
            "fine_delta_vs_raw": num(delta),
            "changed_mean": num(changed),
            "per_condition": dict(zip(conds, map(num, per))),
            "AdirondackE": num(real),
            "agreement_bad3_mean": num(agreement),
        }
    _, *timing = _table_after(text, "## Enhancer time per 640x400 image")
    results = {e: {"ms_per_image": float(ms), "ratio_to_he": float(x)} for e, ms, x in timing}
    head, *body = _table_after(text, "## Per pair: bad-3")
    rows = []
    for pair, cond, m, *cells in body:
        for e, cell in zip(head[3:], cells):
            bad3, acc = map(float, cell.split(" / "))
            kind = "agreement" if pair in ("MotorcycleE", "PianoL") else "gt"
            rows.append(lighting.Row(pair, cond, kind, m, e, bad3, acc, float("nan"), float("nan")))
    return {
        "conditions": ["none", *conds],
        "enhancers": head[3:],
        "summary": summary,
        "rows": rows,
        "timing_enhancers_640x400": {"image": "Adirondack resized to 640x400.", "results": results},
        "targets_hehdr_sgbm": lighting.targets(summary, results),
    }


def test_lighting_docs_tables_are_the_report_of_their_summary():
    doc = _doc_lines("bench_lighting.md")
    payload = _lighting_doc_payload()
    for line in lighting.targets_section(payload) + lighting.summary_section(payload):
        assert line in doc, line


def test_lighting_docs_summary_is_the_summary_of_the_docs_rows():
    """The per-pair table holds bad-3 to 0.1, so a mean of it is within 0.05 of the mean of the exact rows; the
    docs print that mean to 0.01 or 0.1: they agree within 0.1 (0.15 for a difference of two means)."""
    payload = _lighting_doc_payload()
    again = lighting.summarise(payload["rows"])
    for m, by in payload["summary"].items():
        for e, s in by.items():
            got = again[m][e]
            assert got["fine_mean"] == pytest.approx(s["fine_mean"], abs=0.1), (m, e)
            assert got["fine_delta_vs_raw"] == pytest.approx(s["fine_delta_vs_raw"], abs=0.15), (m, e)
            assert got["changed_mean"] == pytest.approx(s["changed_mean"], abs=0.1), (m, e)
            assert got["AdirondackE"] == pytest.approx(s["AdirondackE"], abs=0.1), (m, e)
            assert got["agreement_bad3_mean"] == pytest.approx(s["agreement_bad3_mean"], abs=0.1), (m, e)
            shown = {c: v for c, v in got["per_condition"].items() if c in s["per_condition"]}  # not "real"
            assert shown == pytest.approx(s["per_condition"], abs=0.1), (m, e)
            assert (got["n_fine"], got["n_changed"]) == (5, 36)  # 5 pairs x 7 changes, and AdirondackE


def test_readme_lighting_headline():
    t = _lighting_doc_payload()["targets_hehdr_sgbm"]
    s = _lighting_doc_payload()["summary"]["sgbm"]
    assert all(t[k]["met"] for k in ("changed_mean", "AdirondackE", "fine_delta_vs_raw", "time_ms_640x400"))
    # README: "21.4 % on pairs whose views differ in lighting (histogram equalisation 25.4, CLAHE 29.2, raw 31.8),
    # 20.3 on the real AdirondackE exposure change (raw 36.2) ... (-0.49 points) ... hehdr-paper hurts (+1.5)"
    got = [
        t["changed_mean"]["hehdr"],
        t["changed_mean"]["he"],
        t["changed_mean"]["clahe"],
        s["none"]["changed_mean"],
        t["AdirondackE"]["hehdr"],
        s["none"]["AdirondackE"],
    ]
    assert got == pytest.approx([21.4, 25.4, 29.2, 31.8, 20.3, 36.2], abs=0.051)  # 36.15 is shown as 36.2
    assert t["fine_delta_vs_raw"]["hehdr"] == -0.49 and round(s["hehdr-paper"]["fine_delta_vs_raw"], 1) == 1.5
    readme = (ROOT / "README.md").read_text()
    assert "bad-3 21.4 %" in readme and "(histogram equalisation 25.4, CLAHE 29.2, raw 31.8)" in readme
    assert f"{t['time_ms_640x400']['hehdr']:.1f} ms per 640x400 image" in readme


def test_readme_sr_timings_are_the_sr_tables():
    """README's HESR and FSRCNN seconds per 640x400 image are docs/hesr.md's table, rounded."""
    rows = {}
    for line in (ROOT / "docs" / "hesr.md").read_text().splitlines():
        cells = [c.strip().replace("*", "") for c in line.strip("|").split("|")]
        if len(cells) == 4 and cells[0] in ("FSRCNN_x2", "HESR (`hesr`)"):
            rows[cells[0]] = float(cells[3])
    readme = " ".join((ROOT / "README.md").read_text().split())
    assert f"in {rows['HESR (`hesr`)']:.3f} s per 640x400 image (FSRCNN {rows['FSRCNN_x2']:.3f} s" in readme


# ---------------------------------------------------------------- ranging


def test_ranging_method_stats():
    s = ranging.method_stats([20.0, 22.0, float("nan"), 21.0], 20.0)
    assert s["n"] == 3 and s["failures"] == 1 and s["mean_m"] == 21.0
    assert s["tau"] == pytest.approx(5.0) and s["std_m"] == pytest.approx(1.0)  # ddof 1
    assert s["tau_se"] == pytest.approx(100.0 * 1.0 / math.sqrt(3) / 20.0)
    assert s["values_m"] == [20.0, 22.0, None, 21.0]
    none = ranging.method_stats([float("nan")] * 2, 6.0)
    assert none["n"] == 0 and none["failures"] == 2 and math.isnan(none["tau"]) and math.isnan(none["tau_se"])


def _stats(tau, std):
    return {"tau": tau, "std_m": std, "tau_se": 0.5, "failures": 0}


def _ranging_results():
    far = {
        "Raw": _stats(10.0, 2.0),
        "A": _stats(5.0, 1.0),
        "B": _stats(4.0, 1.01),
        "C": _stats(float("nan"), 0.1),
        ranging.NATIVE_800P: _stats(0.1, 0.1),
    }
    return {
        "methods": ["Raw", "A", "B", "C", ranging.NATIVE_800P],
        "scenes": {"dusk": {"6": {"methods": {n: _stats(1.0, 0.2) for n in far}}, "21": {"methods": far}}},
    }


def test_ranging_goal_against_the_named_goal():
    g = ranging.goal_check(_ranging_results(), 21.0)["dusk"]
    # B has the lowest tau (800P native and NaN taus are not candidates); A meets both goals exactly at the limits
    assert g["best"] == "B" and g["tau"] == 4.0 and g["raw_tau"] == 10.0 and g["raw_std_m"] == 2.0
    assert g["tau_goal_met"] and not g["std_goal_met"] and g["meeting_both"] == ["A"]
    strict = ranging.goal_check(_ranging_results(), 21.0, ranging.Goal(tau_max_pct=4.5, std_ratio_max=0.6))
    assert strict["dusk"]["meeting_both"] == ["B"] and strict["dusk"]["std_goal_met"]
    assert ranging.goal_check(_ranging_results(), 24.0) == {}  # no such distance


def test_ranging_markdown_rows():
    results = _ranging_results()
    results["goal"] = ranging.goal_check(results, 21.0)
    results["scenes"]["dusk"]["21"]["methods"]["A"]["failures"] = 2
    md = ranging.markdown_tables(results).splitlines()
    assert "| L (m) | Raw | A | B | C | 800P native |" in md
    assert "| 21 | 10.0 / 2.00 | 5.0 / 1.00 [2 fail] | 4.0 / 1.01 | n/a | 0.1 / 0.10 |" in md
    assert (
        "| scene | L | lowest tau | tau % (+- s.e.) | STD m | Raw tau % | Raw STD m | tau <= 5 % | STD <= 0.5 Raw "
        "| methods meeting both |"
    ) in md
    assert "| dusk | 21 | B | 4.0 +- 0.5 | 1.01 | 10.0 | 2.00 | yes | no | A |" in md


def test_ranging_summarise_orders_scenes_and_sums_timing(monkeypatch):
    monkeypatch.setattr(ranging, "_weights_provenance", lambda: {})
    cfg = ranging.RangingConfig(distances=(6.0, 21.0), lightings=("noon",), native_800p=False)
    runs = [
        ranging.CaseRun(
            c,
            c.distance_m,
            {"exposure_ms": 1.0},
            {"Raw": [c.distance_m + 1.0, c.distance_m - 1.0]},
            2.0,
            1,
            2,
            3.0,
            {"Raw": 1.5},
        )
        for c in ranging.ranging_cases(cfg)
    ]
    res = ranging.summarise(cfg, ["Raw"], {}, runs, total_s=9.0)
    assert list(res["scenes"]["noon"]) == ["6", "21"] and res["scenes"]["noon"]["21"]["gt_target_m"] == 21.0
    assert res["scenes"]["noon"]["21"]["methods"]["Raw"]["tau"] == 0.0
    assert res["timing_s"] == {
        "render": 4.0,
        "renders": 2,
        "cached_views": 4,
        "match": 6.0,
        "total": 9.0,
        "per_method": {"Raw": 3.0},
    }
    assert res["goal"] == {}  # Raw alone: no candidate


RANGING_JSON = DOCS / "bench_ranging.json"  # the committed rows of the run docs/ranging.md reports


def _committed_ranging() -> dict:
    if not RANGING_JSON.is_file():
        pytest.skip(f"{RANGING_JSON.name} is not committed (copy out/bench_ranging/ranging.json of the docs' run)")
    return json.loads(RANGING_JSON.read_text())


def _rerun_ranging_summary(results: dict) -> dict:
    again = {**results, "scenes": {}}
    for lighting_name, scene in results["scenes"].items():
        for L, entry in scene.items():
            methods = {
                n: ranging.method_stats([np.nan if v is None else v for v in s["values_m"]], float(L))
                for n, s in entry["methods"].items()
            }
            again["scenes"].setdefault(lighting_name, {})[L] = {**entry, "methods": methods}
    again["goal"] = ranging.goal_check(again, max(results["config"]["distances"]))
    return again


def test_ranging_docs_tables_are_the_summary_of_the_committed_repeats():
    """Every repeat's perceived depth is committed (to 0.1 mm); tau, STD and the goal are recomputed from them."""
    again = _rerun_ranging_summary(_committed_ranging())
    doc = _doc_lines("ranging.md")
    table_lines = [line for line in ranging.markdown_tables(again).splitlines() if line.startswith("|")]
    assert len(table_lines) == 3 * (2 + 6) + 2 + 3
    for line in table_lines:
        assert line in doc, line
    mixed, noon, dusk = (again["scenes"][s]["21"]["methods"] for s in ("mixed", "noon", "dusk"))
    # README: "at 21 m HEHDR+HESR reaches tau 2.6 % and STD 0.23 m in sun-and-shadow (raw 10.0 % / 0.67 m),
    # 1.5 % / 0.45 m at noon and 2.6 % / 0.32 m at dusk (raw 10.4 % / 0.58 m)"; "best" and hawk 0.13-0.43x
    got = [
        (m[n]["tau"], m[n]["std_m"])
        for m, n in ((mixed, "HEHDR+HESR"), (mixed, "Raw"), (noon, "HEHDR+HESR"), (dusk, "HEHDR+HESR"), (dusk, "Raw"))
    ]
    assert [(round(t, 1), round(s, 2)) for t, s in got] == [
        (2.6, 0.23),
        (10.0, 0.67),
        (1.5, 0.45),
        (2.6, 0.32),
        (10.4, 0.58),
    ]
    ratios = {name: [m[name]["std_m"] / m["Raw"]["std_m"] for m in (dusk, noon, mixed)] for name in ("best", "hawk")}
    assert [round(min(v), 2) for v in ratios.values()] == [0.13, 0.13]
    assert [round(max(v), 2) for v in ratios.values()] == [0.43, 0.43]


# ---------------------------------------------------------------- SR


def _old_psnr(pred, ref, border=sr.BORDER):
    a = pred[border:-border, border:-border].astype(np.float64)
    b = ref[border:-border, border:-border].astype(np.float64)
    mse = float(np.mean((a - b) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(255.0**2 / mse)


def test_psnr_is_skimage_and_agrees_with_the_old_formula():
    rng = np.random.default_rng(0)
    ref = rng.integers(0, 256, (40, 60), dtype=np.uint8)
    for sigma in (1.0, 5.0, 40.0):
        pred = np.clip(ref + rng.normal(0, sigma, ref.shape), 0, 255).astype(np.uint8)
        for border in (1, 2, 5):
            assert sr.psnr(pred, ref, border) == pytest.approx(_old_psnr(pred, ref, border), rel=1e-12, abs=0)
    pred = np.clip(ref.astype(int) + 3, 0, 255).astype(np.uint8)
    whole = 10.0 * np.log10(255.0**2 / np.mean((pred.astype(float) - ref) ** 2))
    assert sr.psnr(pred, ref, 0) == pytest.approx(whole, rel=1e-12)  # border 0: the whole image
    with pytest.warns(RuntimeWarning):  # the old slice [0:-0] was empty: the NaN the issue reports
        assert math.isnan(_old_psnr(pred, ref, 0))
    assert np.isfinite(sr.ssim(pred, ref, 0)) and sr.psnr(ref, ref) == math.inf


def _sr_rows():
    rows = []
    for m, base in (("HESR", 30.0), ("FSRCNN_x2", 29.0)):
        rows += [
            sr.SRRow(m, sr.SET5_CUBIC, "butterfly", base, 0.9),
            sr.SRRow(m, sr.SET5_CUBIC, "bird", base + 1.0, 0.95),
            sr.SRRow(m, sr.SET5_CUBIC, "baby", base + 3.0, 0.951),
            sr.SRRow(m, sr.MOTORCYCLE, "Motorcycle", base, 0.8),
        ]
    return rows


def test_sr_summary_means_target_and_table():
    methods = sr.summarise(_sr_rows(), {"HESR": 0.19876, "FSRCNN_x2": 0.3})
    s5 = methods["HESR"]["sets"][sr.SET5_CUBIC]
    assert (
        s5["mean_psnr"] == 31.333 and s5["mean_ssim"] == 0.9337 and s5["images"]["bird"] == {"psnr": 31.0, "ssim": 0.95}
    )
    assert methods["HESR"]["time_640x400_s"] == 0.1988
    t = sr.target_check(methods)
    assert t["met"] and t["psnr"][sr.MOTORCYCLE] == {"HESR": 30.0, "FSRCNN_x2": 29.0, "met": True}
    assert not sr.target_check(methods, sr.Target(method="FSRCNN_x2", rival="HESR"))["met"]
    assert sr.target_check(methods, sr.Target(rival="ESPCN_x2")) == {"available": False}
    md = sr.markdown_table({"methods": methods, "notes": {"protocol": "p"}, "target": t}).splitlines()
    assert md[0] == (
        "| method | Set5 (cv2 bicubic LR) PSNR | Set5 (cv2 bicubic LR) SSIM | Motorcycle Q->H PSNR | "
        "Motorcycle Q->H SSIM | butterfly PSNR | bird PSNR | time 640x400 (s) |"
    )
    assert md[1] == "|---|---|---|---|---|---|---|---|"
    assert md[2] == "| HESR | 31.33 | 0.9337 | 30.00 | 0.8000 | 30.00 | 31.00 | 0.199 |"
    assert md[-1].startswith("Target (HESR beats FSRCNN_x2 on mean PSNR in every set and on time): met")


# ---------------------------------------------------------------- map


def _tree(i, true_m, measured=None):
    err = None if measured is None else measured - true_m
    return {
        "id": i,
        "true_distance_m": true_m,
        "measured_distance_m": measured,
        "error_m": err,
        "error_pct": None if err is None else 100.0 * abs(err) / true_m,
    }


def test_map_trunk_distance_table():
    tables = {
        "seq, Raw": {"trees": [_tree(2, 5.0, 5.5), _tree(1, 2.0, 1.9), _tree(3, 9.0, 9.0)]},
        "seq, SR": {"trees": [_tree(2, 5.0), _tree(1, 2.0, 2.05), _tree(3, 9.0)]},
    }
    lines = bench_map.trunk_distance_table(tables).splitlines()
    assert lines[:4] == [
        "| tree | true distance (m) | Raw (m, %) | SR (m, %) |",
        "|---|---|---|---|",
        "| 1 | 2.00 | 1.90 (-0.10, 5.0 %) | 2.05 (+0.05, 2.5 %) |",
        "| 2 | 5.00 | 5.50 (+0.50, 10.0 %) | missed |",
    ]
    assert lines[5:] == [
        "- Raw: 2 of 2 trunks within 8 m measured, median |error| 7.5 %, max 10.0 %",
        "- SR: 1 of 2 trunks within 8 m measured, median |error| 2.5 %, max 2.5 %",
    ]
    assert "| 3 |" in bench_map.trunk_distance_table(tables, within_m=10.0)


def test_bench_map_resumes_only_what_the_same_code_made(tmp_path):
    """A stopped `bench map --resume` keeps the rows of its checkpoint when the package's sources are the same
    (nothing is run again here: every row is there) and refuses, in one line, rows that other code made."""
    from hawkstereo.errors import HawkStereoError

    case = bench_map.SequenceCase("orderly", "noon", 1.0)
    checkpoint = {
        "source_hash": bench_map.source_hash(),
        "methods": [{"sequence": case.name, "method": "Raw", "poses": "gt", "points": 7}],
        "poses": [],
        "real": [{"sequence": "EuRoC", "poses": "gt", "points": 5}],
        "scale": [{"frames": 10}],
        "tables_6_7": {},
    }
    (tmp_path / "map.json").write_text(json.dumps(checkpoint))
    got = bench_map.run_bench(tmp_path, tmp_path / "no-cache", tmp_path / "no-data", cases=(case,), resume=True)
    assert got["methods"] == checkpoint["methods"] and got["real"] == checkpoint["real"]
    assert json.loads((tmp_path / "map.json").read_text())["methods"] == checkpoint["methods"]
    (tmp_path / "map.json").write_text(json.dumps({**checkpoint, "source_hash": "0123"}))
    with pytest.raises(HawkStereoError, match="made by other code"):
        bench_map.run_bench(tmp_path, tmp_path, tmp_path, cases=(case,), resume=True)


def test_map_docs_tables_are_the_report_of_the_committed_rows():
    payload = json.loads((DOCS / "bench_map.json").read_text())
    doc = _doc_lines("map.md")
    md = bench_map.report_markdown(payload)
    wanted = [
        line
        for line in md.split("## Trunk distances from the start point, ")[0].splitlines()
        if line.startswith(("|", "- "))
    ]
    assert len(wanted) > 100
    for line in wanted:  # every table but the per-method trunk lists (in map.json only) is in docs/map.md
        assert line in doc, line
    means = {m["method"]: m for m in bench_map.method_means(payload["methods"])}
    # docs/map.md: "on the common range a mean median of 2.7 cm against Raw's 3.2 cm (p90 0.104 against 0.114 m);
    # full-frame HEHDR+HESR and SR+HE 2.9 cm, the HEHDR+HESR fovea 3.1 cm"
    cm = {k: round(100 * m["common_median_m"], 1) for k, m in means.items()}
    assert (cm["hawk preset (default)"], cm["Raw"], cm["HEHDR+HESR"], cm["SR+HE"], cm["HEHDR+HESR fovea"]) == (
        2.7,
        3.2,
        2.9,
        2.9,
        3.1,
    )
    assert round(means["hawk preset (default)"]["common_p90_m"], 3) == 0.104
    assert round(means["Raw"]["common_p90_m"], 3) == 0.114
    text = " ".join((DOCS / "map.md").read_text().split())
    assert "a mean median of 2.7 cm against Raw's 3.2 cm (p90 0.104 against 0.114 m)" in text
    assert payload["source_hash"] and all(r["sequence"].endswith("_spp32") for r in payload["methods"])
    # the README's sentence: the default's mean, and the cameras' own poses against the truth's map
    readme = " ".join((ROOT / "README.md").read_text().split())
    truth = {r["sequence"]: r["surface_median_m"] for r in payload["poses"] if r["poses"] == "gt"}
    own = [r for r in payload["poses"] if r["poses"] in ("vo", "vio")]
    ratios = [r["surface_median_m"] / truth[r["sequence"]] for r in own]
    ate_mm = [1000 * r["ate_m"] for r in own]
    assert f"a mean median {cm['hawk preset (default)']} cm from the true surface" in readme
    assert f"(Raw {cm['Raw']} cm); with the cameras' own poses" in readme
    assert f"ATE {min(ate_mm):.0f}-{max(ate_mm):.0f} mm) the maps are {min(ratios):.2f}-{max(ratios):.2f}x" in readme


# ---------------------------------------------------------------- benchmark reruns on the shared data


def _need(*paths):
    missing = [p for p in paths if not (DATA / p).exists()]
    if missing:
        pytest.skip(f"shared data absent ({DATA}): {', '.join(missing)}")


def _model_card_scores() -> dict:
    text = (ROOT / "src" / "hawkstereo" / "sr" / "weights" / "MODEL_CARD.md").read_text()
    _, *body = _table_after(text, "| method | Set5 x2 PSNR / SSIM (mean)")
    names = {"lanczos": "lanczos", "SR (pixel loss)": "SR (pixel loss)"}
    return {names.get(r[0], r[0]): r[1:5] for r in body}


@pytest.mark.slow
def test_sr_benchmark_rerun_gives_the_model_card_scores(tmp_path):
    _need("sr_eval_set5", "middeval3_trainingQ/Motorcycle", "middeval3_H/Motorcycle", "sr_models/opencv_dnn_superres")
    res = sr.run_benchmark(DATA, tmp_path, reps=1, plot=False)
    for m, (set5, butterfly, bird, moto) in _model_card_scores().items():
        rec = res["methods"][m]["sets"]
        s5, mc = rec[sr.SET5_CUBIC], rec[sr.MOTORCYCLE]
        assert f"{s5['mean_psnr']:.2f} / {s5['mean_ssim']:.4f}" == set5, m
        assert f"{s5['images']['butterfly']['psnr']:.2f}" == butterfly and f"{s5['images']['bird']['psnr']:.2f}" == bird
        assert f"{mc['mean_psnr']:.2f} / {mc['mean_ssim']:.4f}" == moto, m
    assert res["target"]["psnr"][sr.SET5_CUBIC]["met"] and res["target"]["psnr"][sr.MOTORCYCLE]["met"]


@pytest.mark.slow
def test_lighting_benchmark_rerun_gives_the_docs_columns(tmp_path):
    """SGBM on every GT pair in its own lighting and over-exposed, AdirondackE and the no-GT pairs: the same
    cells as the full run in docs/bench_lighting.md (the other conditions are the same code path)."""
    _need("middlebury_2b-t", "middeval3_trainingQ/MotorcycleE", "middeval3_trainingQ/PianoL")
    payload = lighting.run_benchmark(
        DATA, tmp_path, matchers=["sgbm"], conditions=["none", "exposure2.5"], ablations=False
    )
    doc = _lighting_doc_payload()["summary"]["sgbm"]
    for e, s in payload["summary"]["sgbm"].items():
        d = doc[e]
        assert [round(s[k], 2) for k in ("fine_mean", "fine_delta_vs_raw", "AdirondackE", "agreement_bad3_mean")] == [
            d[k] for k in ("fine_mean", "fine_delta_vs_raw", "AdirondackE", "agreement_bad3_mean")
        ], e
        assert round(s["per_condition"]["exposure2.5"], 1) == d["per_condition"]["exposure2.5"], e
    text = (tmp_path / "lighting.md").read_text()
    assert re.search(r"\| sgbm \| hehdr \| 18\.33 \| -0\.49 \| \d+\.\d\d \| 28\.3 \| 20\.32 \| 19\.94 \|", text)


def test_map_ground_docs_are_the_report_of_the_committed_rows():
    from hawkstereo.bench.map_ground import ground_markdown

    payload = json.loads((DOCS / "map_ground.json").read_text())
    doc = _doc_lines("map_ground.md")
    table = [line for line in ground_markdown(payload, "").splitlines() if line.startswith("|")]
    assert len(table) == 2 + 4 and all(line in doc for line in table)
    rows = {(r["sequence"].split("_")[2], r["estimator"].split()[0]): r for r in payload["rows"]}
    text = " ".join((DOCS / "map.md").read_text().split())
    old, new = [rows[("noon", "5th")], rows[("dusk", "5th")]], [rows[("noon", "ground")], rows[("dusk", "ground")]]
    cm = lambda rs, key: " and ".join(f"{abs(100 * r[key]):.1f}" for r in rs)  # noqa: E731
    share = lambda rs, key: " and ".join(f"{100 * r[key]:.0f} %" for r in rs)  # noqa: E731
    # docs/map.md: "it was 16.7 cm (noon) and 18.0 cm (dusk) low against 0.7 and 1.0 cm now"
    noon, dusk = (f"{abs(100 * r['ground_error_median_m']):.1f}" for r in old)
    assert f"it was {noon} cm (noon) and {dusk} cm (dusk) low against {cm(new, 'ground_error_median_m')} cm" in text
    assert f"put {share(old, 'ground_points_in_obstacle_band')} of the map's ground points" in text
    assert all(r["ground_points_in_obstacle_band"] == 0 for r in new)  # "against none now"
    assert f"free {share(old, 'free_called_free')} -> {share(new, 'free_called_free')}" in text
    key = "occupied_called_occupied"
    assert f"occupied called occupied of {share(old, key)} -> {share(new, key)}" in text
    matched = lambda rs: " and ".join(str(r["trunks_matched"]) for r in rs)  # noqa: E731
    assert f"trunks matched {matched(old)} -> {matched(new)} of 15" in text
    p90 = lambda rs: [round(100 * r["ground_error_p90_abs_m"]) for r in rs]  # noqa: E731
    assert p90(new) == [28, 36] and p90(old) == [13, 22]  # "28 and 36 cm against 13 and 22 cm"


def test_map_trunks_docs_are_the_report_of_the_committed_rows():
    from hawkstereo.bench.trunks import trunks_markdown

    payload = json.loads((DOCS / "map_trunks.json").read_text())
    doc = _doc_lines("map_trunks.md")
    table = [line for line in trunks_markdown(payload, "").splitlines() if line.startswith("|")]
    assert len(table) == 2 + len(payload["rows"]) and all(line in doc for line in table)
    rows = {(r["sequence"].split("_f")[0], r["depth"].split()[0]): r for r in payload["rows"]}
    text = " ".join((DOCS / "map.md").read_text().split())
    passes = ("orderly_noon_h1", "orderly_mixed_h1")
    true, stereo = [rows[p, "true"] for p in passes], [rows[p, "stereo"] for p in passes]
    cm = lambda rs, key: " and ".join(f"{100 * r[key]:.1f}" for r in rs)  # noqa: E731
    of = lambda r: f"{r['matched']} of {r['visible']}"  # noqa: E731
    assert f"matches {of(true[0])} trunks (noon) and {of(true[1])} (sun and shadow) at a median" in text
    assert f"{cm(true, 'position_error_median_m')} cm, radius {cm(true, 'radius_error_median_m')} cm" in text
    assert f"stereo map {of(stereo[0])} and {of(stereo[1])} (recall " in text
    assert " and ".join(f"{r['recall']:.2f}" for r in stereo) in text
    assert " and ".join(f"{r['precision']:.2f}" for r in stereo) in text
    assert f"at {cm(stereo, 'position_error_median_m')} cm, radius {cm(stereo, 'radius_error_median_m')} cm" in text
    assert f"median {cm(stereo, 'trunk_error_median_m')} cm (p90 {cm(stereo, 'trunk_error_p90_m')} cm)" in text
    assert f"against {cm(stereo, 'other_error_median_m')} cm (p90 {cm(stereo, 'other_error_p90_m')} cm)" in text
    rows_passes = [r for r in payload["rows"] if r["sequence"].startswith("row_") and r["depth"].startswith("stereo")]
    low = " and ".join(f"{100 * r['trunk_error_median_m']:.0f}" for r in rows_passes)
    assert f"(trunk pixels {low} cm off)" in text
    readme = " ".join((DOCS.parent / "README.md").read_text().split())
    assert f"finds {stereo[0]['matched']} and {stereo[1]['matched']} of {stereo[0]['visible']} (precision" in readme
    assert f"median {cm(stereo, 'position_error_median_m')} cm from the true centre" in readme
    assert f"finds {of(true[0])} at {100 * true[0]['position_error_median_m']:.1f} cm" in readme
    assert all(r["recall"] >= 0.6 and r["precision"] >= 0.9 for r in stereo)  # "recall and precision are met"
    assert all(r["position_error_median_m"] > 0.05 for r in stereo)  # "position (5 cm) ... not"


def test_map_dask_docs_are_the_report_of_the_committed_rows():
    from hawkstereo.bench.map_dask import dask_markdown

    payload = json.loads((DOCS / "map_dask.json").read_text())
    doc = _doc_lines("map_dask.md")
    table = [line for line in dask_markdown(payload, "").splitlines() if line.startswith("|")]
    assert len(table) == 2 + len(payload["rows"]) and all(line in doc for line in table)
    depth_only = [r for r in payload["rows"] if r["tile_frames"] is None]
    tiled = [r for r in payload["rows"] if r["tile_frames"] is not None]
    assert len(depth_only) == len(tiled) == 3
    assert all(r["same_map_as_in_process"] for r in depth_only)  # "the same map in each"
    fps = {r["setting"]: round(r["frames_per_s"], 2) for r in payload["rows"]}
    text = " ".join((DOCS / "batch.md").read_text().split())
    one, two = fps["dask, 1 worker"], fps["dask, 2 workers"]
    assert f"{fps['local (in-process)']:.2f} frames/s in-process, {one:.2f} on one worker and {two:.2f} on two" in text
    fuse = [r["fuse_ms_per_frame"] for r in depth_only]
    assert all(300 < f < 500 for f in fuse)  # "the client's fusion takes about 0.4 s a frame here"
    # the tiles: "1.13 frames/s in-process, 0.88 on one worker and 1.00 on two"; the client's CPU a frame
    here, one, two = (fps[f"{s}, tiles of 15"] for s in ("local (in-process)", "dask, 1 worker", "dask, 2 workers"))
    assert f"{here:.2f} frames/s in-process, {one:.2f} on one worker and {two:.2f}" in text
    cpu = lambda rows: " and ".join(  # noqa: E731
        f"{r['client_cpu_s_per_frame']:.2f}" for r in rows if "worker" in r["setting"]
    )
    assert f"{cpu(depth_only)} s" in text and f"{cpu(tiled)} s" in text
    points = tiled[0]["points_x_in_process"]
    carved = tiled[0]["voxels_carved"] / depth_only[0]["voxels_carved"]
    assert f"{100 * (points - 1):.1f} % more points" in text
    assert f"{100 * (1 - carved):.0f} % fewer carved voxels" in text


def test_bench_map_replaces_the_map_folder_a_stopped_run_left(tmp_path, monkeypatch):
    """A stopped `bench map` leaves its shown maps' folders (their rosbag2 folder among them); the rerun
    replaces each folder whole instead of stopping on rosbags' "exists already, not overwriting"."""
    from test_map import plane_sequence

    plane_sequence(tmp_path / "seq")
    monkeypatch.setattr(bench_map, "ensure_sequence", lambda case, cache: tmp_path / "seq")
    monkeypatch.setattr(bench_map, "POSES", ("gt",))  # the truth-pose rows only: the plane has no IMU
    case = bench_map.SequenceCase("orderly", "noon", 1.0)
    raw = bench_map.METHODS[:1]
    folder = tmp_path / "out" / "maps" / f"{case.name}_Raw"
    for _ in range(2):
        payload = {"methods": [], "poses": [], "tables_6_7": {}}
        bench_map._synthetic_runs(payload, case, tmp_path, raw, [case, case], tmp_path / "out", log=lambda m: None)
        assert (folder / "map_ros2").is_dir() and json.loads((folder / "manifest.json").read_text())["complete"]
    assert payload["methods"][0]["method"] == "Raw" and payload["methods"][0]["points"] > 500


def test_verify_docs_are_the_report_of_the_committed_rows():
    """docs/verify.md's tables are `bench verify`'s report of docs/bench_verify.json, and its rows back the
    ranges that docs/reliability.md and checks.py quote."""
    from hawkstereo import checks
    from hawkstereo.bench import verify

    payload = json.loads((DOCS / "bench_verify.json").read_text())
    md = verify.verify_markdown(payload, "hawkstereo bench verify --learned --data ../shared/data")
    assert (DOCS / "verify.md").read_text().startswith(md)
    got = {e["check"]: e for e in verify.summarise(payload["rows"])}
    assert got["swap fraction, copy 160 px wide"]["real"] == "0.000-0.049"
    assert got["swap fraction, copy 160 px wide"]["real, views swapped"] == "0.965-1.000"
    # the mismatch rule (checks.MISMATCH_MIN_FRACTION) flags no real pair as given and most wrongly paired files
    fast = [r for r in payload["rows"] if r["preset"] == "fast"]
    swap = {kind: [r["swap_160"] for r in fast if r["kind"] == kind] for kind in verify.KINDS}
    assert max(swap["real"] + swap["real, right view x0.4"]) < checks.MISMATCH_MIN_FRACTION / 4
    assert (
        sum(s > checks.MISMATCH_MIN_FRACTION for s in swap["mismatched files"])
        == 21
        == len(swap["mismatched files"]) - 3
    )
    assert got["agreement, half resolution, fast"]["real"] == "0.662-0.968"
    assert got["agreement, half resolution, best"]["real"] == "0.481-0.934"
    reliability = (DOCS / "reliability.md").read_text()
    assert "0.965-1.00 on the same pairs swapped" in reliability and "HITNet 0.48-0.93, SGBM 0.66-0.97" in reliability
