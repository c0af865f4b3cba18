"""``hawkstereo batch``: every frame of a recording through the pipeline, resumable, optionally on Dask.

Layout of ``--out DIR``::

    frames/<index>/      write_depth_outputs + frame.json, published whole by `outputs.output_set`
    manifest.jsonl       one JSON line per finished frame: input hash, settings hash, status
    summary.json/.md     version, inputs, settings, counts, failures, throughput

The manifest is appended (and flushed) per frame, so a killed run loses at most the frame in
flight; a restart skips a frame when its input hash and the settings hash match the manifest and
its output folder is complete. Workers get the source path and frame indices, never images: each
opens the recording once (`_worker_sequence`) and the stages' models are cached per process.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
import uuid
from pathlib import Path

import click

from hawkstereo.cluster import close_client, open_client, worker_threads
from hawkstereo.errors import HawkStereoError
from hawkstereo.options import (
    PositiveFloat,
    frames_option,
    outputs_option,
    pipeline_options,
    progress_option,
    scheduler_options,
)
from hawkstereo.settings import PipelineSettings, run_record

MANIFEST = "manifest.jsonl"
_WORKER: dict = {}  # per process: opened sequences keyed by (source, options)


def settings_hash(record: dict) -> str:
    """Hash of what a frame's result depends on: the run record (settings, calibration) and the layout."""
    return hashlib.sha256(json.dumps(record, sort_keys=True, default=str).encode()).hexdigest()[:16]


def frame_digest(seq, index: int) -> str:
    """Hash of a frame's inputs: its two files' bytes, or what the reader says (bag messages, video frames)."""
    if hasattr(seq, "frame_digest"):
        return seq.frame_digest(index)[:16]
    digest = hashlib.sha256()
    for path in (seq.left_paths[index], seq.right_paths[index]):
        try:
            with open(path, "rb") as handle:
                for block in iter(lambda: handle.read(1 << 20), b""):
                    digest.update(block)
        except OSError as exc:
            raise HawkStereoError(f"cannot read frame file {path}: {exc.strerror or exc}") from None
        digest.update(b"|")
    return digest.hexdigest()[:16]


def _worker_sequence(source: str, options: dict, run_id: str):
    """The recording, opened once per worker and run: a later run re-opens it (the files may have changed)
    and the cache keeps only the latest run's, so a long-lived Dask worker does not pile them up."""
    key = (run_id, source, json.dumps(options, sort_keys=True, default=repr))
    if key not in _WORKER:
        from hawkstereo.sequences import open_sequence

        sequence = open_sequence(source, **options)
        _WORKER.clear()
        _WORKER[key] = sequence
    return _WORKER[key]


def frame_dir(out_dir: Path, index: int) -> Path:
    return Path(out_dir) / "frames" / f"{index:06d}"


def process_frame(source: str, options: dict, index: int, out_dir: str, job: dict, expected: dict | None):
    """Run one frame (on whichever worker): a record for the manifest. Never raises: a bad frame is a
    'failed' record, so the batch goes on. Any exception is caught here, not only HawkStereoError,
    because one frame's unexpected failure (a decoder, a matcher) must not end a whole flight.
    ``job``: {"settings": PipelineSettings, "record": the run record, "hash": its hash, "run_id",
    "outputs": the kinds to write or None for all}."""
    found = match_frame(source, options, index, out_dir, job, expected)
    return found() if callable(found) else found


def match_frame(source: str, options: dict, index: int, out_dir: str, job: dict, expected: dict | None):
    """`process_frame` up to the writing: the final record (skipped, failed), or a function that writes the
    frame's outputs and returns its record (so the writing can run on another thread); never raises."""
    start = time.perf_counter()
    record = {"index": index, "settings_hash": job["hash"]}

    def finished(**fields):
        record.update(fields)
        record["seconds"] = round(time.perf_counter() - start, 4)
        return record

    try:
        seq = _worker_sequence(source, options, job["run_id"])
        record["input_hash"] = frame_digest(seq, index)
        record["input"] = [str(seq.left_paths[index]), str(seq.right_paths[index])]
        folder = frame_dir(Path(out_dir), index)
        if (
            expected
            and expected.get("status") == "done"
            and expected.get("input_hash") == record["input_hash"]
            and expected.get("settings_hash") == record["settings_hash"]
            and (folder / "manifest.json").is_file()
        ):
            return {**expected, "status": "skipped"}
        left, result = _match(seq, index, job)
    except Exception as exc:  # noqa: BLE001 - see process_frame
        return finished(status="failed", error=_one_line(exc))

    def write():
        try:
            return finished(**_write(seq, index, folder, job, left, result), status="done")
        except Exception as exc:  # noqa: BLE001 - a failed write fails its frame, not the batch
            return finished(status="failed", error=_one_line(exc))

    return write


