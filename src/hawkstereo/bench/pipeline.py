"""Per-stage time of the classical pipeline on a 640x400 pair (the OAK-D 400P grid).

``hawkstereo bench pipeline`` times every matcher x upscaler of `CONFIGS`, then the presets (``best``
only where its HITNet model is found), each ``--repeats`` times on Motorcycle resampled to 640x400.
Medians over the repeats, and ratios to native SGBM and SGBM 3-way measured in the same process (the
machine is shared and noisy: absolute numbers drift, ratios much less). Writes ``bench_pipeline.json``
and ``bench_pipeline.md`` under ``--out`` (quoted in docs/foundation.md: upscaling's matching cost).
"""

from __future__ import annotations

import statistics
from dataclasses import asdict, dataclass, field
from pathlib import Path

import click

from hawkstereo.bench import out_option

MATCHERS = ("bm", "sgbm", "sgbm-3way", "sgbm-hh4")
UPSCALERS = ("none", "bicubic", "lanczos")
STAGES = ("upscale", "match", "total")  # timed stages reported, in ms
# ratio column -> the (matcher, upscale) row it divides by
BASELINES = {"ratio_to_sgbm": ("sgbm", "none"), "ratio_to_sgbm3way": ("sgbm-3way", "none")}
COLUMNS = ["matcher", "upscale", "upscale_ms", "match_ms", "total_ms", "ratio_to_sgbm", "ratio_to_sgbm3way"]


@dataclass(frozen=True)
class Case:
    matcher: str  # the row's label: a matcher, or "preset NAME"
    upscale: str
    stages: dict = field(default_factory=dict)  # `run_pipeline` keyword arguments


@dataclass(frozen=True)
class StageTimes:
    matcher: str
    upscale: str
    upscale_ms: float
    match_ms: float
    total_ms: float


@dataclass(frozen=True)
class PipelineRow:
    matcher: str
    upscale: str
    upscale_ms: float
    match_ms: float
    total_ms: float
    ratio_to_sgbm: float
    ratio_to_sgbm3way: float


# cases


def cases(hitnet_available: bool) -> list[Case]:
    """Every matcher x upscaler (upscaler-major), then each preset that can run here."""
    from hawkstereo.presets import PRESETS

    out = [Case(m, u, {"matcher": m, "upscale": u}) for u in UPSCALERS for m in MATCHERS]
    for name, preset in PRESETS.items():
        if "hitnet" in preset["matcher"] and not hitnet_available:
            continue
        out.append(Case(f"preset {name}", preset["upscale"], {"preset": name}))
    return out


# run


def time_case(case: Case, left, right, calib, repeats: int) -> StageTimes:
    from hawkstereo.pipeline import run_pipeline

    runs = [run_pipeline(left, right, calib, **case.stages).timings_s for _ in range(repeats)]
    return StageTimes(case.matcher, case.upscale, *(median_ms(runs, stage) for stage in STAGES))


# summary


def median_ms(runs: list[dict], stage: str) -> float:
    """Median of one stage's time over the runs, in ms; a stage a run skipped counts 0."""
    return 1000 * statistics.median(r.get(stage, 0.0) for r in runs)


def summarise(times: list[StageTimes]) -> list[PipelineRow]:
    """Each row's total time as a ratio to the native SGBM and SGBM 3-way rows of the same run."""
    base = {col: next(t.total_ms for t in times if (t.matcher, t.upscale) == key) for col, key in BASELINES.items()}
    return [PipelineRow(**asdict(t), **{col: t.total_ms / b for col, b in base.items()}) for t in times]


# report


def markdown(rows: list[PipelineRow], repeats: int) -> str:
    from hawkstereo.report import markdown_table

    return f"Median of {repeats} runs, 640x400 grey pair (Motorcycle resampled), this machine.\n\n" + markdown_table(
        [asdict(r) for r in rows], COLUMNS
    )


def run_benchmark(repeats: int, out: Path) -> str:
    from hawkstereo.datasets import motorcycle_640x400
    from hawkstereo.report import write_results
    from hawkstereo.stereo.learned import default_hitnet_path

    left, right, calib = motorcycle_640x400()
    rows = summarise([time_case(c, left, right, calib, repeats) for c in cases(default_hitnet_path().is_file())])
    md = markdown(rows, repeats)
    write_results(out, "bench_pipeline", {"repeats": repeats, "rows": [asdict(r) for r in rows]}, md)
    return md


@click.command("pipeline")
@click.option("--repeats", type=int, default=7, show_default=True, help="runs per configuration (median reported)")
@out_option("bench_pipeline")
def bench_pipeline_command(repeats, out):
    """Per-stage time of the classical pipeline and the presets on a 640x400 pair, and ratios to SGBM."""
    click.echo(run_benchmark(repeats, out))
