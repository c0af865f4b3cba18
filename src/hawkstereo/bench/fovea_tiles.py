"""Which tiles the deep fovea matches: `pipeline.FOVEA_TILE_MIN_FRACTION` by measurement (issue 19, hawk's cost).

``hawkstereo bench fovea-tiles --synthetic DIR``: the shipped `hawk` with the tile rule's least share of far
pixels (whole-frame disparity within the fovea) at each of `FRACTIONS`, and `hawk` without its deep fovea, on
the pairs `bench presets` chooses on (every GT pair of ../shared/data and the rendered orchard pairs, the two
sets weighed alike): bad-3 (invalid = bad), the far field's median relative depth error on the pixels every row
of the pair gave a depth to (`metrics.far_field_common`, pairs with a real calibration), the deep fovea's share
of the frame. Time: the OAK-D `desk` pair (640x480, a quarter of it far) and Motorcycle at 640x400 (the presets'
timing frame), every fraction and SGBM 3-way's compute once per round, medians.

The rule, fixed before the run: the presets' hawk rule (`bench.presets.RULES`: within the bad-3 margin of the
best, then the lowest far-field error, ties within `hawk_far_tie` points going to the cheaper) with the cost
taken as the mean deep area over the pairs (what the fovea's time is proportional to, and not the machine's
noise: on Motorcycle the far tiles are 14 % of the frame and the timed gaps are within it). It is applied on
all pairs and with each group held out (a real pair, or one rendered pose in all its lightings).

A pair's scores have no thin structures in them (the BM deep fovea won them and lost the map's trunks,
docs/presets.md), so ``--maps CACHE`` also maps `bench map`'s 1 m passes found rendered under
CACHE/map_sequences (truth poses, `build_map`'s defaults) at the shipped fraction and at every fraction the
rule found tied on the pairs, and scores each map's trunks (issue 18's population and targets) and its
distance to the true surface. The shipped fraction is then the least-area tie whose maps keep the shipped
one's (means over the passes, `MAP_MARGINS`: precision and recall within 0.01, trunk position and radius and
the median distance to the surface within 2, 2 and 1 mm): `ship`.
"""

from __future__ import annotations

import statistics
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import click
import numpy as np

from hawkstereo.bench import data_option, docs_option, out_option, publish, synthetic_option
from hawkstereo.bench.trunks import TARGET_COLUMNS, trunk_targets

FRACTIONS = (0.02, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0)
# how far a map may fall behind the shipped fraction's, mean over the passes (sign: + = allowed worse by)
MAP_MARGINS = {
    "precision": -0.01,
    "recall": -0.01,
    "position_error_median_m": 0.002,
    "radius_error_median_m": 0.002,
    "surface_median_m": 0.001,
}
NO_FOVEA = "no deep fovea"


@dataclass(frozen=True)
class Row:
    pair: str
    case: str  # a fraction as text, or NO_FOVEA
    bad3: float
    far_rel_err_common: float
    fovea_area_fraction: float


def case_name(fraction: float) -> str:
    return f"{fraction:g}"


@contextmanager
def pipeline_setting(name: str, value):
    """The `pipeline` constant ``name`` (one the pipeline reads at the call) set to ``value`` (None: left as
    shipped) while the block runs."""
    from hawkstereo import pipeline

    shipped = getattr(pipeline, name)
    setattr(pipeline, name, shipped if value is None else value)
    try:
        yield
    finally:
        setattr(pipeline, name, shipped)


def tile_fraction(fraction: float | None):
    """`pipeline.FOVEA_TILE_MIN_FRACTION` set to ``fraction`` (None: left as shipped) while the block runs."""
    return pipeline_setting("FOVEA_TILE_MIN_FRACTION", fraction)


def _hawk(fraction: float | None):
    """Run `hawk` (check off) with the tile rule at ``fraction``; None: without the deep fovea."""
    from hawkstereo.pipeline import run_pipeline
    from hawkstereo.settings import PipelineSettings

    no_fovea = {"upscale": "none"} if fraction is None else {}
    settings = PipelineSettings(preset="hawk", check_rectification=False, **no_fovea)

    def run(left, right, calib):
        with tile_fraction(fraction):
            return run_pipeline(left, right, calib, settings)

    return run


def cases() -> dict:
    return {**{case_name(f): _hawk(f) for f in FRACTIONS}, NO_FOVEA: _hawk(None)}


