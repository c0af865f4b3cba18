"""The per-call cost of `hawkstereo depth` and `batch` (issue 19 item 4), against plain OpenCV.

``hawkstereo bench cost`` measures, on the OAK-D pairs of ../shared/data/oakd_stereodemo (640x480):

1. **whole process**: a fresh ``python -m hawkstereo.cli depth --preset fast`` (every output, and
   ``--outputs disparity,png``) and ``--preset hawk``, against ``benchmarks/plain_sgbm.py`` (read the pair,
   SGBM 3-way, write a disparity PNG); ``--repeats`` interleaved runs each, medians;
2. **in one process**: the pipeline of `fast` and `hawk` (with and without the rectification check) and the
   rectification check alone, against OpenCV's SGBM 3-way ``compute`` on the same pair, interleaved;
3. **the rectification check's verdicts**: the quick looks (`rectcheck.quick_look`) against the full
   640 px check (``quick=False``, the check of before) on every rectified view of the shared data (the GT
   pairs under the lighting benchmark's 8 changes, MiddEval3 Q and H, OAK-D), each with its right view
   shifted +-2 px and rolled +-1 deg (bad variants of the unchanged and the shadowed views), and the
   unrectified vineyard pairs. Where the quick look is a clear pass it must be the full check's verdict too;
   everywhere else `row_check` runs the full check itself, so its verdict is that check's by construction;
4. **batch**: `run_batch` in-process with `fast` (every output, and ``--outputs disparity``) against the
   pipeline alone (read + `run_pipeline`) on the same frames, frames/s, interleaved;
5. **hawk pair by pair**: `hawk` against SGBM 3-way's compute over the pipeline's own range on every OAK-D pair
   and, with ``--synthetic DIR``, every rendered orchard pair (its cost follows the deep fovea's far area).

Timings on a shared machine drift: each ratio divides medians measured in the same run, and the 1-min load
average is recorded. Writes ``bench_cost.json`` and ``cost.md`` under ``--out`` (committed: docs/).
"""

from __future__ import annotations

import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import click

from hawkstereo.bench import data_option, out_option, synthetic_option

PAIR = "desk"  # the OAK-D pair of the whole-process and in-process rows
PLAIN_SCRIPT = Path(__file__).resolve().parents[3] / "benchmarks" / "plain_sgbm.py"
TARGETS = {"fast_process_vs_plain": 2.0, "hawk_vs_sgbm3way": 3.0, "batch_vs_pipeline": 0.7, "check_share": 0.10}


@dataclass(frozen=True)
class ProcessRow:
    label: str
    seconds: float  # median whole-process wall time
    ratio_to_plain: float


@dataclass(frozen=True)
class StageRow:
    label: str
    ms: float  # median in-process time
    ratio_to_sgbm3way: float


@dataclass(frozen=True)
class BatchRow:
    label: str
    frames_per_s: float
    ratio_to_pipeline: float


# cases


def oakd_pairs(data: Path) -> list[tuple[str, Path, Path]]:
    folder = Path(data) / "oakd_stereodemo"
    lefts = sorted(folder.glob("*_left.png"))
    return [(p.name[: -len("_left.png")], p, p.with_name(p.name.replace("_left", "_right"))) for p in lefts]


def process_commands(left: Path, right: Path, calib: Path, work: Path, ndisp: int) -> dict[str, list[str]]:
    """label -> argv of each whole-process case."""
    depth = [sys.executable, "-m", "hawkstereo.cli", "depth", str(left), str(right), "--calib", str(calib)]
    return {
        "plain OpenCV script (SGBM 3-way, PNG)": [
            sys.executable,
            str(PLAIN_SCRIPT),
            str(left),
            str(right),
            str(work / "plain.png"),
            str(ndisp),
        ],
        "depth --preset fast": [*depth, "--preset", "fast", "--out", str(work / "fast")],
        "depth --preset fast --outputs disparity,png": [
            *depth,
            "--preset",
            "fast",
            "--outputs",
            "disparity,png",
            "--out",
            str(work / "fast_d"),
        ],
        "depth --preset hawk": [*depth, "--preset", "hawk", "--out", str(work / "hawk")],
    }


