"""What the pipeline's verify step (`checks.agreement`, `checks.swap_fraction`) sees, and what it costs.

``hawkstereo bench verify`` runs the `fast` preset (SGBM 3-way, verify off) on every real pair of the shared
data (the GT pairs, MiddEval3 Q, the OAK-D pairs, three Karlsruhe frames), each as given and with its views
swapped, and on two noise pairs; then scores each with the two checks at the resolutions compared: the
agreement at full and at half resolution, the swap fraction on copies 320 and 160 px wide. A check can move to
the cheaper form only where its classes stay apart with the rule's threshold between them (docs/verify.md).
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import click
import numpy as np

from hawkstereo.bench import data_option, out_option, table_page, write_page

SWAP_WIDTHS = (320, 160)
KINDS = (
    "real",
    "real, views swapped",
    "real, right view x0.4",
    "real, right view x2.5",
    "mismatched files",
    "out of sync",
    "noise",
)


def real_pairs(data: Path) -> list[tuple[str, np.ndarray, np.ndarray, object]]:
    """(name, left, right, calibration or None) of every real pair: grey uint8."""
    import cv2

    from hawkstereo.bench.cost import oakd_pairs
    from hawkstereo.calib_formats import load_calibration
    from hawkstereo.datasets import dataset_dirs, gt_pairs, load_dataset_dir
    from hawkstereo.imageio import read_grey
    from hawkstereo.sequences import open_sequence

    data = Path(data)
    pairs = [(p.name, p.left, p.right, p.calib) for p in gt_pairs(data)]
    for folder in dataset_dirs(data / "middeval3_trainingQ"):
        p = load_dataset_dir(folder, require_gt=False)
        pairs.append((f"MiddEval3-Q {folder.name}", p.left, p.right, p.calib))
    oakd = data / "oakd_stereodemo" / "stereodemo_calibration.json"
    if oakd.is_file():
        calib = load_calibration(oakd)
        pairs += [(f"OAK-D {n}", read_grey(a), read_grey(b), calib) for n, a, b in oakd_pairs(data)]
    karlsruhe = data / "karlsruhe_2010_03_09_drive_0023"
    if karlsruhe.is_dir():
        seq = open_sequence(karlsruhe)
        for k in (0, len(seq) // 2, len(seq) - 1):
            pairs.append((f"Karlsruhe frame {k}", *seq.read(k), seq.calib))
    grey = lambda v: v if v.ndim == 2 else cv2.cvtColor(v, cv2.COLOR_RGB2GRAY)  # noqa: E731
    return [(n, grey(a), grey(b), c) for n, a, b, c in pairs]


def noise_pairs(shape=(480, 640)) -> list[tuple[str, np.ndarray, np.ndarray, None]]:
    """Two views of unrelated noise, sharp and blurred (blur gives SGBM smooth, dense, wrong maps)."""
    import cv2

    rng = np.random.default_rng(0)
    views = [rng.integers(0, 256, shape, dtype=np.uint8) for _ in range(2)]
    blurred = [cv2.GaussianBlur(v, (0, 0), 3.0) for v in views]
    blurred = [cv2.normalize(v, None, 0, 255, cv2.NORM_MINMAX) for v in blurred]
    return [("noise", *views, None), ("blurred noise", *blurred, None)]


def _timed(fn, repeats: int = 3):
    """(value, median ms) of ``fn()``."""
    times, value = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        value = fn()
        times.append(1000 * (time.perf_counter() - start))
    return value, statistics.median(times)


def score_pair(name: str, kind: str, left, right, calib, preset: str = "fast") -> dict:
    """One pair through ``preset`` without the verify step, then each check in each form, timed (the swap
    check, which does not look at the map, only with `fast`)."""
    from hawkstereo import checks
    from hawkstereo.calib import StereoCalibration
    from hawkstereo.pipeline import run_pipeline
    from hawkstereo.settings import PipelineSettings

    h, w = left.shape
    if calib is None:  # no calibration: the pipeline's default range (width / 8) on a nominal rig
        calib = StereoCalibration(1000.0, 1000.0, (w - 1) / 2, (h - 1) / 2, 0.1, width=w, height=h)
    result = run_pipeline(left, right, calib, PipelineSettings(preset=preset, check_rectification=False), verify=False)
    d = result.disparity.values
    row = {"pair": name, "kind": kind, "preset": preset, "size": f"{w}x{h}", "density": float(np.isfinite(d).mean())}
    for label, half in (("full", False), ("half", True)):
        row[f"agreement_{label}"], row[f"agreement_{label}_ms"] = _timed(
            lambda half=half: checks.agreement(left, right, d, half=half)
        )
    for width in SWAP_WIDTHS if preset == "fast" else ():
        row[f"swap_{width}"], row[f"swap_{width}_ms"] = _timed(
            lambda width=width: checks.swap_fraction(left, right, calib, width)
        )
    return row


def mismatched_pairs(pairs: list, data: Path) -> list[tuple[str, str, np.ndarray, np.ndarray, object]]:
    """(name, kind, left, right, calibration) of views that do not belong together: the left view of one OAK-D
    or MiddEval3 pair with the right view of another of the same size (files paired wrongly), and Karlsruhe
    left views with the right view 1-7 frames later (cameras out of sync while the car drives)."""
    from hawkstereo.sequences import open_sequence

    out = []
    for prefix, steps in (("OAK-D", (1, 5)), ("MiddEval3-Q", (3,))):
        group = [p for p in pairs if p[0].startswith(prefix)]
        for i, (name, left, _, calib) in enumerate(group):
            for step in steps:
                other, _, right, _ = group[(i + step) % len(group)]
                if right.shape == left.shape and other != name:
                    out.append(
                        (f"{name} left + {other.split(' ', 1)[1]} right", "mismatched files", left, right, calib)
                    )
    karlsruhe = Path(data) / "karlsruhe_2010_03_09_drive_0023"
    if karlsruhe.is_dir():
        seq = open_sequence(karlsruhe)
        for k, later in ((0, 1), (10, 1), (0, 3), (7, 3), (0, 7), (7, 7)):
            if k + later < len(seq):
                left, right = seq.read(k)[0], seq.read(k + later)[1]
                out.append((f"Karlsruhe left {k} + right {k + later}", "out of sync", left, right, seq.calib))
    return out


def run_verify(data: Path, learned: bool = False, log=print) -> dict:
    """``learned``: also `best` (HITNet, whose maps are dense on anything) on the real pairs as given and on noise."""
    from hawkstereo.bench.relight import exposure

    rows = []
    pairs = real_pairs(data)
    for name, left, right, calib in pairs:
        for kind, (a, b) in (
            ("real", (left, right)),
            ("real, views swapped", (right, left)),
            ("real, right view x0.4", (left, exposure(right, 0.4))),
            ("real, right view x2.5", (left, exposure(right, 2.5))),
        ):
            rows.append(score_pair(name, kind, a, b, calib))
            log(f"{name} {kind}: {rows[-1]}")
    for name, kind, left, right, calib in mismatched_pairs(pairs, data):
        rows.append(score_pair(name, kind, left, right, calib))
        log(f"{name}: {rows[-1]}")
    for name, left, right, calib in noise_pairs():
        rows.append(score_pair(name, "noise", left, right, calib))
        log(f"{name}: {rows[-1]}")
    for name, left, right, calib in pairs + noise_pairs() if learned else ():
        kind = "noise" if "noise" in name else "real"
        rows.append(score_pair(name, kind, left, right, calib, "best"))
        log(f"{name} best: {rows[-1]}")
    return {"rows": rows, "summary": summarise(rows)}


def _span(values) -> str:
    values = [v for v in values if v is not None and np.isfinite(v)]
    return f"{min(values):.3f}-{max(values):.3f}" if values else "none"


def summarise(rows: list[dict]) -> list[dict]:
    """Per check form: each kind's range of the statistic (None: the check could not tell), median ms."""
    from hawkstereo import checks

    forms = [
        (f"agreement, {lbl} resolution, {preset}", f"agreement_{lbl}", checks.AGREEMENT_MIN_FRACTION, preset)
        for preset in dict.fromkeys(r["preset"] for r in rows)
        for lbl in ("full", "half")
    ]
    forms += [(f"swap fraction, copy {w} px wide", f"swap_{w}", checks.SWAP_MIN_FRACTION, "fast") for w in SWAP_WIDTHS]
    kinds = KINDS
    out = []
    for label, key, threshold, preset in forms:
        mine = [r for r in rows if r["preset"] == preset]
        entry = {"check": label, "threshold": threshold}
        for kind in kinds:
            values = [r[key] for r in mine if r["kind"] == kind]
            entry[kind] = _span(values)
            entry[f"{kind} undecided"] = sum(v is None or not np.isfinite(v) for v in values)
        entry["median_ms"] = statistics.median(r[f"{key}_ms"] for r in mine)
        out.append(entry)
    return out