def run_pairs(pairs, log=print) -> list[Row]:
    from hawkstereo.evaluation import matching_calibration
    from hawkstereo.metrics import disparity_metrics, far_field_common

    rows = []
    runs = cases()
    for pair in pairs:
        calib, real = matching_calibration(pair)
        results = {name: run(pair.left, pair.right, calib) for name, run in runs.items()}
        disps = {name: r.disparity.values for name, r in results.items()}
        fair = far_field_common(disps, pair.gt, calib, 10.0) if real else {}
        for name, r in results.items():
            far = fair.get(name, {}).get("far_rel_err_common", float("nan"))
            area = r.config.get("fovea_area_fraction") or 0.0
            rows.append(Row(pair.name, name, disparity_metrics(disps[name], pair.gt)["bad3"], far, float(area)))
        log(f"{pair.name}: " + ", ".join(f"{r.case} {r.far_rel_err_common:.3f}" for r in rows[-len(runs) :]))
    return rows


def time_cases(frames: dict, repeats: int) -> dict:
    """Median ms per frame of every case and of SGBM 3-way's compute, rounds interleaved."""
    return {label: time_runs(*frame, repeats, cases()) for label, frame in frames.items()}


def time_runs(left, right, calib, repeats: int, runs: dict) -> dict:
    """Median ms of SGBM 3-way's compute ("SGBM 3-way compute") and of each ``runs`` (name -> run(left, right,
    calib)) on one frame, in interleaved rounds after a warm-up."""
    import time

    from hawkstereo.bench.cost import baseline_sgbm

    sgbm = baseline_sgbm(left, calib)
    timed = {"SGBM 3-way compute": lambda: sgbm.compute(left, right)}
    timed.update({name: (lambda run=run: run(left, right, calib)) for name, run in runs.items()})
    for fn in timed.values():
        fn()  # warm-up
    samples: dict[str, list[float]] = {name: [] for name in timed}
    for _ in range(repeats):
        for name, fn in timed.items():
            start = time.perf_counter()
            fn()
            samples[name].append(1000.0 * (time.perf_counter() - start))
    return {name: statistics.median(v) for name, v in samples.items()}


def run_maps(cache: Path, fractions: list[float], log=print) -> list[dict]:
    """`bench map`'s 1 m passes rendered under ``cache``, mapped at each fraction: trunks and surface."""
    return map_cases(cache, {case_name(f): partial(tile_fraction, f) for f in fractions}, (1.0,), log)


def map_cases(cache: Path, cases: dict, heights: tuple[float, ...], log=print) -> list[dict]:
    """`bench map`'s passes at ``heights`` rendered under ``cache``, mapped (truth poses) once per case (name ->
    a context manager factory that sets it up) and scored: trunks (issue 18's targets) and the true surface."""
    from hawkstereo.bench.map import SYNTHETIC
    from hawkstereo.mapping.build import MapConfig, build_map
    from hawkstereo.mapping.evaluate import surface_distance, truth_cloud
    from hawkstereo.mapping.report import _truth_trunks
    from hawkstereo.sequences import open_sequence

    rows = []
    for case in (c for c in SYNTHETIC if c.height_m in heights):
        path = Path(cache) / "map_sequences" / case.name
        if not (path / "sequence.json").is_file():
            log(f"{case.name}: not rendered under {cache}, left out")
            continue
        seq = open_sequence(path)
        truth = None
        for name, setting in cases.items():
            with setting():
                built = build_map(seq, MapConfig(poses="gt", mesh=False))
            if truth is None:
                truth = truth_cloud(seq, max_depth_m=built.frames[0]["max_range_m"])
                records, _, visible = _truth_trunks(seq, truth)
            views = built.poses[[f["frame"] for f in built.frames], :3, 3]
            surface = surface_distance(built.xyz, truth)
            row = {
                "sequence": case.name,
                "height_m": case.height_m,
                "case": name,
                **trunk_targets(built.xyz, built.n_frames, views, records, visible, built.weight),
                "surface_median_m": surface["median_m"],
                "surface_p90_m": surface["p90_m"],
                "points": int(len(built.xyz)),
            }
            log(str(row))
            rows.append(row)
    return rows


# summary


def _two_set_mean(rows: list[Row], case: str, field: str) -> dict:
    from hawkstereo.bench.presets import set_of

    sets: dict[str, list[float]] = {}
    for r in rows:
        value = getattr(r, field)
        if r.case == case and np.isfinite(value):
            sets.setdefault(set_of(r.pair), []).append(value)
    means = {k: statistics.mean(v) for k, v in sorted(sets.items())}
    return {"mean": statistics.mean(means.values()) if means else float("nan"), **means}