def rectcheck_views(data: Path):
    """(name, kind, left, right): kind 'rectified', 'shifted' / 'rolled' (bad variants) or 'raw'."""
    import cv2
    import numpy as np

    from hawkstereo.bench.relight import CHANGES, apply_change
    from hawkstereo.datasets import gt_pairs
    from hawkstereo.imageio import read_grey

    def rolled(view, degrees):
        h, w = view.shape
        m = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), degrees, 1.0)
        return cv2.warpAffine(view, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)

    data = Path(data)
    good = []  # (name, left, right, with bad variants)
    for pair in gt_pairs(data):
        for change in CHANGES:
            right = apply_change(pair.right, change, pair=pair.name)
            good.append((f"{pair.name}/{change}", pair.left, right, change in ("none", "shadows")))
    for folder in sorted((data / "middeval3_trainingQ").iterdir()):
        good.append((f"MiddEval3-Q/{folder.name}", read_grey(folder / "im0.png"), read_grey(folder / "im1.png"), True))
    h = data / "middeval3_H" / "Motorcycle"
    good.append(("MiddEval3-H/Motorcycle", read_grey(h / "im0.png"), read_grey(h / "im1.png"), True))
    for name, left, right in oakd_pairs(data):
        good.append((f"OAK-D/{name}", read_grey(left), read_grey(right), True))
    for name, left, right, variants in good:
        yield name, "rectified", left, right
        if variants:
            for dy in (2, -2):
                yield f"{name} shifted {dy:+d} px", "shifted", left, np.roll(right, dy, axis=0)
            for deg in (1.0, -1.0):
                yield f"{name} rolled {deg:+g} deg", "rolled", left, rolled(right, deg)
    for left in sorted((data / "ardvo_vineyard_olive_examples").glob("*_left.jpg")):
        right = left.with_name(left.name.replace("_left", "_right"))
        yield f"vineyard/{left.stem}", "raw", read_grey(left), read_grey(right)


# run


def _median_s(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def process_env(pycache: Path) -> dict[str, str]:
    """The processes' environment: this source tree, and Python's bytecode cached under ``pycache`` (written by
    the warm-up round) as an installed package has it; a ``PYTHONDONTWRITEBYTECODE`` set here would make each
    run compile the package's modules again (0.3-0.4 s of a `depth` call on this machine), which no user pays."""
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2]), "PYTHONPYCACHEPREFIX": str(pycache)}
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def time_processes(commands: dict[str, list[str]], repeats: int, pycache: Path) -> dict[str, float]:
    """Median wall time of each command over ``repeats`` interleaved runs (one warm-up round first)."""
    env = process_env(pycache)
    times: dict[str, list[float]] = {label: [] for label in commands}
    for round_ in range(repeats + 1):
        for label, argv in commands.items():
            start = time.perf_counter()
            subprocess.run(argv, check=True, capture_output=True, env=env)
            if round_:  # the first round warms the file cache
                times[label].append(time.perf_counter() - start)
    return {label: statistics.median(v) for label, v in times.items()}


def baseline_sgbm(left, calib):
    """OpenCV's SGBM 3-way object with the project's defaults over the pipeline's own range (the calibration's,
    else width / 8): what every ratio here divides by (`stereo.classic.create_matcher`)."""
    from hawkstereo.stereo.classic import create_matcher

    return create_matcher("sgbm-3way", left, calib)[0]


def time_stages(left, right, calib, repeats: int) -> dict[str, float]:
    """Median seconds of each in-process case over ``repeats`` interleaved rounds."""
    from hawkstereo.pipeline import run_pipeline
    from hawkstereo.rectcheck import row_check
    from hawkstereo.settings import PipelineSettings

    sgbm = baseline_sgbm(left, calib)

    def pipeline(preset, check):
        settings = PipelineSettings(preset=preset, check_rectification=check)
        return lambda: run_pipeline(left, right, calib, settings)

    cases = {
        "OpenCV SGBM 3-way compute": lambda: sgbm.compute(left, right),
        "fast pipeline, no check (a batch frame)": pipeline("fast", False),
        "fast pipeline with the check (a depth call)": pipeline("fast", True),
        "hawk pipeline, no check": pipeline("hawk", False),
        "rectification check (quick look first)": lambda: row_check(left, right),
        "rectification check, full 640 px (before)": lambda: row_check(left, right, quick=False),
    }
    for fn in cases.values():
        fn()  # warm-up: first calls load code and tables
    times: dict[str, list[float]] = {label: [] for label in cases}
    for _ in range(repeats):
        for label, fn in cases.items():
            times[label].append(_median_s(fn, 1))
    return {label: statistics.median(v) for label, v in times.items()}