def _one_line(exc: Exception) -> str:
    if isinstance(exc, HawkStereoError):
        return " ".join(str(exc).splitlines())  # one line in the summary
    return f"{type(exc).__name__}: {exc}".splitlines()[0]


def _match(seq, index: int, job: dict):
    from hawkstereo.pipeline import run_pipeline

    settings: PipelineSettings = job["settings"]
    left, right = seq.read(index)
    # the rectification was checked once for the recording (`run_batch`), not per frame
    return left, run_pipeline(left, right, seq.calib, **settings.pipeline_kwargs(check_rectification=False))


def _write(seq, index: int, folder: Path, job: dict, left, result) -> dict:
    from hawkstereo.imageio import write_json
    from hawkstereo.outputs import depth_summary, output_set, write_depth_outputs

    settings: PipelineSettings = job["settings"]
    with output_set(folder) as staging:
        limits = settings.output_limits()
        written = write_depth_outputs(staging, result, left, **limits, outputs=job.get("outputs"))
        frame = {"index": index, "t_ns": int(seq.times_ns[index])}
        frame.update(depth_summary(result, written, settings, job["record"]["calibration"]["file"]))
        write_json(staging / "frame.json", frame)
    return {
        "points": written["points"],
        "density": round(float(written["density"]), 4),
        "warnings": [w["message"] for w in written["warnings"]],
        "warning_checks": [w["check"] for w in written["warnings"]],  # their kinds, for the count (issue 20)
    }


WRITE_QUEUE = 2  # frames matched but not yet written: bounds the memory the writer thread can hold


def pipelined_results(args, queue: int = WRITE_QUEUE):
    """Records of `process_frame` in frame order, each frame's outputs written on one writer thread while the
    next frames are matched on this one (at most ``queue`` frames wait to be written)."""
    from collections import deque
    from concurrent.futures import Future, ThreadPoolExecutor

    pending: deque = deque()
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="hawkstereo-writer") as writer:
        for a in args:
            found = match_frame(*a)
            if callable(found):
                pending.append(writer.submit(found))
            else:
                done = Future()
                done.set_result(found)
                pending.append(done)
            while len(pending) > queue or (pending and pending[0].done()):
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()


def read_manifest(out_dir: Path) -> dict[int, dict]:
    """Last record per frame; a line cut short by a kill is ignored (that frame is simply redone)."""
    from hawkstereo.fields import json_line

    records = {}
    path = Path(out_dir) / MANIFEST
    if not path.is_file():
        return records
    for line in path.read_text(errors="replace").splitlines():
        record = json_line(line)  # None for a cut line, NaN / Infinity (that frame is redone)
        if record is not None and isinstance(record.get("index"), int) and not isinstance(record["index"], bool):
            records[record["index"]] = record
    return records


class _Journal:
    """Appends manifest lines; flushed and fsynced so a kill keeps every finished frame's line."""

    def __init__(self, out_dir: Path):
        self.handle = open(Path(out_dir) / MANIFEST, "a")

    def write(self, record: dict) -> None:
        self.handle.write(json.dumps(record, sort_keys=True) + "\n")
        self.handle.flush()
        os.fsync(self.handle.fileno())

    def close(self):
        self.handle.close()