def verify_markdown(payload: dict, command: str) -> str:
    from hawkstereo import checks
    from hawkstereo.report import markdown_table

    n_real = sum(r["kind"] == "real" and r["preset"] == "fast" for r in payload["rows"])
    learned = any(r["preset"] == "best" for r in payload["rows"])
    intro = (
        f"`{command}`: the `fast` preset without the verify step on {n_real} real pairs of ../shared/data, as given, "
        "with the views swapped, and with the right view exposed 0.4x and 2.5x (clipped); on views that do not "
        "belong together (the left view of one OAK-D or MiddEval3 pair with the right view of another: mismatched "
        "files; Karlsruhe left views with the right view 1-7 frames later: out of sync); and on two noise pairs "
        "(sharp, and blurred with a 3 px Gaussian)"
        + ("; `best` (HITNet) on the pairs as given and the noise" if learned else "")
        + "; each check's statistic in each form (ranges over the "
        "pairs; undecided: the swap check could not tell, too few clearly non-zero disparities) and its median time. "
        "The agreement drops a map below its threshold (the views do not match); the swap check warns that the views "
        "look swapped above its threshold, and that they may not belong together above "
        f"{checks.MISMATCH_MIN_FRACTION:g}. "
        "Times are on the shared 2-core machine, comparable only within this run."
    )
    columns = {
        "check": "check",
        "threshold": "threshold",
        "real": "real pairs",
        "real, views swapped": "swapped",
        "real, views swapped undecided": "swapped undecided",
        "real, right view x0.4": "right x0.4",
        "real, right view x2.5": "right x2.5",
        "mismatched files": "mismatched files",
        "out of sync": "out of sync",
        "noise": "noise",
        "median_ms": "median ms",
    }
    page = table_page("The verify step's checks (`hawkstereo bench verify`)", intro, payload["summary"], columns)
    row_columns = ["pair", "kind", "preset", "size", "density", "agreement_full", "agreement_half"]
    row_columns += [f"swap_{w}" for w in SWAP_WIDTHS]
    return page + "\n## Every pair\n\n" + markdown_table(payload["rows"], row_columns, digits=3)


@click.command("verify")
@out_option("bench_verify", dest="out_dir")
@data_option("the shared data folder (real pairs)")
@click.option("--learned", is_flag=True, help="also the best preset (needs the HITNet model; about 10 s a pair)")
def bench_verify_command(out_dir, data, learned):
    """The verify step's agreement and swap checks on every real pair, swapped and noise (docs/verify.md)."""
    payload = run_verify(data, learned, log=lambda m: click.echo(m, err=True))
    command = f"hawkstereo bench verify --data {data} --out {out_dir}" + (" --learned" if learned else "")
    write_page(out_dir, "verify", payload, verify_markdown(payload, command))