def time_hawk_pairs(frames: list[tuple], repeats: int) -> list[dict]:
    """Per frame (set, name, left, right, calibration): `hawk` (check off) against SGBM 3-way's compute over the
    pipeline's own range, medians of ``repeats`` interleaved rounds, and the deep fovea's share of the frame (its
    cost follows the far area, which `desk` alone does not show)."""
    return [_hawk_pair(*frame, repeats) for frame in frames]


def _hawk_pair(group: str, name: str, left, right, calib, repeats: int) -> dict:
    from hawkstereo.pipeline import run_pipeline
    from hawkstereo.settings import PipelineSettings

    settings = PipelineSettings(preset="hawk", check_rectification=False)
    sgbm = baseline_sgbm(left, calib)
    area = run_pipeline(left, right, calib, settings).config["fovea_area_fraction"]  # and the warm-up
    hawk, base = [], []
    for _ in range(repeats):
        base.append(_median_s(lambda: sgbm.compute(left, right), 1))
        hawk.append(_median_s(lambda: run_pipeline(left, right, calib, settings), 1))
    ms, base_ms = 1000 * statistics.median(hawk), 1000 * statistics.median(base)
    return {"set": group, "pair": name, "fovea_area_fraction": float(area), "hawk_ms": ms, "sgbm3way_ms": base_ms}


def hawk_frames(data: Path, synthetic: Path | None, calib) -> list[tuple]:
    """The OAK-D pairs (their calibration) and, with ``synthetic``, the rendered orchard pairs at 400p."""
    from hawkstereo.imageio import read_grey

    frames = [("OAK-D", name, read_grey(a), read_grey(b), calib) for name, a, b in oakd_pairs(data)]
    if synthetic is not None and Path(synthetic).is_dir():
        from hawkstereo.datasets import synthetic_orchard_pairs
        from hawkstereo.evaluation import matching_calibration

        for pair in synthetic_orchard_pairs(synthetic):
            frames.append(("orchard", pair.name, pair.left, pair.right, matching_calibration(pair)[0]))
    return frames


def check_verdicts(data: Path) -> list[dict]:
    """Per view: the quick look's verdict and whether it stands (a clear pass); the full check's verdict where
    the quick look stands (where it does not, `row_check` runs the full check: the same verdict by
    construction) and on every rectified and raw view; and the time of each."""
    from hawkstereo.rectcheck import MAX_FEATURES, MAX_WIDTH, quick_look, row_check_at

    rows = []
    for name, kind, left, right in rectcheck_views(data):
        start = time.perf_counter()
        quick, stands = quick_look(left, right)
        quick_s = time.perf_counter() - start
        row = {"view": name, "kind": kind, "quick": _verdict(quick, left.shape[0]), "quick_stands": stands}
        row["quick_s"] = quick_s
        if row["quick_stands"] or kind in ("rectified", "raw"):
            start = time.perf_counter()
            full = row_check_at(left, right, MAX_WIDTH, MAX_FEATURES)
            row["full_s"] = time.perf_counter() - start
            row["full"] = _verdict(full, left.shape[0])
            row["full_offset_px"] = None if full.offset_px != full.offset_px else round(full.offset_px, 3)
        rows.append(row)
    return rows


def _verdict(check, height: int) -> str:
    from hawkstereo.rectcheck import default_tolerance, refuses

    if not check.judged:
        return "unverified"
    return "refused" if refuses(check, default_tolerance(height)) else "pass"


def make_sequence(root: Path, data: Path) -> Path:
    """The OAK-D pairs as a folder sequence (left/, right/, calib.json), by symbolic links."""
    for name, left, right in oakd_pairs(data):
        for side, path in (("left", left), ("right", right)):
            (root / side).mkdir(parents=True, exist_ok=True)
            (root / side / f"{name}.png").symlink_to(Path(path).resolve())
    shutil.copy(Path(data) / "oakd_stereodemo" / "stereodemo_calibration.json", root / "calib.json")
    return root


