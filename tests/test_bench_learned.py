"""`hawkstereo bench presets --learned` (issue 19, items 2 and 3): its summaries on hand-written rows with exact
answers, and the committed docs/presets_learned.md: the report of docs/bench_presets_learned.json, its summaries
re-derived from the committed rows, and the numbers its hand-written Reading quotes."""

import json
import re
from pathlib import Path

import numpy as np
import pytest

from hawkstereo.bench import presets_learned as pl

ROOT = Path(__file__).resolve().parents[1]
JSON = ROOT / "docs" / "bench_presets_learned.json"
DOC = ROOT / "docs" / "presets_learned.md"


def _plan(pair, cand, bad3, tiles, kind="real", scale=1.0, note=""):
    return pl.PlanRow(pair, kind, 640, 400, 60.0, cand, scale, tiles, bad3, None if bad3 is None else 99.0, note)


PLAN = [
    _plan("A", "x1", 4.0, 6),
    _plan("B", "x1", 6.0, 4),
    _plan("A", "x1/2", 7.0, 2, scale=0.5),
    _plan("B", "x1/2", 9.0, 1, scale=0.5),
    _plan("A", "best (automatic)", 3.5, 6),
    _plan("B", "best (automatic)", 5.5, 4),
    _plan("W", "x1", None, 0, kind="wide", note="the disparity range 280 px ... leave no room"),
    _plan("W", "x1/2", 14.0, 30, kind="wide", scale=0.5),
]
GATES = [
    pl.GateRow("A", pl.gate_name(0.1), 4, 6, 5.0, 99.0),
    pl.GateRow("B", pl.gate_name(0.1), 2, 4, 8.0, 97.0),
    pl.GateRow("A", pl.gate_name(0.2, False), 1, 6, 7.5, 90.0),
    pl.GateRow("B", pl.gate_name(0.2, False), 1, 4, 6.5, 92.0),
]


def test_plan_summary_counts_refusals_and_means_the_served_pairs():
    s = {(r["kind"], r["candidate"]): r for r in pl.plan_summary(PLAN)}
    assert s[("real", "x1")] == {"kind": "real", "candidate": "x1", "pairs": 2, "refused": 0, "bad3": 5.0, "tiles": 10}
    assert s[("real", "x1/2")]["bad3"] == 8.0 and s[("real", "x1/2")]["tiles"] == 3
    assert s[("wide", "x1")] == {"kind": "wide", "candidate": "x1", "pairs": 1, "refused": 1, "bad3": None, "tiles": 0}
    assert s[("wide", "x1/2")]["bad3"] == 14.0 and ("wide", "best (automatic)") not in s


def test_gate_summary_and_the_targets():
    g = {r["candidate"]: r for r in pl.gate_summary(GATES)}
    assert g[pl.gate_name(0.1)] == {
        "candidate": pl.gate_name(0.1),
        "bad3": 6.5,
        "density": 98.0,
        "tiles_run": 6,
        "tiles": 10,
    }
    assert pl.gate_name(0.1) == "gate 0.1 + x1/2 fill" and pl.gate_name(0.2, False) == "gate 0.2, sgbm-3way fill"
    frames = [
        pl.TimeRow("best", 1400.0, 29.5, 0.0),
        pl.TimeRow("best, threads = cores", 900.0, 19.0, 0.0),
        pl.TimeRow("best, gate 0.1", 700.0, 14.0, 30.0),
        pl.TimeRow("best, gate 0.3", 700.0, 14.0, 30.0),
    ]
    t = {r["variant"]: r for r in pl.targets(frames, GATES, PLAN)}
    assert t["best"]["bad3_delta"] == 0.0 and t["best"]["meets_target"] is False  # 29.5x > 20x
    assert t["best, threads = cores"]["meets_target"] is True  # the same disparity at 19x
    gate = t["best, gate 0.1"]
    assert gate["bad3_delta"] == 1.5 and gate["meets_target"] is False  # 6.5 (gate 0.1 + x1/2 fill) - 5.0 (x1)
    assert t["best, gate 0.3"]["bad3_delta"] is None and t["best, gate 0.3"]["meets_target"] is False  # unmeasured
    changed = pl.targets([pl.TimeRow("best, other", 900.0, 19.0, 0.5)], GATES, PLAN)[0]
    assert changed["bad3_delta"] is None and changed["meets_target"] is False  # a changed disparity is not assumed


