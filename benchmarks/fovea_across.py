"""The deep fovea x2 across only: `pipeline.FOVEA_GRID` "across" against "both" (shipped), a lead for `hawk`'s cost.

    python benchmarks/fovea_across.py [SHARED_DATA] [SYNTH_ORCHARD_DIR] [CACHE] [OUT_DIR] [REPEATS]

The disparity's precision is horizontal, so the far tiles may need super-resolving across only: half the fine
grid's pixels (the views bicubic x2 across, x1 down; SGBM 3-way's window scaled by 2 as on the x2 grid; the
fine grid's rows doubled so its block means back are the column pairs' means; the uncertainty table's x2 row).
Measured as `bench fovea-tiles` measures its fractions (src/hawkstereo/bench/fovea_tiles.py): bad-3 and the far
field's error on the pairs `bench presets` chooses on (real GT pairs and rendered orchards, weighed alike) for
both grids and without the fovea; the presets' hawk rule (bad-3 margin, far-field error, ties within
`hawk_far_tie` to the cheaper: the cheaper is the one matching fewer fine pixels) on all pairs and with each
group held out; `hawk`'s time against SGBM 3-way's compute in the same rounds on every third orchard pair and
the OAK-D `desk` pair; and the maps of bench map's 1 m and 3 m passes under CACHE/map_sequences (truth poses):
trunks (issue 18's targets) and the distance to the true surface, held to `fovea_tiles.MAP_MARGINS` against
the shipped grid (means over the 1 m passes). Writes OUT_DIR/fovea_across.json and .md (default out/fovea_across).
"""

import json
import statistics
import sys
from functools import partial
from pathlib import Path

import numpy as np

from hawkstereo.bench.fovea_tiles import MAP_MARGINS, keeps_the_map, map_cases, pipeline_setting, time_runs
from hawkstereo.bench.presets import RULES, group_of, load_pairs, set_of
from hawkstereo.report import environment, markdown_table

GRIDS = ("both", "across")  # fine pixels per deep native pixel: 4 and 2
NO_FOVEA = "no deep fovea"


def grid(name: str):
    return pipeline_setting("FOVEA_GRID", name)


def hawk(case: str):
    from hawkstereo.pipeline import run_pipeline
    from hawkstereo.settings import PipelineSettings

    settings = PipelineSettings(
        preset="hawk", check_rectification=False, **({"upscale": "none"} if case == NO_FOVEA else {})
    )

    def run(left, right, calib):
        with grid("both" if case == NO_FOVEA else case):
            return run_pipeline(left, right, calib, settings)

    return run


def pair_rows(pairs, log) -> list[dict]:
    from hawkstereo.evaluation import matching_calibration
    from hawkstereo.metrics import disparity_metrics, far_field_common

    rows = []
    for pair in pairs:
        calib, real = matching_calibration(pair)
        disps = {case: hawk(case)(pair.left, pair.right, calib).disparity.values for case in (*GRIDS, NO_FOVEA)}
        fair = far_field_common(disps, pair.gt, calib, 10.0) if real else {}
        for case, d in disps.items():
            far = fair.get(case, {}).get("far_rel_err_common", float("nan"))
            rows.append({"pair": pair.name, "case": case, "bad3": disparity_metrics(d, pair.gt)["bad3"], "far": far})
        log(pair.name + ": " + ", ".join(f"{r['case']} {r['bad3']:.2f} / {r['far']:.3f}" for r in rows[-3:]))
    return rows


def means(rows: list[dict]) -> dict:
    """Per case: bad-3 and far-field error, each the mean of the two sets' means (and each set's)."""
    out = {}
    for case in dict.fromkeys(r["case"] for r in rows):
        out[case] = {}
        for key in ("bad3", "far"):
            sets: dict[str, list[float]] = {}
            for r in rows:
                if r["case"] == case and np.isfinite(r[key]):
                    sets.setdefault(set_of(r["pair"]), []).append(r[key])
            per = {k: statistics.mean(v) for k, v in sorted(sets.items())}
            out[case][key] = {"mean": statistics.mean(per.values()), **per}
    return out


def choose(rows: list[dict]) -> str:
    """The presets' hawk rule between the grids; a tie goes to the one matching fewer fine pixels (across)."""
    m = {k: v for k, v in means(rows).items() if k in GRIDS}
    best_bad3 = min(v["bad3"]["mean"] for v in m.values())
    ok = [k for k in GRIDS if m[k]["bad3"]["mean"] <= best_bad3 + RULES.hawk_bad3_margin]
    low = min(m[k]["far"]["mean"] for k in ok)
    return [k for k in ok if m[k]["far"]["mean"] <= low + RULES.hawk_far_tie][-1]  # GRIDS: dearest first


