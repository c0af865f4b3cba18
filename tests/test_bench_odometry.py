"""`hawkstereo bench odometry`'s summaries on hand-written rows: the paths' table and verdicts, the spp line, and
the merge that keeps the committed rows of sequences not measured now."""

from __future__ import annotations

import numpy as np

from hawkstereo.bench import odometry as bench


def row(sequence, source, ate_m, path_m, **extra):
    return {
        "sequence": sequence,
        "source": source,
        "frames": 10,
        "path_m": path_m,
        "ate_m": ate_m,
        "ate_pct": None if ate_m is None else 100 * ate_m / path_m,
        "s_per_frame": 0.1,
        **extra,
    }


def payload():
    turn, loop = f"rendered {bench.PATH_CASES[0].name}", "rendered loop_x"
    return {
        "rows": [
            row(turn, "vo", 0.05, 4.0),
            row(turn, "vio (no loops)", 0.01, 4.0),
            row(f"rendered {bench.SPP_CASE.name}", "vio (no loops)", 0.02, 4.0),
            row(loop, "vio", 0.2, 50.0, loops_accepted=0),
            row(loop, "vio (no loops)", 0.6, 50.0),
            row(loop, "imu", None, 50.0),
        ],
        "rendered": {turn: {"lighting": "noon"}, loop: {"path": "loop", "lighting": "dusk"}},
    }


def test_path_verdicts_follow_the_targets():
    lines = bench.path_verdicts(payload()).splitlines()
    turn = f"rendered {bench.PATH_CASES[0].name}"
    assert lines == [
        f"- {turn}, vo: ATE 0.050 m = 1.25 % of 4.0 m: misses the target (0.04 m)",
        f"- {turn}, vio (no loops): ATE 0.010 m = 0.25 % of 4.0 m: meets the target (0.04 m)",
        "- rendered loop_x, vio: ATE 0.200 m = 0.40 % of 50.0 m: meets the target (0.5 % of the distance, "
        "0 loop(s) accepted)",
        "- rendered loop_x, vio (no loops): ATE 0.600 m = 1.20 % of 50.0 m: misses the target (1.0 % of the distance)",
    ]


def test_path_table_and_spp_line():
    table = {r["sequence"]: r for r in bench.path_table(payload())}
    loop = table["rendered loop_x"]
    assert loop["path"] == "loop" and loop["vio"] == "0.200 (0.40 %)" and loop["imu"] == "n/a"
    assert table[f"rendered {bench.PATH_CASES[0].name}"]["path"] == "turn"
    assert bench.spp_line(payload()) == (
        "on the noon turn (one render each) vio (no loops) 0.020 m at 4 spp against 0.010 m at 8 spp"
    )


def test_merge_keeps_what_was_not_measured_and_replaces_what_was():
    old = {
        "environment": {"date_utc": "2026-12-17T13:06:18+00:00"},
        "rows": [row("Karlsruhe", "vo", 0.04, 18.0), row("rendered a", "vo", 0.1, 4.0), row("EuRoC", "vo", 0.001, 1)],
        "maps": [{"sequence": "rendered a", "poses": "gt"}],
        "rendered": {"rendered a": {"spp": 8}},
    }
    new = {
        "rows": [row("rendered a", "vo", 0.2, 4.0, measured_utc="now"), row("rendered b", "vo", 0.3, 4.0)],
        "maps": [],
        "rendered": {"rendered a": {"spp": 4}, "rendered b": {}},
        "missing": [],
    }
    merged = bench.merge(new, old)
    assert [(r["sequence"], r["ate_m"]) for r in merged["rows"]] == [
        ("Karlsruhe", 0.04),
        ("rendered a", 0.2),
        ("EuRoC", 0.001),
        ("rendered b", 0.3),
    ]
    assert merged["rows"][0]["measured_utc"] == "2026-12-17T13:06:18+00:00"  # kept, with the date it was measured
    assert merged["maps"] == [] and merged["rendered"] == {"rendered a": {"spp": 4}, "rendered b": {}}
    assert bench.merge(new, None) is new