def run_batch(
    source,
    out_dir,
    settings: PipelineSettings,
    options: dict | None = None,
    scheduler: str = "local",
    workers: int | None = None,
    frames: slice | None = None,
    progress: bool = True,
    calibration_file: str | None = None,
    outputs=None,
) -> dict:
    """Process every frame; returns the summary (also written as summary.json and summary.md).
    ``calibration_file``: the spec the frames' calibration came from when it is not the recording's own;
    ``outputs``: the kinds of `settings.OUTPUT_KINDS` to write (None: all). In-process, each frame's files are
    written on a writer thread while the next frame is matched (`pipelined_results`)."""
    from hawkstereo import __version__

    source, out_dir, options = str(source), Path(out_dir), dict(options or {})
    run_id = uuid.uuid4().hex
    seq = _worker_sequence(source, options, run_id)  # in-process runs use this one for every frame
    indices = list(range(len(seq)))[frames or slice(None)]
    if not indices:
        raise HawkStereoError(f"{source}: no frames selected (the recording has {len(seq)})")
    rectification = []
    if settings.check_rectification:  # one calibration for every frame: check it once, on the first
        rectification = seq.check_rectified(indices[0])
    record = {**run_record(settings, seq.calib, calibration_file), "layout": seq.layout}
    if outputs is not None:  # in the settings hash: a frame done with other outputs is redone
        record["outputs"] = sorted(outputs)
    from hawkstereo.outputs import claim_batch_folder

    claim_batch_folder(out_dir, source)  # absent, empty or this source's batch: else one line (issue 20)
    previous = read_manifest(out_dir)
    setup = time.perf_counter()
    client, how = open_client(scheduler, workers)
    job = {"settings": settings, "record": record, "hash": settings_hash(record), "run_id": run_id, "outputs": outputs}
    journal, records = _Journal(out_dir), {}
    try:
        if client is not None:  # every worker opens the recording and loads the stages once, now
            client.run(_prepare_worker, source, options, job, worker_threads(client, scheduler))
        start = time.perf_counter()
        setup = start - setup
        with _progress(progress, len(indices)) as advance:
            args = [(source, options, i, str(out_dir), job, previous.get(i)) for i in indices]
            results = pipelined_results(args) if client is None else _dask_results(client, args)
            for record in results:
                records[record["index"]] = record
                if record["status"] != "skipped":
                    journal.write(record)
                advance(record["status"])
    finally:
        journal.close()
        close_client(client, scheduler)
    wall = time.perf_counter() - start
    summary = _summary(seq, source, out_dir, job, options, records, wall, how, __version__)
    summary["startup_s"] = round(setup, 3)
    summary["rectification_warnings"] = rectification  # the once-per-recording check could not judge
    _write_summary(out_dir, summary)
    return summary


def _dask_results(client, args):
    """Records as frames finish; a frame whose worker died (Dask gave up retrying) is a failed record."""
    from distributed import as_completed

    futures = {client.submit(process_frame, *a, pure=False): a[2] for a in args}
    for future in as_completed(futures):
        try:
            yield future.result()
        except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: that frame failed, not the batch
            yield {
                "index": futures[future],
                "status": "failed",
                "error": f"{type(exc).__name__}: {exc}".splitlines()[0][:300],
            }


def _prepare_worker(source: str, options: dict, job: dict, cv_threads: int | None = None):
    """Open the recording and load the stages before the first frame, so the frames are not slowed by start-up."""
    from hawkstereo import outputs  # noqa: F401 - the writers' code, before the first frame
    from hawkstereo.pipeline import warm_stages

    _worker_sequence(source, options, job["run_id"])
    warm_stages(job["settings"], cv_threads)


class _progress:
    """rich progress bar with ETA on stderr (or nothing)."""

    def __init__(self, show: bool, total: int):
        self.show, self.total = show, total

    def __enter__(self):
        if not self.show:
            return lambda status: None
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        self.bar = Progress(
            TextColumn("batch"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.description}"),
            TimeRemainingColumn(),
            console=Console(stderr=True),
            transient=True,
        )
        self.bar.__enter__()
        task, counts = self.bar.add_task("", total=self.total), {}

        def advance(status):
            counts[status] = counts.get(status, 0) + 1
            self.bar.update(task, advance=1, description=", ".join(f"{v} {k}" for k, v in sorted(counts.items())))

        return advance

    def __exit__(self, *exc):
        if self.show:
            self.bar.__exit__(*exc)


def _summary(seq, source, out_dir, job, options, records, wall, how, version) -> dict:
    rows = [records[i] for i in sorted(records)]
    counts = {s: sum(r["status"] == s for r in rows) for s in ("done", "skipped", "failed")}
    return {
        "hawkstereo_version": version,
        "source": str(Path(source).resolve()),
        "layout": seq.layout,
        "out": str(out_dir.resolve()),
        "options": {k: repr(v) if not isinstance(v, (str, int, float)) else v for k, v in options.items()},
        **job["record"],
        "settings_hash": job["hash"],
        "scheduler": how,
        "frames": len(rows),
        **counts,
        "wall_s": round(wall, 3),
        "frames_per_s": round(counts["done"] / wall, 3) if counts["done"] and wall > 0 else None,
        "sequence_notes": list(seq.notes),
        "failures": [
            {"index": r["index"], "input": r.get("input"), "error": r.get("error")}
            for r in rows
            if r["status"] == "failed"
        ],
        "per_frame": rows,
    }