def time_batch(source: Path, work: Path, repeats: int) -> dict[str, float]:
    """Frames/s (median of ``repeats`` interleaved rounds) of the pipeline alone and of `run_batch`."""
    from hawkstereo.batch import run_batch
    from hawkstereo.pipeline import run_pipeline
    from hawkstereo.sequences import open_sequence
    from hawkstereo.settings import PipelineSettings, parse_outputs

    settings = PipelineSettings(preset="fast", check_rectification=False)
    seq = open_sequence(source)
    n = len(seq)

    def pipeline_alone():
        for i in range(n):
            left, right = seq.read(i)
            run_pipeline(left, right, seq.calib, **settings.pipeline_kwargs())

    def batch(outputs):
        def run():
            out = Path(tempfile.mkdtemp(dir=work, prefix="batch_"))
            run_batch(source, out / "b", settings, progress=False, outputs=parse_outputs(outputs))
            shutil.rmtree(out, ignore_errors=True)

        return run

    cases = {
        "pipeline alone (read + run_pipeline)": pipeline_alone,
        "batch --preset fast (every output)": batch(None),
        "batch --preset fast --outputs disparity": batch("disparity"),
    }
    pipeline_alone()  # warm-up
    times: dict[str, list[float]] = {label: [] for label in cases}
    for _ in range(repeats):
        for label, fn in cases.items():
            times[label].append(_median_s(fn, 1))
    return {label: n / statistics.median(v) for label, v in times.items()}


# summary


def process_rows(times: dict[str, float]) -> list[ProcessRow]:
    plain = next(v for k, v in times.items() if k.startswith("plain"))
    return [ProcessRow(k, v, v / plain) for k, v in times.items()]


def stage_rows(times: dict[str, float]) -> list[StageRow]:
    base = times["OpenCV SGBM 3-way compute"]
    return [StageRow(k, 1000 * v, v / base) for k, v in times.items()]


def batch_rows(fps: dict[str, float]) -> list[BatchRow]:
    base = fps["pipeline alone (read + run_pipeline)"]
    return [BatchRow(k, v, v / base) for k, v in fps.items()]


def verdict_summary(rows: list[dict]) -> dict:
    """Counts: views by kind, where the quick look stands, disagreements with the full check, verdicts."""
    stands = [r for r in rows if r["quick_stands"]]
    by_kind = {}
    for r in rows:
        by_kind.setdefault(r["kind"], []).append(r)
    final = {}
    for kind, group in by_kind.items():
        verdicts = [r["quick"] if r["quick_stands"] else r.get("full", "to the full check") for r in group]
        final[kind] = {v: verdicts.count(v) for v in sorted(set(verdicts))}
    rectified = by_kind.get("rectified", [])
    return {
        "views": len(rows),
        "by_kind": {k: len(v) for k, v in by_kind.items()},
        "quick_stands": len(stands),
        "quick_stands_rectified": sum(r["quick_stands"] for r in rectified),
        "quick_stands_on_bad_variants": sum(r["quick_stands"] for r in rows if r["kind"] in ("shifted", "rolled")),
        "disagreements": [r["view"] for r in stands if r["full"] != r["quick"]],
        "verdicts": final,
        "rectified_quick_ms_median": 1000 * statistics.median(r["quick_s"] for r in rectified),
        "rectified_full_ms_median": 1000 * statistics.median(r["full_s"] for r in rectified),
    }


def headline(stages: list[StageRow], processes: list[ProcessRow], batches: list[BatchRow]) -> dict:
    """The issue's four targets, each as measured here."""
    s = {r.label: r for r in stages}
    p = {r.label: r for r in processes}
    b = {r.label: r for r in batches}
    check = s["rectification check (quick look first)"].ms
    return {
        "fast_process_vs_plain": p["depth --preset fast"].ratio_to_plain,
        "hawk_vs_sgbm3way": s["hawk pipeline, no check"].ratio_to_sgbm3way,
        "batch_vs_pipeline": b["batch --preset fast (every output)"].ratio_to_pipeline,
        # the check's share of a depth call's fast pipeline (check + the rest)
        "check_share": check / (check + s["fast pipeline, no check (a batch frame)"].ms),
        "check_share_before": s["rectification check, full 640 px (before)"].ms
        / (s["rectification check, full 640 px (before)"].ms + s["fast pipeline, no check (a batch frame)"].ms),
    }