def test_int8_summary():
    rows = [pl.Int8Row("A", 4.0, 4.5, 0.3), pl.Int8Row("B", 6.0, 5.9, 0.2)]
    tiles = [pl.TileRow("shipped", 200.0, 1.0, 0.0), pl.TileRow("int8 dynamic", 260.0, 1.3, 40.0)]
    s = pl.int8_summary(rows, tiles)
    assert s["bad3_float"] == 5.0 and s["bad3_int8"] == 5.2 and s["bad3_delta"] == pytest.approx(0.2)
    assert s["x_shipped_per_tile"] == 1.3


def test_wide_pairs_scale_the_ground_truth_with_the_images(motorcycle):
    from hawkstereo.datasets import GTPair

    pair = GTPair("Motorcycle-skimage", motorcycle.left, motorcycle.right, motorcycle.gt, motorcycle.calib)
    wide = dict((p.name, (p, c)) for p, c in pl.wide_pairs([pair]))
    p2, c2 = wide["Motorcycle-skimage x2"]
    h, w = motorcycle.left.shape
    assert p2.left.shape == (2 * h, 2 * w) and c2.max_disparity == 2 * 70.0
    assert np.nanmax(p2.gt) == pytest.approx(2 * np.nanmax(motorcycle.gt))
    p4, c4 = wide["Motorcycle-skimage x4 rows 500-1499"]
    assert p4.left.shape == (1000, 4 * w) and c4.max_disparity == 280.0  # full-size Middlebury 2014 geometry


def _committed() -> dict:
    if not JSON.is_file():
        pytest.skip("docs/bench_presets_learned.json not committed")
    return json.loads(JSON.read_text())


def test_the_doc_is_the_report_of_the_committed_run():
    p = _committed()
    doc = DOC.read_text()
    assert doc.startswith(pl.markdown(p))
    rows = pl.rows_of(p)
    assert pl.plan_summary(rows["plan"]) == p["plan_summary"]
    assert pl.gate_summary(rows["gates"]) == p["gate_summary"]
    assert pl.int8_summary(rows["int8"], rows["tiles"]) == p["int8_summary"]
    assert pl.targets(rows["time"], rows["gates"], rows["plan"]) == p["targets"]


def test_the_reading_quotes_the_committed_run():
    """Every number of the hand-written Reading, re-derived from the committed JSON."""
    p = _committed()
    reading = " ".join(DOC.read_text().split("## Reading", 1)[1].split())
    s = {(r["kind"], r["candidate"]): r for r in p["plan_summary"]}
    rows = {(r["pair"], r["candidate"]): r for r in p["plan_rows"]}
    tiles = {r["variant"]: r for r in p["tile_rows"]}
    frames = {r["variant"]: r for r in p["time_rows"]}
    gates = {r["candidate"]: r for r in p["gate_summary"]}
    q = p["int8_summary"]
    m4 = "Motorcycle-skimage x4 rows 500-1499"
    before = frames["best as before (threads = cores, spinning)"]["x_sgbm3way"]
    i8 = {r["pair"]: r for r in p["int8_rows"]}
    from hawkstereo.stereo.learned import MIN_STEP, TILE_OVERLAP, TILE_PAD

    m2 = "Motorcycle-skimage x2"
    expected = [
        f"real pairs: x1 {s[('real', 'x1')]['bad3']:.2f}, x1/2 {s[('real', 'x1/2')]['bad3']:.2f}, "
        f"x1/4 {s[('real', 'x1/4')]['bad3']:.2f}, squeezed {s[('real', 'squeezed (hitnet)')]['bad3']:.2f}",
        f"{m2}: x1 {rows[(m2, 'x1')]['bad3']:.2f} ({rows[(m2, 'x1')]['tiles']} tiles), "
        f"x1/2 {rows[(m2, 'x1/2')]['bad3']:.2f} ({rows[(m2, 'x1/2')]['tiles']} tiles)",
        f"x1/2 {rows[(m4, 'x1/2')]['bad3']:.2f} ({rows[(m4, 'x1/2')]['tiles']} tiles), "
        f"x1/4 {rows[(m4, 'x1/4')]['bad3']:.2f} ({rows[(m4, 'x1/4')]['tiles']} tiles), "
        f"squeezed {rows[(m4, 'squeezed (hitnet)')]['bad3']:.2f}",
        f"spinning {tiles['threads = cores, spinning (before)']['x_shipped']:.2f}x",
        f"two threads against one {tiles['threads = cores']['x_shipped']:.2f}x against "
        f"{tiles['1 thread']['x_shipped']:.2f}x",
        f"off: {tiles['no memory arena']['x_shipped']:.2f}x",
        f"basic: {tiles['graph level basic']['x_shipped']:.2f}x",
        f"INT8 {q['x_shipped_per_tile']:.2f}x per tile, mean bad-3 {q['bad3_int8']:.2f} against {q['bad3_float']:.2f}",
        f"`best` {frames['best']['x_sgbm3way']:.1f}x native SGBM 3-way",
        f"as before (threads = cores, spinning) {before:.1f}x",
        f"x1's {s[('real', 'x1')]['bad3']:.2f}",
        f"Teddy {i8['Teddy-2003']['bad3_int8']:.2f} against {i8['Teddy-2003']['bad3_float']:.2f}",
        f"Motorcycle {i8['Motorcycle-skimage']['bad3_int8']:.2f} against {i8['Motorcycle-skimage']['bad3_float']:.2f}",
        f"{MIN_STEP} px rule",
        f"x1 while the range is at most {320 - MIN_STEP - TILE_OVERLAP - TILE_PAD} px",
        f"costs {s[('real', 'x1/2')]['bad3'] - s[('real', 'x1')]['bad3']:.2f} bad-3 points on the real pairs and "
        f"{rows[(m2, 'x1/2')]['bad3'] - rows[(m2, 'x1')]['bad3']:.2f} on the x2 pair",
    ]
    for t, fill in pl.GATES:
        g = gates[pl.gate_name(t, fill)]
        expected.append(f"{pl.gate_name(t, fill)}: bad-3 {g['bad3']:.2f}, {g['tiles_run']}/{g['tiles']}")
    targets = {r["variant"]: r for r in p["targets"]}
    for t in (0.15, 0.2):
        r = targets[f"best, gate {t:g}"]
        assert r["meets_target"], r
        expected.append(f"gate={t:g}` {r['x_sgbm3way']:.1f}x at +{r['bad3_delta']:.2f}")
    for line in expected:
        assert line in reading, line
    assert not re.search(r"\bTODO\b", reading)