def summary(rows: list[Row]) -> dict:
    names = [case_name(f) for f in FRACTIONS] + [NO_FOVEA]
    return {
        name: {
            "bad3": _two_set_mean(rows, name, "bad3"),
            "far": _two_set_mean(rows, name, "far_rel_err_common"),
            "area": statistics.mean(r.fovea_area_fraction for r in rows if r.case == name),
        }
        for name in names
        if any(r.case == name for r in rows)
    }


def ties(rows: list[Row]) -> list[str]:
    """The fractions the rule cannot tell apart by accuracy (module docstring), in `FRACTIONS` order."""
    from hawkstereo.bench.presets import RULES

    s = {k: v for k, v in summary(rows).items() if k != NO_FOVEA}
    best_bad3 = min(v["bad3"]["mean"] for v in s.values())
    ok = [k for k, v in s.items() if v["bad3"]["mean"] <= best_bad3 + RULES.hawk_bad3_margin]
    low = min(s[k]["far"]["mean"] for k in ok)
    return [k for k in ok if s[k]["far"]["mean"] <= low + RULES.hawk_far_tie]


def choose(rows: list[Row]) -> str:
    """The rule (module docstring): of the `ties`, the least deep area."""
    s = summary(rows)
    return min(ties(rows), key=lambda k: s[k]["area"])


def map_means(maps: list[dict]) -> dict[str, dict]:
    """Per fraction, the mean of each `MAP_MARGINS` score over the passes mapped."""

    def mean(case, key):
        values = [m[key] for m in maps if m["case"] == case and m[key] is not None]
        return statistics.mean(values) if values else float("nan")  # nan keeps nothing (`keeps_the_map`)

    return {c: {k: mean(c, k) for k in MAP_MARGINS} for c in dict.fromkeys(m["case"] for m in maps)}


def keeps_the_map(candidate: dict, shipped: dict) -> bool:
    """No `MAP_MARGINS` score worse than the shipped fraction's by more than its margin."""
    return all(
        candidate[k] >= shipped[k] + m if m < 0 else candidate[k] <= shipped[k] + m for k, m in MAP_MARGINS.items()
    )


def ship(rows: list[Row], maps: list[dict], shipped: str) -> str:
    """The least-area tie whose maps keep the shipped fraction's (the rule's choice when no pass was mapped)."""
    if not maps:
        return choose(rows)
    s, means = summary(rows), map_means(maps)
    kept = [k for k in ties(rows) if k in means and keeps_the_map(means[k], means[shipped])]
    return min(kept or [shipped], key=lambda k: s[k]["area"])


def folds(rows: list[Row]) -> dict[str, str]:
    from hawkstereo.bench.presets import group_of

    groups = dict.fromkeys(group_of(r.pair) for r in rows)
    return {g: choose([r for r in rows if group_of(r.pair) != g]) for g in groups}


# report

MAP_COLUMNS = {
    "sequence": "sequence",
    "case": "least far share",
    **TARGET_COLUMNS,
    "surface_median_m": "to the true surface, median m",
    "surface_p90_m": "p90 m",
    "points": "points",
}


