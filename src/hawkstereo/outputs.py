"""Files a user looks at or feeds to other tools: PFM, PNG previews, 16-bit depth, PLY; and
`output_set`, the one way a command publishes a folder of them (complete or absent)."""

from __future__ import annotations

import glob
import json
import os
import re
import shutil
import tempfile
import uuid
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path

import cv2
import numpy as np

from hawkstereo.errors import HawkStereoError
from hawkstereo.geometry import cloud_ply_bytes
from hawkstereo.imageio import atomic_write_bytes, atomic_write_text, write_bgr, write_image, write_npy, write_pfm

try:  # POSIX; without it (Windows) concurrent runs are not serialised and stale folders stay
    import fcntl
except ImportError:  # pragma: no cover
    fcntl = None

MANIFEST = "manifest.json"
DEPTH_FILES = (
    "disparity.pfm",
    "disparity.png",
    "uncertainty_px.npy",
    "uncertainty_px.png",
    "depth_mm.png",
    "depth.npy",
    "uncertainty_m.npy",
    "uncertainty.png",
    "cloud.ply",
    "summary.json",
)


def colourise(values: np.ndarray, vmax: float | None = None, colormap: int = cv2.COLORMAP_TURBO) -> np.ndarray:
    """RGB preview of a float map; NaN is black. ``vmax`` defaults to the 99th percentile."""
    return cv2.cvtColor(_colour_bgr(values, vmax, colormap), cv2.COLOR_BGR2RGB)


def _colour_bgr(values: np.ndarray, vmax: float | None = None, colormap: int = cv2.COLORMAP_TURBO) -> np.ndarray:
    finite = np.isfinite(values)
    if vmax is None:
        vmax = float(np.percentile(values[finite], 99)) if finite.any() else 1.0
    scaled = np.clip(np.nan_to_num(values, nan=0.0) / max(vmax, 1e-6), 0, 1)
    bgr = cv2.applyColorMap((scaled * 255).astype(np.uint8), colormap)
    # NaN black by a multiply: a boolean-mask assignment over the three channels cost 10 ms a 640x480 frame
    return np.multiply(bgr, finite[..., None], out=bgr, casting="unsafe")


def write_colour_preview(path: Path, values: np.ndarray) -> None:
    """`colourise`'s PNG, encoded from OpenCV's BGR as it comes (no round trip through RGB)."""
    write_bgr(path, _colour_bgr(values))


def error_map(pred: np.ndarray, gt: np.ndarray, max_error_px: float = 4.0) -> np.ndarray:
    """RGB map of |pred - gt|: blue (0) to red (>= max_error_px); no GT black; invalid white."""
    err = np.abs(pred - gt)
    rgb = colourise(
        np.where(np.isfinite(gt), np.nan_to_num(err, nan=max_error_px), np.nan), max_error_px, cv2.COLORMAP_JET
    )
    rgb[np.isfinite(gt) & ~np.isfinite(pred)] = 255
    return rgb


def depth_mm_uint16(depth_m: np.ndarray) -> np.ndarray:
    """Depth as 16-bit millimetres, 0 = invalid or beyond 65.535 m."""
    mm = np.nan_to_num(depth_m * 1000.0, nan=0.0)
    mm[(mm < 0) | (mm > 65535)] = 0
    return np.round(mm).astype(np.uint16)


def depth_limits_mask(depth_m: np.ndarray, min_depth_m: float | None = None, max_depth_m: float | None = None):
    """Pixels whose depth is within [min_depth_m, max_depth_m] (either may be None)."""
    keep = np.isfinite(depth_m)
    with np.errstate(invalid="ignore"):
        if min_depth_m is not None:
            keep &= depth_m >= min_depth_m
        if max_depth_m is not None:
            keep &= depth_m <= max_depth_m
    return keep


