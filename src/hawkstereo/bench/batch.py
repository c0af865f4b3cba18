"""Batch throughput: ``hawkstereo batch`` in-process, and on a Dask LocalCluster of 1 and 2 worker processes.

``hawkstereo bench batch`` builds a synthetic 640x400 (OAK-D 400P) folder sequence of textured, shifted
pairs and runs it with SGBM; each setting runs ``--repeats`` times into a fresh output folder and the
median frames/s is reported. The time counts from the first frame submitted to the last written (the
cluster's start-up, about a second, is measured apart). Writes ``bench_batch.json`` and ``bench_batch.md``
under ``--out`` (committed: docs/batch.md, "Throughput").
"""

from __future__ import annotations

import os
import shutil
import statistics
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import click

from hawkstereo.bench import out_option


@dataclass(frozen=True)
class Setting:
    label: str
    scheduler: str  # `run_batch`'s scheduler
    workers: int | None


SETTINGS = (
    Setting("local (in-process)", "local", None),
    Setting("dask, 1 worker", "processes", 1),
    Setting("dask, 2 workers", "processes", 2),
)
BASELINE = "dask, 1 worker"  # speedups are against one worker process


@dataclass(frozen=True)
class Sequence:
    """The synthetic sequence: a blurred noise texture shifted by a constant disparity."""

    width_px: int = 640
    height_px: int = 400
    disparity_px: int = 24
    blur_sigma_px: float = 1.5
    focal_px: float = 450.0
    baseline_m: float = 0.075
    max_disparity_px: int = 64
    seed: int = 0


SEQUENCE = Sequence()


@dataclass(frozen=True)
class Measurement:
    """One setting's repeats: frames/s over the frames' own wall time, and the total including start-up."""

    setting: str
    rates: tuple[float, ...]
    totals_s: tuple[float, ...]


@dataclass(frozen=True)
class BatchRow:
    setting: str
    frames_per_s: float
    total_s: float
    runs: tuple[float, ...]
    speedup_vs_1_worker: float


COLUMNS = {
    "setting": "setting",
    "frames_per_s": "frames/s",
    "speedup_vs_1_worker": "x 1 worker",
    "total_s": "total s (incl. start-up)",
}


# cases


def make_sequence(root: Path, frames: int, spec: Sequence = SEQUENCE) -> Path:
    """``left/``, ``right/`` PNGs and a Middlebury ``calib.txt``: a folder sequence `run_batch` reads."""
    import cv2
    import numpy as np

    from hawkstereo.calib import StereoCalibration, write_middlebury_calib
    from hawkstereo.imageio import write_image

    rng = np.random.default_rng(spec.seed)
    for k in range(frames):
        wide = rng.random((spec.height_px, spec.width_px + spec.disparity_px)).astype(np.float32)
        wide = cv2.GaussianBlur(wide, (0, 0), spec.blur_sigma_px)
        wide = cv2.normalize(wide, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
        write_image(root / "left" / f"{k:05d}.png", wide[:, : spec.width_px])
        write_image(root / "right" / f"{k:05d}.png", wide[:, spec.disparity_px :])
    calib = StereoCalibration(
        spec.focal_px,
        spec.focal_px,
        spec.width_px / 2,
        spec.height_px / 2,
        spec.baseline_m,
        width=spec.width_px,
        height=spec.height_px,
        max_disparity=spec.max_disparity_px,
    )
    write_middlebury_calib(calib, root / "calib.txt")
    return root


def stage_settings(matcher: str):
    """`run_batch`'s settings: only the matcher, no enhancement, upscaling or rectification check."""
    from hawkstereo.settings import PipelineSettings

    return PipelineSettings(preset=None, matcher=matcher, check_rectification=False)


# run


def measure(source: Path, work: Path, setting: Setting, frames: int, repeats: int, matcher: str) -> Measurement:
    from hawkstereo.batch import run_batch
    from hawkstereo.errors import HawkStereoError

    rates, totals = [], []
    for r in range(repeats):
        out = work / f"out_{setting.scheduler}_{setting.workers}_{r}"
        start = time.perf_counter()
        summary = run_batch(
            source, out, stage_settings(matcher), scheduler=setting.scheduler, workers=setting.workers, progress=False
        )
        totals.append(time.perf_counter() - start)
        if summary["done"] != frames:
            raise HawkStereoError(f"{setting.label}: {summary['done']} of {frames} frames done: {summary['failures']}")
        rates.append(frames / summary["wall_s"])
        shutil.rmtree(out)
    return Measurement(setting.label, tuple(rates), tuple(totals))


# summary


def summarise(measurements: list[Measurement], baseline: str = BASELINE) -> list[BatchRow]:
    """Median frames/s and total time per setting, and the speedup over the baseline's median frames/s."""
    medians = {m.setting: statistics.median(m.rates) for m in measurements}
    base = medians[baseline]
    return [
        BatchRow(m.setting, medians[m.setting], statistics.median(m.totals_s), m.rates, medians[m.setting] / base)
        for m in measurements
    ]


# report


def markdown(rows: list[BatchRow], frames: int, matcher: str, repeats: int, env: dict, load: dict) -> str:
    from hawkstereo.report import markdown_table

    return (
        f"Batch throughput, {frames} frames {SEQUENCE.width_px}x{SEQUENCE.height_px}, `{matcher}`, median of "
        f"{repeats} runs, {env['cpu_count']} CPU cores ({env['processor']}, Python {env['python']}), 1-min load "
        f"average {load['before']} before / {load['after']} after:\n\n"
        + markdown_table([asdict(r) for r in rows], list(COLUMNS), list(COLUMNS.values()))
    )


def run_benchmark(frames: int, repeats: int, matcher: str, out: Path) -> str:
    from hawkstereo.report import environment, write_results

    load_before = os.getloadavg()[0]  # other work on the machine skews worker scaling: recorded with the result
    work = Path(tempfile.mkdtemp(prefix="bench_batch_"))
    try:
        source = make_sequence(work / "seq", frames)
        rows = summarise([measure(source, work, s, frames, repeats, matcher) for s in SETTINGS])
    finally:
        shutil.rmtree(work, ignore_errors=True)
    load = {"before": round(load_before, 2), "after": round(os.getloadavg()[0], 2)}
    md = markdown(rows, frames, matcher, repeats, environment(), load)
    payload = {"frames": frames, "matcher": matcher, "load_average": load, "rows": [asdict(r) for r in rows]}
    write_results(out, "bench_batch", payload, md)
    return md


@click.command("batch")
@click.option("--frames", type=int, default=32, show_default=True, help="frames in the synthetic sequence")
@click.option("--repeats", type=int, default=3, show_default=True, help="runs per setting (median reported)")
@click.option("--matcher", default="sgbm", show_default=True)
@out_option("bench_batch")
def bench_batch_command(frames, repeats, matcher, out):
    """hawkstereo batch throughput: in-process, and a Dask LocalCluster of 1 and 2 worker processes."""
    click.echo(run_benchmark(frames, repeats, matcher, out))