def markdown(payload: dict) -> str:
    s, times = payload["summary"], payload["times"]
    lines = [
        "# Which tiles the deep fovea matches",
        "",
        f"Generated by `hawkstereo bench fovea-tiles --synthetic DIR`; {payload['machine']}, {payload['measured']}."
        " `hawk` with the least share of far pixels a 32 px tile needs to be super-resolved and matched at x2"
        " (`pipeline.FOVEA_TILE_MIN_FRACTION`), on the pairs `bench presets` chooses on"
        f" ({payload['pairs']} pairs; the real GT pairs and the rendered orchards weigh alike), and the times"
        " of every case in the same rounds as SGBM 3-way's compute (median of"
        f" {payload['repeats']}). The rule: src/hawkstereo/bench/fovea_tiles.py.",
        "",
        "| least far share | bad-3 % | far-field error % (real / orchards) | deep area of the frame | "
        + " | ".join(f"{label} ms (x SGBM 3-way)" for label in times)
        + " |",
        "|---|---|---|---|" + "---|" * len(times),
    ]
    for name, v in s.items():
        far = v["far"]
        timing = " | ".join(f"{t[name]:.1f} ({t[name] / t['SGBM 3-way compute']:.2f}x)" for t in times.values())
        lines.append(
            f"| {name} | {v['bad3']['mean']:.3f} | {far['mean']:.3f} ({far.get('real', float('nan')):.3f} / "
            f"{far.get('synthetic', float('nan')):.3f}) | {v['area']:.3f} | {timing} |"
        )
    held = payload["folds"]
    same = sum(1 for c in held.values() if c == payload["chosen"])
    lines += [
        "",
        f"Chosen on the pairs: **{payload['chosen']}**; folds that choose the same: {same}/{len(held)} "
        f"({', '.join(f'{g}: {c}' for g, c in held.items() if c != payload['chosen']) or 'all alike'}). "
        f"Shipped when the run was made: {payload['shipped_at_run']}.",
        "",
    ]
    if payload.get("maps"):
        from hawkstereo.report import markdown_table

        means = [{"case": c, **m} for c, m in map_means(payload["maps"]).items()]
        columns = {"case": "least far share", **{k: MAP_COLUMNS[k] for k in MAP_MARGINS}}
        lines += [
            "## The maps' trunks and surfaces (`--maps`: bench map's 1 m passes, truth poses)",
            "",
            f"The least-area tie whose maps keep those of the fraction shipped at the run "
            f"({payload['shipped_at_run']}) within `MAP_MARGINS`: **{payload['ship']}**. Means over the "
            f"{len({m['sequence'] for m in payload['maps']})} passes:",
            "",
            markdown_table(means, list(columns), list(columns.values()), digits=3),
            "Per pass:",
            "",
            markdown_table(payload["maps"], list(MAP_COLUMNS), list(MAP_COLUMNS.values()), digits=3),
        ]
    return "\n".join(lines)


def run_benchmark(data: Path, synthetic: Path | None, repeats: int, maps: Path | None = None, log=print) -> dict:
    from hawkstereo import pipeline
    from hawkstereo.bench.presets import load_pairs
    from hawkstereo.calib_formats import load_calibration
    from hawkstereo.datasets import motorcycle_640x400
    from hawkstereo.imageio import read_grey
    from hawkstereo.report import environment

    pairs = load_pairs(data, synthetic, smoke=False)
    rows = run_pairs(pairs, log)
    oakd = Path(data) / "oakd_stereodemo"
    frames = {
        "OAK-D desk": (
            read_grey(oakd / "desk_left.png"),
            read_grey(oakd / "desk_right.png"),
            load_calibration(oakd / "stereodemo_calibration.json"),
        ),
        "Motorcycle 640x400": motorcycle_640x400(),
    }
    env = environment()
    shipped = case_name(pipeline.FOVEA_TILE_MIN_FRACTION)
    fractions = sorted({pipeline.FOVEA_TILE_MIN_FRACTION, *(float(k) for k in ties(rows))})
    mapped = run_maps(maps, fractions, log) if maps is not None else []
    return {
        "rows": [asdict(r) for r in rows],
        "summary": summary(rows),
        "chosen": choose(rows),
        "folds": folds(rows),
        "times": time_cases(frames, repeats),
        "pairs": len(pairs),
        "repeats": repeats,
        "machine": f"{env['machine']}, {env['cpu_count']} cores (shared)",
        "measured": env["date_utc"],
        "maps": mapped,
        "shipped_at_run": shipped,
        "ship": ship(rows, mapped, shipped),
    }


@click.command("fovea-tiles")
@data_option("shared data folder (its GT pairs and the OAK-D pairs)")
@synthetic_option()
@click.option("--repeats", type=int, default=7, show_default=True, help="timing rounds (median)")
@click.option(
    "--maps",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="bench map's --cache: also map its rendered 1 m passes (the shipped fraction and the tied ones)",
)
@out_option("bench_fovea_tiles")
@docs_option("docs", help="also write fovea_tiles.md and bench_fovea_tiles.json here")
def bench_fovea_tiles_command(data, synthetic, repeats, maps, out, docs):
    """The deep fovea's tile rule: accuracy and time against the least share of far pixels (docs/fovea_tiles.md)."""
    payload = run_benchmark(data, synthetic, repeats, maps, log=lambda m: click.echo(m, err=True))
    page = markdown(payload)
    publish(out, docs, "bench_fovea_tiles", "fovea_tiles.md", payload, page)
    click.echo(page)
