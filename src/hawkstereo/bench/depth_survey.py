"""The ``hawkstereo depth`` path on every calibrated real pair in the shared data: points, density, depth.

``hawkstereo bench depth-survey``: no GT here (that is ``hawkstereo eval``): this runs each pair the way
``hawkstereo depth`` does (its default preset, the stage options given, the rectification check, every
output file including the PLY) and records how many points and what depths come out. Writes
``depth_survey.json`` and ``depth_survey.md`` under ``--out``, and each pair's outputs in ``--out/PAIR``
(committed: docs/foundation.md, "hawkstereo depth on every calibrated real pair"; docs/hesr.md with
``--upscale hesr``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import click

from hawkstereo.bench import data_option, out_option

KARLSRUHE_FRAMES = 3  # the first frames of the Karlsruhe drive: a street scene, not the whole drive
EXIT_BAD_INPUT = 2  # `hawkstereo depth`'s exit code for a pair it refuses
COLUMNS = ["pair", "exit", "points", "density", "median_depth_m", "p95_depth_m", "total_ms"]


@dataclass(frozen=True)
class Case:
    pair: str
    left: Path
    right: Path
    calib: Path


@dataclass(frozen=True)
class SurveyRow:
    pair: str
    exit: int  # 0, or `hawkstereo depth`'s exit code for a refused pair (the other fields then absent)
    points: int | None = None
    density: float | None = None  # % of pixels with a disparity
    median_depth_m: float | None = None
    p95_depth_m: float | None = None
    total_ms: float | None = None


# cases


def calibrated_pairs(data: Path) -> list[Case]:
    """MiddEval3 quarter-size, ETH3D playground, the OAK-D demo pairs and the first Karlsruhe frames."""
    out = []
    for scene in sorted((data / "middeval3_trainingQ").glob("*/calib.txt")):
        d = scene.parent
        out.append(Case(f"MiddEval3Q-{d.name}", d / "im0.png", d / "im1.png", scene))
    if (data / "eth3d_two_view" / "playground").is_dir():
        d = data / "eth3d_two_view" / "playground"
        out.append(Case("ETH3D-playground", d / "im0.png", d / "im1.png", d / "calib.txt"))
    oak = data / "oakd_stereodemo"
    for left in sorted(oak.glob("*_left.png")):
        out.append(
            Case(
                f"OAK-D-{left.name[:-9]}",
                left,
                left.with_name(left.name.replace("_left", "_right")),
                oak / "stereodemo_calibration.json",
            )
        )
    ka = data / "karlsruhe_2010_03_09_drive_0023"
    for left in sorted((ka / "images").glob("I1_*.png"))[:KARLSRUHE_FRAMES]:
        out.append(Case(f"Karlsruhe-{left.stem[3:]}", left, left.with_name("I2" + left.name[2:]), ka / "calib.txt"))
    return out


# run


def survey_pair(case: Case, out_dir: Path, enhance: str, upscale: str, matcher: str) -> SurveyRow:
    """One pair through `hawkstereo depth`'s library calls, its outputs in ``out_dir``; a refused pair is a row."""
    import numpy as np

    from hawkstereo.calib_formats import load_calibration
    from hawkstereo.errors import HawkStereoError
    from hawkstereo.imageio import read_grey
    from hawkstereo.metrics import finite_median
    from hawkstereo.outputs import DEPTH_FILES, output_set, write_depth_outputs
    from hawkstereo.pipeline import run_pipeline
    from hawkstereo.presets import DEFAULT_PRESET

    try:
        calib = load_calibration(case.calib)
        left, right = read_grey(case.left), read_grey(case.right)
        # as `hawkstereo depth` runs it: the default preset fills what the stage options leave unset
        result = run_pipeline(
            left,
            right,
            calib,
            preset=DEFAULT_PRESET,
            enhance=enhance,
            upscale=upscale,
            matcher=matcher,
            matcher_params={},
            check_rectification=True,
        )
        with output_set(out_dir, legacy_names=DEPTH_FILES) as staging:
            summary = write_depth_outputs(staging, result, left)
    except (HawkStereoError, OSError) as exc:
        click.echo(f"{case.pair}: {exc}", err=True)
        return SurveyRow(case.pair, EXIT_BAD_INPUT)
    return SurveyRow(
        case.pair,
        0,
        summary["points"],
        100 * summary["density"],
        finite_median(result.depth_m),
        float(np.nanpercentile(result.depth_m, 95)),
        1000 * result.timings_s["total"],
    )


# summary (the rows are the summary: one per pair)


def row_dict(row: SurveyRow) -> dict:
    """A row for JSON and the table: a refused pair has only its name and exit code."""
    d = asdict(row)
    return d if row.exit == 0 else {"pair": row.pair, "exit": row.exit}


# report


def markdown(rows: list[SurveyRow], enhance: str, upscale: str, matcher: str) -> str:
    from hawkstereo.report import markdown_table

    return f"`hawkstereo depth --enhance {enhance} --upscale {upscale} --matcher {matcher}`\n\n" + markdown_table(
        [row_dict(r) for r in rows], COLUMNS
    )


def run_benchmark(
    data: Path,
    out: Path,
    enhance: str = "none",
    upscale: str = "none",
    matcher: str = "sgbm",
    cases: list[Case] | None = None,
) -> str:
    from rich.progress import track

    from hawkstereo.report import write_results

    cases = calibrated_pairs(data) if cases is None else cases
    rows = [survey_pair(c, out / c.pair, enhance, upscale, matcher) for c in track(cases, description="depth")]
    md = markdown(rows, enhance, upscale, matcher)
    config = {"data": str(data), "out": str(out), "enhance": enhance, "upscale": upscale, "matcher": matcher}
    write_results(out, "depth_survey", {"config": config, "rows": [row_dict(r) for r in rows]}, md)
    return md


@click.command("depth-survey")
@data_option("shared data folder (its calibrated real pairs)")
@out_option("depth_survey")
@click.option("--enhance", default="none", show_default=True)
@click.option("--upscale", default="none", show_default=True)
@click.option("--matcher", default="sgbm", show_default=True)
def bench_depth_survey_command(data, out, enhance, upscale, matcher):
    """hawkstereo depth on every calibrated real pair (no GT): points, density, median and 95th-percentile depth."""
    click.echo(run_benchmark(data, out, enhance, upscale, matcher))