# report

PROCESS_COLUMNS = {"label": "whole process", "seconds": "median s", "ratio_to_plain": "x plain script"}
STAGE_COLUMNS = {"label": "in one process", "ms": "median ms", "ratio_to_sgbm3way": "x SGBM 3-way compute"}
BATCH_COLUMNS = {"label": "frames", "frames_per_s": "frames/s", "ratio_to_pipeline": "x pipeline alone"}


def table(rows, columns: dict) -> str:
    from hawkstereo.report import markdown_table

    return markdown_table([asdict(r) for r in rows], list(columns), list(columns.values()))


HAWK_PAIR_COLUMNS = {
    "set": "set",
    "pair": "pair",
    "fovea_area_fraction": "deep fovea's share of the frame",
    "hawk_ms": "hawk ms",
    "sgbm3way_ms": "SGBM 3-way compute ms",
    "ratio": "x SGBM 3-way",
}


def _hawk_pairs_section(rows: list[dict] | None) -> list[str]:
    if not rows:
        return []
    from hawkstereo.report import markdown_table

    rows = [{"set": "OAK-D", **r, "ratio": r["hawk_ms"] / r["sgbm3way_ms"]} for r in rows]
    sets = {}
    for r in rows:
        sets.setdefault(r["set"], []).append(r["ratio"])
    spread = "; ".join(
        f"{k} ({len(v)} pairs): {statistics.median(v):.2f}x at the median, {min(v):.2f}-{max(v):.2f}x"
        for k, v in sets.items()
    )
    return [
        "## `hawk` pair by pair (median of interleaved rounds)",
        "",
        "Its cost follows the deep fovea's area (the tiles at least half far, docs/fovea_tiles.md), against SGBM "
        f"3-way over the pipeline's own range (the calibration's, else width / 8): {spread}.",
        "",
        markdown_table(rows, list(HAWK_PAIR_COLUMNS), list(HAWK_PAIR_COLUMNS.values()), digits=2),
    ]


def markdown(payload: dict) -> str:
    from hawkstereo.rectcheck import QUICK_WIDTH, TRACK_WIDTH

    h, v, env, load = payload["headline"], payload["verdicts"], payload["environment"], payload["load_average"]
    lines = [
        "# The per-call cost (issue 19 item 4)",
        "",
        f"`hawkstereo bench cost`, OAK-D pair `{payload['pair']}` 640x480 (../shared/data/oakd_stereodemo), "
        f"{env['cpu_count']} CPU cores, 1-min load average {load['before']} before / {load['after']} after "
        f"(a shared machine: ratios of medians measured in the same run).",
        "",
        "| target | measured | goal |",
        "|---|---|---|",
        f"| `depth --preset fast` whole process / plain OpenCV script | {h['fast_process_vs_plain']:.2f}x | "
        f"<= {TARGETS['fast_process_vs_plain']:g}x |",
        f"| `hawk` pipeline / SGBM 3-way, one process | {h['hawk_vs_sgbm3way']:.2f}x | "
        f"<= {TARGETS['hawk_vs_sgbm3way']:g}x |",
        f"| `batch --preset fast` / the pipeline alone, frames/s | {h['batch_vs_pipeline']:.2f}x | "
        f">= {TARGETS['batch_vs_pipeline']:g}x |",
        f"| rectification check's share of a `fast` depth call's pipeline | {100 * h['check_share']:.0f} % "
        f"(before: {100 * h['check_share_before']:.0f} %) | <= {100 * TARGETS['check_share']:.0f} % |",
        "",
        f"## Whole process (median of {payload['repeats']} interleaved runs after a warm-up round)",
        "",
        "Python's bytecode is cached (the warm-up round writes it, as installing the package does), so no run "
        "compiles the package's modules again.",
        "",
        table([ProcessRow(**r) for r in payload["processes"]], PROCESS_COLUMNS),
        f"## In one process (median of {payload['repeats']} interleaved rounds)",
        "",
        table([StageRow(**r) for r in payload["stages"]], STAGE_COLUMNS),
        f"## Batch, the {payload['batch_frames']} OAK-D pairs as a folder sequence "
        f"(median of {payload['batch_repeats']} interleaved rounds)",
        "",
        table([BatchRow(**r) for r in payload["batch"]], BATCH_COLUMNS),
        *_hawk_pairs_section(payload.get("hawk_pairs")),
        "## The rectification check's verdicts",
        "",
        f"{v['views']} views ({', '.join(f'{n} {k}' for k, n in v['by_kind'].items())}). The quick look "
        f"(KLT tracks on views {TRACK_WIDTH} px wide, then SIFT on views {QUICK_WIDTH} px wide) stands on "
        f"{v['quick_stands']} of them ({v['quick_stands_rectified']} of the "
        f"{v['by_kind'].get('rectified', 0)} rectified views, {v['quick_stands_on_bad_variants']} of the shifted "
        f"or rolled ones); where it stands the full check says the same on "
        f"{v['quick_stands'] - len(v['disagreements'])} of {v['quick_stands']}; everywhere else `row_check` runs "
        "the full check, the check of before (the bad variants are not rerun here: tests/test_rectcheck.py "
        "checks that it refuses them). Verdicts: "
        + "; ".join(f"{k}: " + ", ".join(f"{n} {w}" for w, n in c.items()) for k, c in v["verdicts"].items())
        + f". Median time on the rectified views: quick look {v['rectified_quick_ms_median']:.0f} ms, "
        f"full check {v['rectified_full_ms_median']:.0f} ms.",
        "",
    ]
    return "\n".join(lines)