def write_depth_outputs(
    out_dir: str | Path,
    result,
    image: np.ndarray,
    max_depth_m: float | None = None,
    min_depth_m: float | None = None,
    max_sigma: tuple[float, bool] | None = None,
    outputs=None,
) -> dict:
    """The files of ``outputs`` (`settings.OUTPUT_KINDS`; None: all of them): disparity (disparity.pfm),
    png (the colour previews disparity.png, uncertainty.png), depth (depth_mm.png + depth.npy), uncertainty
    (uncertainty_m.npy), cloud (cloud.ply).

    A result without a calibration (`disparity_only`) has no depth: its uncertainty is the disparity's,
    uncertainty_px.npy (+ uncertainty_px.png), and depth and cloud are not written.
    ``min_depth_m`` / ``max_depth_m`` apply to every output (a pixel outside is invalid in all of them);
    ``max_sigma`` = (value, relative): the cloud keeps only points whose depth standard deviation is at
    most ``value`` metres (or ``value`` x depth when relative). Write into the staging folder of an
    `output_set`; an empty cloud is written (0 vertices) and the returned ``warnings`` say so.
    """
    from hawkstereo.settings import METRIC_OUTPUTS, OUTPUT_KINDS
    from hawkstereo.types import Disparity

    kinds = set(OUTPUT_KINDS if outputs is None else outputs)
    if result.calib is None:
        kinds -= set(METRIC_OUTPUTS)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    depth_m = result.depth_m
    disparity = result.disparity
    sigma = getattr(result, "depth_sigma_m", None)
    if min_depth_m is not None or max_depth_m is not None:
        keep = depth_limits_mask(depth_m, min_depth_m, max_depth_m)
        depth_m = np.where(keep, depth_m, np.nan).astype(np.float32)
        disparity = Disparity(np.where(keep, disparity.values, np.nan).astype(np.float32), disparity.eta)
        if sigma is not None:
            sigma = np.where(keep, sigma, np.nan).astype(np.float32)
    disp = disparity.values
    files = []

    def written(name, writer, value):
        writer(out / name, value)
        files.append(name)

    if "disparity" in kinds:
        written("disparity.pfm", write_pfm, np.where(np.isfinite(disp), disp, np.inf).astype(np.float32))
    if "png" in kinds:
        written("disparity.png", write_colour_preview, disp)
    if "depth" in kinds:
        written("depth_mm.png", write_image, depth_mm_uint16(depth_m))
        written("depth.npy", write_npy, depth_m)
    summary_extra, cloud_disp = _write_uncertainty(written, kinds, result, disparity, depth_m, sigma, max_sigma)
    warnings = list(getattr(result, "warnings", []))
    points = None
    if "cloud" in kinds:
        ply, points = cloud_ply_bytes(cloud_disp, result.calib, image)
        written("cloud.ply", atomic_write_bytes, ply)
        reason = "" if points else _empty_cloud_reason(result, depth_m, warnings, max_depth_m, min_depth_m, max_sigma)
        if reason:
            warnings.append({"check": "empty-cloud", "message": f"the point cloud is empty (0 points): {reason}"})
    return {
        "points": points,
        "density": result.disparity.density,
        "warnings": warnings,
        "files": files,
        **summary_extra,
    }


def _write_uncertainty(written, kinds, result, disparity, depth_m, sigma, max_sigma):
    """uncertainty_m.npy (+ uncertainty.png) or, without a calibration, uncertainty_px.npy (+ its PNG);
    (summary entries, the disparity the cloud is made of: gated by ``max_sigma``)."""
    from hawkstereo.types import Disparity

    disp = disparity.values
    if result.calib is None:
        sigma_px = getattr(result, "disparity_sigma_px", None)
        if "uncertainty" in kinds and sigma_px is not None:
            sigma_px = np.where(np.isfinite(disp), sigma_px, np.nan).astype(np.float32)
            written("uncertainty_px.npy", write_npy, sigma_px)
            if "png" in kinds:
                written("uncertainty_px.png", write_colour_preview, sigma_px)
        return {}, disparity
    if sigma is None:
        return {}, disparity
    if "uncertainty" in kinds:
        written("uncertainty_m.npy", write_npy, sigma.astype(np.float32))
        if "png" in kinds:
            written("uncertainty.png", write_colour_preview, sigma)
    finite = np.isfinite(sigma)
    extra = {"median_sigma_m": float(np.median(sigma[finite])) if finite.any() else None}
    if max_sigma is None:
        return extra, disparity
    from hawkstereo.uncertainty import sigma_gate

    gate = sigma_gate(depth_m, sigma, *max_sigma)
    extra["max_sigma"] = {"value": max_sigma[0], "relative": max_sigma[1]}
    return extra, Disparity(np.where(gate, disp, np.nan).astype(np.float32), disparity.eta)