def test_merge_with_no_icp_keeps_the_committed_icp_row_of_a_remeasured_sequence():
    old = {
        "environment": {"date_utc": "then"},
        "rows": [row("rendered a", "vo", 0.1, 4.0), row("rendered a", "imu+icp", 1.0, 4.0)],
        "maps": [],
        "rendered": {},
    }
    new = {"rows": [row("rendered a", "vo", 0.2, 4.0, measured_utc="now")], "maps": [], "rendered": {}, "missing": []}
    kept = bench.merge(new, old, keep_sources=("imu+icp",))["rows"]
    assert [(r["source"], r["ate_m"], r["measured_utc"]) for r in kept] == [
        ("vo", 0.2, "now"),
        ("imu+icp", 1.0, "then"),
    ]
    assert [r["source"] for r in bench.merge(new, old)["rows"]] == ["vo"]  # measured with icp: replaced whole


def test_true_loops_compare_each_measured_pose_with_the_truth():
    from types import SimpleNamespace

    from hawkstereo.transforms import invert, make_pose

    truth = np.array([make_pose(np.eye(3), [0, 0.4 * k, 0]) for k in range(20)])
    seq = SimpleNamespace(truth_poses=truth)
    exact = invert(truth[0]) @ truth[19]
    alias = exact @ make_pose(np.eye(3), [0, 4.0, 0])  # a place 4 m on that looks the same
    near = exact @ make_pose(np.eye(3), [0.05, 0, 0])
    loops = [{"frame": 19, "match_frame": 0, "match_from_current": T.tolist()} for T in (exact, alias, near)]
    assert bench.true_loops(seq, loops) == 2
    assert bench.true_loops(SimpleNamespace(truth_poses=None), loops) is None


def test_map_verdicts_hold_the_odometry_maps_to_the_truth_pose_map():
    def m(seq, poses, median, trunks):
        return {"sequence": seq, "poses": poses, "surface_median_m": median, "trunks_matched": trunks}

    maps = [
        m("a", "gt", 0.04, 10),
        m("a", "vio", 0.06, 8),  # 1.5x, 80 %: on both edges
        m("a", "vo", 0.061, 10),  # over 1.5x
        m("a", "imu", 0.5, 0),  # not an odometry source: no verdict
        m("b", "gt", 0.03, 0),  # no trunks matched with the truth: the trunks cannot fail
        m("b", "vio", 0.03, 0),
        m("c", "vio", 0.03, 5),  # no truth-pose map: no verdict
    ]
    lines = bench.map_verdicts({"maps": maps}).splitlines()
    assert [line.split(": ", 1)[1] for line in lines] == [
        "surface median 1.50x the truth-pose map's, trunks 8 of its 10: meets the target (1.5x, 80% of the trunks)",
        "surface median 1.52x the truth-pose map's, trunks 10 of its 10: misses the target (1.5x, 80% of the trunks)",
        "surface median 1.00x the truth-pose map's, trunks 0 of its 0: meets the target (1.5x, 80% of the trunks)",
    ]
    m7 = bench.map_verdicts({"maps": [m("a", "gt", 0.04, 10), m("a", "vio", 0.05, 7)]})
    assert "misses" in m7  # 7 of 10 trunks


def test_path_cases_are_named_for_their_size_and_the_ground_benches_keep_the_half_size_rows():
    names = [c.name for c in bench.PATH_CASES]
    assert len(set(names)) == len(names)
    full = [c for c in bench.PATH_CASES if c.size_scale == 1.0]
    assert full and all(c.name.endswith("_full") and c.path == "row" for c in full)
    assert [c.name for c in bench.HALF_SIZE_ROWS] == [n.replace("_full", "_half") for n in (c.name for c in full)]