def test_the_reference_is_the_preset_benchmarks():
    from hawkstereo.bench.presets import BASE

    assert pl.BASE == BASE


def _gate_rows(bad3_by_gate: dict, runs_by_gate: dict, x1: dict):
    plan = [pl.PlanRow(p, "real", 640, 400, 60.0, "x1", 1.0, 6, b, 100.0) for p, b in x1.items()]
    gates = [
        pl.GateRow(p, pl.gate_name(t, True), runs_by_gate[t], 6, bad3_by_gate[t][p], 100.0)
        for t in bad3_by_gate
        for p in x1
    ]
    return gates, plan


def test_the_gate_is_the_cheapest_within_the_margin_and_held_out_pairs_are_left_out():
    x1 = {"A": 4.0, "B": 4.0, "C": 4.0}
    bad3 = {
        0.1: {"A": 4.0, "B": 4.0, "C": 4.0},
        0.15: {"A": 4.5, "B": 4.5, "C": 4.5},
        0.2: {"A": 4.0, "B": 4.0, "C": 7.0},  # mean +1.0 with C (within), +0 without it
        0.3: {"A": 8.0, "B": 4.0, "C": 4.0},  # mean +1.33 with A, +0 without it
    }
    runs = {0.1: 6, 0.15: 5, 0.2: 4, 0.3: 3}
    gates, plan = _gate_rows({t: bad3[t] for t in (0.1, 0.15, 0.2, 0.3)}, runs, x1)
    assert pl.gate_choice(gates, plan) == 0.2  # 0.3 runs fewer tiles but is 1.33 points behind
    assert pl.gate_choice(gates, plan, held_out="A") == 0.3  # without A, 0.3 is within the margin
    folds = pl.gate_folds(gates, plan)
    assert folds == [
        {"held_out": "A", "gate": 0.3, "held_out_bad3_delta": 4.0},
        {"held_out": "B", "gate": 0.15, "held_out_bad3_delta": 0.5},  # 0.2 is +1.5 on A and C
        {"held_out": "C", "gate": 0.2, "held_out_bad3_delta": 3.0},
    ]
    # no gate within the margin: None (best then runs ungated)
    far = {t: {p: 9.0 for p in x1} for t in bad3}
    assert pl.gate_choice(*_gate_rows(far, runs, x1)) is None


def test_best_ships_the_gate_chosen_on_the_committed_rows():
    from hawkstereo.presets import PRESETS

    rows = pl.rows_of(_committed())
    chosen = pl.gate_choice(rows["gates"], rows["plan"])
    assert PRESETS["best"]["matcher_params"] == {"gate": chosen}
    folds = pl.gate_folds(rows["gates"], rows["plan"])
    assert all(f["gate"] == chosen for f in folds)
    # held out, the chosen gate costs less than issue 19's margin on average
    assert np.mean([f["held_out_bad3_delta"] for f in folds]) <= pl.BAD3_TARGET