def _empty_cloud_reason(result, depth_m, warnings, max_depth_m, min_depth_m, max_sigma) -> str:
    """Why the cloud is empty, or "" when a warning of the pipeline already says why."""
    if result.disparity.density == 0:
        return "" if warnings else "no pixel got a disparity"
    if (
        np.isfinite(result.depth_m).any()
        and (max_depth_m is not None or min_depth_m is not None)
        and not np.isfinite(depth_m).any()
    ):
        return "no point is within --min-depth/--max-depth"
    if np.isfinite(depth_m).any() and max_sigma is not None:
        return "no point is as precise as --max-sigma"
    return "no disparity gives a positive depth (check the calibration's doffs and baseline)"


def disparity_only(result):
    """The result of a pair matched without a calibration (`depth` without --calib): no calibration, no
    depth (NaN), no depth uncertainty; `write_depth_outputs` then writes the disparity and its uncertainty."""
    from dataclasses import replace

    return replace(
        result,
        calib=None,
        depth_m=np.full(result.disparity.shape, np.nan, np.float32),
        depth_sigma_m=None,
    )


def depth_summary(result, written: dict, settings, calibration_file=None) -> dict:
    """The one layout of a pair's summary: `depth`'s summary.json and each `batch` frame's frame.json.

    What was written (points, density, warnings, files), the depth's median, per-stage timings, what the
    pipeline ran (``pipeline``: its stages, disparity and uncertainty sources) and the run record
    (`settings.run_record`: the settings and the calibration's file, format and geometry)."""
    from hawkstereo.metrics import finite_median
    from hawkstereo.settings import run_record
    from hawkstereo.warnlog import logged

    return {
        **written,
        # what the calibration's plausibility check said when it was read (`calib_checks`; issue 20)
        "calibration_warnings": [w for w in logged() if w["check"].startswith("calibration")],
        "median_depth_m": finite_median(result.depth_m),
        "timings_s": result.timings_s,
        "pipeline": result.config,
        **run_record(settings, result.calib, calibration_file),
    }


# ---------------------------------------------------------------- output sets


@contextmanager
def output_set(out_dir: str | Path, legacy_names=()):
    """Publish a folder of outputs whole: readers see the previous set or the new one, never a mix.

    ::

        with output_set("out/pair") as staging:
            write_image(staging / "a.png", ...)      # write every file into ``staging``
        # here out/pair holds exactly what was written, plus manifest.json

    Contract:

    - ``staging`` is a fresh folder beside ``out_dir`` (same file system), ``.<name>.staging-*``.
    - On a clean exit, ``manifest.json`` (every file with its size, the time, ``"complete": true``) is
      written last, then the staging folder is renamed onto ``out_dir``; a previous set there is moved
      aside and deleted. For a moment between the two renames ``out_dir`` is absent, never partial.
    - On an exception (or Ctrl-C) the staging folder is deleted and ``out_dir`` is left as it was.
    - A killed run leaves only its hidden staging folder (and its ``.lock``); the next run into the same
      ``out_dir`` deletes every staging folder whose lock no live process holds.
    - Two runs into one ``out_dir`` each write their own staging folder; the renames are serialised by
      a lock on the parent folder, so the last run to finish wins, whole.
    - An existing ``out_dir`` is replaced only if it is empty, holds a ``manifest.json`` of an earlier
      set, or holds nothing but ``legacy_names`` (sets written before manifests existed); any other
      folder is refused with a `HawkStereoError`, so a mistyped ``--out`` never deletes a user's files.
    """
    out_dir = Path(os.path.abspath(out_dir))
    parent, name = out_dir.parent, out_dir.name
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise HawkStereoError(f"cannot create output folder {parent}: {exc.strerror or exc}") from None
    _check_replaceable(out_dir, legacy_names)
    # Under the folder's lock, so another run's clean-up cannot take this run's new lock file for a dead
    # run's between its creation and its flock (seen as EAGAIN with 8 concurrent runs).
    with _folder_lock(parent):
        _remove_stale(parent, name)
        fd, lock_path = tempfile.mkstemp(dir=parent, prefix=f".{name}.staging-", suffix=".lock")
        if fcntl is not None:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # held while this run lives: not stale
    staging = Path(lock_path[: -len(".lock")])
    try:
        staging.mkdir()
        yield staging
        files = {str(p.relative_to(staging)): p.stat().st_size for p in sorted(staging.rglob("*")) if p.is_file()}
        atomic_write_text(
            staging / MANIFEST,
            json.dumps(
                {
                    "hawkstereo_output_set": 1,
                    "complete": True,
                    "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                    "files": files,
                },
                indent=2,
            )
            + "\n",
        )
        _publish(staging, out_dir, legacy_names)
    finally:
        shutil.rmtree(staging, ignore_errors=True)  # gone already after a successful publish
        os.close(fd)
        try:
            os.unlink(lock_path)
        except FileNotFoundError:
            pass