def run_benchmark(data: Path, repeats: int, batch_repeats: int, out: Path, synthetic: Path | None = None) -> str:
    from hawkstereo.calib_formats import load_calibration
    from hawkstereo.imageio import read_grey
    from hawkstereo.report import environment, write_results

    data = Path(data)
    load_before = os.getloadavg()[0]
    calib_path = data / "oakd_stereodemo" / "stereodemo_calibration.json"
    pairs = {name: (left, right) for name, left, right in oakd_pairs(data)}
    left_path, right_path = pairs[PAIR]
    left, right = read_grey(left_path), read_grey(right_path)
    calib = load_calibration(calib_path)
    ndisp = baseline_sgbm(left, calib).getNumDisparities()  # the plain script searches the same range
    work = Path(tempfile.mkdtemp(prefix="bench_cost_"))
    try:
        processes = process_rows(
            time_processes(process_commands(left_path, right_path, calib_path, work, ndisp), repeats, work / "pycache")
        )
        stages = stage_rows(time_stages(left, right, calib, repeats))
        batches = batch_rows(time_batch(make_sequence(work / "seq", data), work, batch_repeats))
        hawk_pairs = time_hawk_pairs(hawk_frames(data, synthetic, calib), repeats)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    verdicts = check_verdicts(data)
    payload = {
        "pair": PAIR,
        "repeats": repeats,
        "batch_repeats": batch_repeats,
        "batch_frames": len(pairs),
        "load_average": {"before": round(load_before, 2), "after": round(os.getloadavg()[0], 2)},
        "targets": TARGETS,
        "headline": headline(stages, processes, batches),
        "processes": [asdict(r) for r in processes],
        "stages": [asdict(r) for r in stages],
        "batch": [asdict(r) for r in batches],
        "hawk_pairs": hawk_pairs,
        "verdicts": verdict_summary(verdicts),
        "verdict_rows": verdicts,
    }
    md = markdown({**payload, "environment": environment()})
    write_results(out, "bench_cost", payload, md)
    (Path(out) / "bench_cost.md").replace(Path(out) / "cost.md")
    return md


@click.command("cost")
@data_option("the shared data folder (OAK-D pairs, the GT pairs, MiddEval3, vineyard)")
@click.option("--repeats", type=int, default=5, show_default=True, help="interleaved runs per case (median)")
@click.option("--batch-repeats", type=int, default=3, show_default=True, help="interleaved batch rounds")
@out_option("bench_cost")
@synthetic_option()
def bench_cost_command(data, repeats, batch_repeats, out, synthetic):
    """The per-call cost: whole process against a plain OpenCV script, pipeline and check against SGBM 3-way,
    batch against the pipeline alone, and the rectification check's verdicts."""
    click.echo(run_benchmark(data, repeats, batch_repeats, out, synthetic))