def _write_summary(out_dir: Path, summary: dict) -> None:
    from hawkstereo.imageio import atomic_write_text, write_json

    write_json(out_dir / "summary.json", summary)
    calibration = summary["calibration"]
    lines = [
        f"# hawkstereo batch: {Path(summary['source']).name}",
        "",
        f"- hawkstereo {summary['hawkstereo_version']}, {summary['scheduler']}",
        f"- source: `{summary['source']}` ({summary['layout']}), calibration `{calibration['file']}` "
        f"({calibration['format']})",
        f"- settings: `{json.dumps(summary['settings'])}`",
        f"- frames: {summary['frames']} ({summary['done']} done, {summary['skipped']} skipped as already "
        f"done, {summary['failed']} failed) in {summary['wall_s']:.1f} s"
        + (f", {summary['frames_per_s']:.2f} frames/s" if summary["frames_per_s"] else ""),
    ]
    lines += [f"- note: {n}" for n in summary["sequence_notes"]]
    if summary["failures"]:
        lines += ["", "| frame | input | error |", "|---|---|---|"]
        lines += [f"| {f['index']} | `{(f['input'] or ['?'])[0]}` | {f['error']} |" for f in summary["failures"]]
    atomic_write_text(out_dir / "summary.md", "\n".join(lines) + "\n")


@click.command("batch")
@click.argument("source", type=click.Path(path_type=Path))
@click.option("--out", "out_dir", required=True, type=click.Path(path_type=Path), help="output folder")
@pipeline_options
@click.option("--calib", "calib_spec", default=None, help="calibration of rectified frames (overrides the source's)")
@click.option("--rectify", "rectify_spec", default=None, help="raw frames: rectify with this calibration first")
@click.option("--left-topic", default=None, help="bags: the left image topic (default: found by name)")
@click.option("--right-topic", default=None, help="bags: the right image topic")
@click.option("--tolerance-ms", type=PositiveFloat(), default=None, help="bags: pairing tolerance of the stamps [5 ms]")
@frames_option
@outputs_option
@scheduler_options
@progress_option
def batch_command(
    source,
    out_dir,
    settings,
    calib_spec,
    rectify_spec,
    left_topic,
    right_topic,
    tolerance_ms,
    frames,
    outputs,
    scheduler,
    workers,
    no_progress,
):
    """Every stereo frame of a folder, bag, video, EuRoC or Karlsruhe sequence; resumable (docs/batch.md).
    Stage options as `depth` (default --preset hawk)."""
    if calib_spec and rectify_spec:
        raise HawkStereoError("give one of --calib (rectified frames) or --rectify (raw frames), not both")
    calib = None
    if calib_spec:
        from hawkstereo.calib_formats import load_calibration

        calib = load_calibration(calib_spec)
    elif rectify_spec:
        from hawkstereo.calib_formats import load_raw_calibration

        calib = load_raw_calibration(rectify_spec)  # the readers rectify with it
    options = {
        "calib": calib,
        "left_topic": left_topic,
        "right_topic": right_topic,
        "tolerance_ns": None if tolerance_ms is None else int(tolerance_ms * 1e6),
    }
    summary = run_batch(
        source,
        out_dir,
        settings,
        {k: v for k, v in options.items() if v is not None},
        scheduler,
        workers,
        frames,
        progress=not no_progress,
        calibration_file=calib_spec or rectify_spec,
        outputs=outputs,
    )
    click.echo(
        f"{out_dir}: {summary['done']} frames done, {summary['skipped']} already done, "
        f"{summary['failed']} failed, {summary['wall_s']:.1f} s ({summary['scheduler']})"
    )
    for note in summary["sequence_notes"]:
        click.echo(f"hawkstereo: note: {note}", err=True)
    from hawkstereo.warnlog import frame_warnings, note

    note(summary["rectification_warnings"] + frame_warnings(summary["per_frame"]), echo="first")  # counted last
    if summary["failed"]:
        first = summary["failures"][0]
        raise HawkStereoError(
            f"{summary['failed']} of {summary['frames']} frames failed (first: frame "
            f"{first['index']}: {first['error']}); see {out_dir / 'summary.md'}"
        )