# mkstemp's names: 8 characters of this alphabet (tempfile._RandomNameSequence)
_RANDOM = "[a-z0-9_]{8}"


def _own_temporary(entry: str, legacy_names) -> bool:
    """A temporary file the tool's own writers leave when killed, of one of ``legacy_names``:
    ``.NAME.XXXXXXXX.tmp`` (`atomic_write_text`), ``.STEM.XXXXXXXX.tmp.SUFFIX`` (`atomic_write_via`) and the
    fixed ``.cloud.tmp.ply`` of old `write_ply`. A user's ``.notes.tmp`` is none of them (issue 20)."""
    for name in legacy_names:
        stem, suffix = os.path.splitext(name)
        patterns = (rf"\.{re.escape(name)}\.{_RANDOM}\.tmp", rf"\.{re.escape(stem)}\.{_RANDOM}\.tmp{re.escape(suffix)}")
        if any(re.fullmatch(p, entry) for p in patterns) or (name == "cloud.ply" and entry == ".cloud.tmp.ply"):
            return True
    return False


def _unrecorded(out_dir: Path) -> list[str]:
    """Files of an output set that its manifest.json does not list (a user's, added later): they would be
    deleted with the set, so the set is not replaced. An unreadable manifest lists nothing."""
    try:
        recorded = set(json.loads((out_dir / MANIFEST).read_text()).get("files", {}))
    except (OSError, ValueError, AttributeError, TypeError):
        recorded = set()
    found = (str(p.relative_to(out_dir)) for p in out_dir.rglob("*") if not p.is_dir() or p.is_symlink())
    return sorted(f for f in found if f != MANIFEST and f not in recorded)


def _check_replaceable(out_dir: Path, legacy_names) -> None:
    """Replace only what the tool wrote: a folder that is empty, a set whose manifest.json lists every
    file in it, or one of only ``legacy_names`` (and their temporary files) from before manifests."""
    if not os.path.lexists(out_dir):
        return
    if not out_dir.is_dir() or out_dir.is_symlink():
        raise HawkStereoError(f"output folder {out_dir} exists and is not a folder; choose another output path")
    entries = [p.name for p in out_dir.iterdir()]
    if not entries:
        return
    if MANIFEST in entries:
        extra = _unrecorded(out_dir)
        if extra:
            raise HawkStereoError(
                f"output folder {out_dir} holds files its manifest.json does not list (e.g. {extra[0]!r}), which "
                "replacing it would delete; move them out or choose another output folder"
            )
        return
    foreign = [e for e in entries if e not in legacy_names and not _own_temporary(e, legacy_names)]
    if foreign:
        raise HawkStereoError(
            f"output folder {out_dir} already holds files hawkstereo did not write (e.g. {sorted(foreign)[0]!r}); "
            "choose a new or empty folder"
        )


def check_replaceable_file(path: str | Path, marker: bytes, what: str) -> None:
    """An output *file* is replaced only when absent or written by the tool (its first 64 kB hold
    ``marker``: ``rms_stereo_px`` of `hawkstereo calibrate`'s YAML, ``RRF`` of a Rerun recording), so a
    mistyped ``--out``/``--rerun`` never overwrites a user's file (issue 20). Call it before the work."""
    path = Path(path)
    if not os.path.lexists(path):
        return
    if not path.is_file() or path.is_symlink():
        raise HawkStereoError(f"{what} {path} exists and is not a plain file; choose another path")
    try:
        with open(path, "rb") as handle:
            head = handle.read(1 << 16)
    except OSError as exc:
        raise HawkStereoError(f"cannot read {path}: {exc.strerror or exc}") from None
    if marker not in head:
        raise HawkStereoError(
            f"{what} {path} already exists and is not one hawkstereo wrote; choose another path or move it away"
        )


BATCH_HEADER = "hawkstereo_batch"  # the first line of a batch folder's manifest.jsonl: whose folder it is