def times(frames: dict, repeats: int, log) -> list[dict]:
    rows = []
    for label, frame in frames.items():
        ms = time_runs(*frame, repeats, {case: hawk(case) for case in GRIDS})
        base = ms["SGBM 3-way compute"]
        rows.append({"frame": label, "sgbm_ms": base, **{f"{c}_ms": ms[c] for c in GRIDS}})
        rows[-1].update({f"{c}_x_sgbm": ms[c] / base for c in GRIDS})
        log(str(rows[-1]))
    return rows


def maps(cache: Path, log) -> list[dict]:
    """bench map's 1 m and 3 m passes, mapped with each grid (`fovea_tiles.map_cases`)."""
    return map_cases(cache, {name: partial(grid, name) for name in GRIDS}, (1.0, 3.0), log)


def map_means(rows: list[dict], height_m: float) -> dict:
    return {
        c: {k: statistics.mean(r[k] for r in rows if r["case"] == c and r["height_m"] == height_m) for k in MAP_MARGINS}
        for c in GRIDS
    }


def markdown(p: dict) -> str:
    m = p["means"]
    lines = [
        "# The deep fovea x2 across only (`pipeline.FOVEA_GRID`)",
        "",
        f"`python benchmarks/fovea_across.py` ({p['environment']['cpu_count']} cores, {p['environment']['date_utc']}, "
        f"1-min load {p['load']}); the method and the rule: the script's docstring.",
        "",
        "| case | bad-3 % | far-field error % (real / orchards) |",
        "|---|---|---|",
    ]
    for case, v in m.items():
        f = v["far"]
        real, orchards = f.get("real", float("nan")), f.get("synthetic", float("nan"))
        lines.append(f"| {case} | {v['bad3']['mean']:.3f} | {f['mean']:.3f} ({real:.3f} / {orchards:.3f}) |")
    same = sum(c == p["chosen"] for c in p["folds"].values())
    lines += [
        "",
        f"The rule on all pairs: **{p['chosen']}**; folds that choose the same: {same}/{len(p['folds'])}.",
        "",
        "## hawk's time against SGBM 3-way's compute (median of rounds)",
        "",
        markdown_table(p["times"], list(p["times"][0]), digits=2),
    ]
    if p["maps"]:
        lines += [
            "## Maps (truth poses): trunks within 10 m of the path, distance to the true surface",
            "",
            "Means over the 1 m passes; across keeps the shipped grid's maps within `MAP_MARGINS`: "
            f"**{p['keeps_the_map']}**.",
            "",
            markdown_table([{"case": c, **v} for c, v in p["map_means_1m"].items()], ["case", *MAP_MARGINS], digits=4),
            "",
            markdown_table(p["maps"], list(p["maps"][0]), digits=4),
        ]
    return "\n".join(lines) + "\n"


def main() -> None:
    import os

    from hawkstereo.calib_formats import load_calibration
    from hawkstereo.datasets import synthetic_orchard_pairs
    from hawkstereo.evaluation import matching_calibration
    from hawkstereo.imageio import read_grey

    args = sys.argv[1:]
    data = Path(args[0] if args else "../shared/data")
    synthetic = Path(args[1]) if len(args) > 1 else None
    cache = Path(args[2]) if len(args) > 2 else None
    out = Path(args[3] if len(args) > 3 else "out/fovea_across")
    repeats = int(args[4]) if len(args) > 4 else 5
    log = lambda m: print(m, flush=True)  # noqa: E731
    pairs = load_pairs(data, synthetic, smoke=False)
    rows = pair_rows(pairs, log)
    groups = dict.fromkeys(group_of(r["pair"]) for r in rows)
    frames = {}
    oakd = data / "oakd_stereodemo"
    if oakd.is_dir():
        calib = load_calibration(oakd / "stereodemo_calibration.json")
        for name in ("desk", "corridor", "kid_bedroom"):  # no far tile; the two with the largest far field
            frames[f"OAK-D {name}"] = (
                read_grey(oakd / f"{name}_left.png"),
                read_grey(oakd / f"{name}_right.png"),
                calib,
            )
    if synthetic is not None:
        for pair in synthetic_orchard_pairs(synthetic)[::3]:
            frames[pair.name] = (pair.left, pair.right, matching_calibration(pair)[0])
    mapped = maps(cache, log) if cache is not None else []
    payload = {
        "environment": environment(),
        "load": round(os.getloadavg()[0], 2),
        "rows": rows,
        "means": means(rows),
        "chosen": choose(rows),
        "folds": {g: choose([r for r in rows if group_of(r["pair"]) != g]) for g in groups},
        "times": times(frames, repeats, log),
        "maps": mapped,
    }
    if mapped:
        payload["map_means_1m"] = map_means(mapped, 1.0)
        payload["keeps_the_map"] = keeps_the_map(payload["map_means_1m"]["across"], payload["map_means_1m"]["both"])
    out.mkdir(parents=True, exist_ok=True)
    (out / "fovea_across.json").write_text(json.dumps(payload, indent=1))
    (out / "fovea_across.md").write_text(markdown(payload))
    log(f"wrote {out / 'fovea_across.md'}")


if __name__ == "__main__":
    main()