def claim_batch_folder(out_dir: str | Path, source: str, journal: str = "manifest.jsonl") -> Path:
    """Make ``out_dir`` a batch folder of ``source``, or refuse in one line (issue 20).

    A batch writes into a folder that is absent or empty (it then writes the journal's header line, naming
    the source), or that holds a journal of a batch of the same source. A folder with other files (a user's
    ``summary.json``) or the batch of another recording (whose extra frames would stay, unnoted) is refused.
    Journals written before the header existed are accepted when every line is a batch record; their source
    is then the one in ``summary.json``, if any.
    """
    out_dir, source = Path(os.path.abspath(out_dir)), str(Path(source).resolve())
    if os.path.lexists(out_dir) and not out_dir.is_dir():
        raise HawkStereoError(f"output folder {out_dir} exists and is not a folder; choose another output path")
    entries = sorted(p.name for p in out_dir.iterdir()) if out_dir.is_dir() else []
    if entries and journal not in entries:
        raise HawkStereoError(
            f"output folder {out_dir} already holds files hawkstereo batch did not write (e.g. {entries[0]!r}); "
            "choose a new or empty folder"
        )
    if entries:
        recorded = _batch_source(out_dir, journal)
        if recorded != source and recorded is not None:
            raise HawkStereoError(
                f"output folder {out_dir} holds the batch of {recorded}, not of {source}; a batch folder holds "
                "one recording: choose another --out"
            )
    else:
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise HawkStereoError(f"cannot create output folder {out_dir}: {exc.strerror or exc}") from None
        atomic_write_text(out_dir / journal, json.dumps({BATCH_HEADER: 1, "source": source}) + "\n")
    try:
        (out_dir / "frames").mkdir(exist_ok=True)
    except OSError as exc:
        raise HawkStereoError(f"cannot create output folder {out_dir / 'frames'}: {exc.strerror or exc}") from None
    return out_dir


def _batch_source(out_dir: Path, journal: str) -> str | None:
    """The source a batch folder's journal names (None: a journal from before the header, source unknown);
    a file of that name that is no batch journal is refused."""
    from hawkstereo.fields import json_line

    try:
        lines = (out_dir / journal).read_text(errors="replace").splitlines()
    except OSError as exc:
        raise HawkStereoError(f"cannot read {out_dir / journal}: {exc.strerror or exc}") from None
    records = [json_line(line) for line in lines if line.strip()]
    if records and records[0] is not None and BATCH_HEADER in records[0]:
        return str(records[0].get("source"))
    if any(r is not None and not ("index" in r and "settings_hash" in r) for r in records):
        raise HawkStereoError(
            f"{out_dir / journal} is no hawkstereo batch journal; choose a new or empty output folder"
        )
    try:
        return str(json.loads((out_dir / "summary.json").read_text())["source"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


@contextmanager
def _folder_lock(folder: Path):
    """An exclusive flock on the folder itself, for what must not interleave between runs writing there."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        if fcntl is not None:
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def _publish(staging: Path, out_dir: Path, legacy_names) -> None:
    trash = None
    with _folder_lock(out_dir.parent):  # one swap at a time in this folder
        _check_replaceable(out_dir, legacy_names)  # again: another run may have written meanwhile
        if os.path.lexists(out_dir):
            trash = out_dir.with_name(f".{out_dir.name}.old-{uuid.uuid4().hex[:12]}")
            os.rename(out_dir, trash)
        os.rename(staging, out_dir)
    if trash is not None:
        shutil.rmtree(trash, ignore_errors=True)


def _remove_stale(parent: Path, name: str) -> None:
    """Staging folders of dead runs (their lock is free) and previous sets left by a killed swap; only
    names of exactly the form this module makes (uuid hex, mkstemp), never a user's look-alike."""
    for old in parent.glob(f".{glob.escape(name)}.old-*"):
        if re.fullmatch(rf"\.{re.escape(name)}\.old-[0-9a-f]{{12}}", old.name):
            shutil.rmtree(old, ignore_errors=True)
    if fcntl is None:
        return
    for lock in parent.glob(f".{glob.escape(name)}.staging-*.lock"):
        if not re.fullmatch(rf"\.{re.escape(name)}\.staging-{_RANDOM}\.lock", lock.name):
            continue
        try:
            fd = os.open(lock, os.O_RDWR)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue  # a live run holds it
        try:
            shutil.rmtree(str(lock)[: -len(".lock")], ignore_errors=True)
            os.unlink(lock)
        except OSError:
            pass
        finally:
            os.close(fd)
