"""Score pipeline configurations on ground-truth pairs (the `hawkstereo eval` command)."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from hawkstereo.calib import StereoCalibration
from hawkstereo.datasets import GTPair
from hawkstereo.errors import HawkStereoError
from hawkstereo.imageio import write_image
from hawkstereo.metrics import disparity_metrics, far_field_common, far_field_depth_error
from hawkstereo.outputs import colourise, error_map
from hawkstereo.pipeline import run_pipeline
from hawkstereo.report import markdown_table, write_results

TABLE_COLUMNS = [
    "pair",
    "preset",
    "enhance",
    "upscale",
    "matcher",
    "fovea_px",
    "bad0.5",
    "bad1",
    "bad2",
    "bad3",
    "bad4",
    "bad3_valid",
    "bad3_nonocc",
    "epe",
    "density",
    "accuracy",
    "far_rel_err_median",
    "far_coverage",
    "far_rel_err_common",
    "far_rel_err_all",
    "far_common_coverage",
    "match_s",
]


def configs(
    enhance: list[str], upscale: list[str], matcher: list[str], fovea: list[str] = ("none",), presets: list[str] = ()
) -> list[dict]:
    """The cross product of stage names (a deep fovea only makes sense with an upscaler), then each preset."""
    from hawkstereo.presets import resolve

    out = []
    for p in presets:
        resolve(p)  # an unknown name: one clear error before any pair runs
        out.append({"preset": p})
    for e, u, m, f in itertools.product(enhance, upscale, matcher, fovea):
        fovea_px = None if f in ("none", None) else _positive(f)
        if fovea_px is not None and u == "none":
            continue
        out.append({"enhance": e, "upscale": u, "matcher": m, "fovea_px": fovea_px})
    return out


def _positive(text) -> float:
    try:
        value = float(text)
    except (TypeError, ValueError):
        value = -1.0
    if not (math.isfinite(value) and value > 0):
        raise HawkStereoError(f"fovea threshold must be a positive number of pixels or 'none', got '{text}'")
    return value


def matching_calibration(pair: GTPair) -> tuple[StereoCalibration, bool]:
    """The pair's calibration, or a stand-in (disparity metrics need none) sized to its GT range.

    Where the calibration gives no disparity range (ETH3D), the range is taken from the GT, as
    Middlebury's ``ndisp`` is: otherwise the width/8 default leaves a wide invalid left band.
    """
    max_gt = _gt_max(pair.gt)
    width = pair.left.shape[1]
    if not 0 < max_gt <= width:
        raise HawkStereoError(
            f"{pair.name}: the ground truth's largest disparity is {max_gt:g} px, outside (0, {width}] for "
            f"{width} px wide images; check the GT file and its encoding"
        )
    if pair.calib is not None:
        if pair.calib.max_disparity is None:
            return replace(pair.calib, max_disparity=min(1.1 * max_gt, width)), True
        return pair.calib, True
    h, w = pair.left.shape
    stand_in = StereoCalibration(
        fx=1.0, fy=1.0, cx=w / 2, cy=h / 2, baseline_m=1.0, width=w, height=h, max_disparity=min(1.1 * max_gt, width)
    )
    return stand_in, False


def _evaluate_pair(
    pair: GTPair, config: dict, far_threshold_px: float = 10.0, matcher_params=None, image_dir: Path | None = None
):
    calib, real_calib = matching_calibration(pair)
    if pair.gt.shape != pair.left.shape:
        raise HawkStereoError(
            f"{pair.name}: ground truth is {pair.gt.shape[1]}x{pair.gt.shape[0]} but the images are "
            f"{pair.left.shape[1]}x{pair.left.shape[0]}; use the GT of these images"
        )
    result = run_pipeline(pair.left, pair.right, calib, matcher_params=matcher_params, **config)
    disp = result.disparity.values
    stages = ("preset", "enhance", "upscale", "matcher", "fovea_px")
    row = {"pair": pair.name, **{k: result.config.get(k) for k in stages}, **disparity_metrics(disp, pair.gt)}
    if result.warnings:
        row["warnings"] = [w["message"] for w in result.warnings]
        row["warning_checks"] = [w["check"] for w in result.warnings]  # their kinds, counted by the CLI
    if pair.mask is not None:
        row["bad3_nonocc"] = disparity_metrics(disp, pair.gt, pair.mask)["bad3"]
    if real_calib:
        row.update(far_field_depth_error(disp, pair.gt, calib, far_threshold_px))
    row["match_s"] = result.timings_s.get("match", float("nan"))
    row["timings_s"] = result.timings_s
    if image_dir is not None:
        c = result.config
        preset = f"{c['preset']}_" if c.get("preset") else ""
        fovea = "" if c.get("fovea_px") is None else f"_fovea{c['fovea_px']:g}"
        stem = f"{pair.name}_{preset}{c['enhance']}_{c['upscale']}_{c['matcher']}{fovea}"
        stem = stem.replace(":", "-").replace("/", "-")
        write_image(image_dir / f"{stem}_disparity.png", colourise(disp, vmax=_gt_max(pair.gt)))
        write_image(image_dir / f"{stem}_error.png", error_map(disp, pair.gt))
    return row, (disp if real_calib else None), calib


def _gt_max(gt: np.ndarray) -> float:
    return float(np.nanmax(gt)) if np.isfinite(gt).any() else 1.0


def evaluate(
    pairs, config_list, far_threshold_px=10.0, matcher_params=None, image_dir=None, progress=None, on_error=None
) -> list[dict]:
    """Every pair x config; a failing pair is reported through ``on_error`` and skipped."""
    rows = []
    for pair in pairs:
        pair_rows, disps, calib = [], {}, None
        for config in config_list:
            try:
                row, disp, calib = _evaluate_pair(pair, config, far_threshold_px, matcher_params, image_dir)
                pair_rows.append(row)
                if disp is not None:
                    disps[len(pair_rows) - 1] = disp
            except HawkStereoError as exc:
                if on_error is None:
                    raise
                on_error(f"{pair.name} {config}: {exc}")
            if progress is not None:
                progress()
        if disps:  # far field at common coverage and with invalid counted, across this pair's configs
            fair = far_field_common(disps, pair.gt, calib, far_threshold_px)
            for i, values in fair.items():
                if np.isfinite(values["far_common_coverage"]):
                    pair_rows[i].update(values)
        rows += pair_rows
    return rows


def table(rows: list[dict]) -> str:
    return markdown_table(rows, TABLE_COLUMNS)


def load_pairs(dataset: Path) -> tuple[list[GTPair], list[str]]:
    """The GT pairs of the shared data root, or of a dataset folder / a folder of them; and the load errors."""
    from hawkstereo import datasets

    if (dataset / "middlebury_2b-t").is_dir() or (dataset / "eth3d_two_view").is_dir():
        return datasets.gt_pairs(dataset), []
    pairs, errors = [], []
    dirs = datasets.dataset_dirs(dataset)
    if not dirs:
        raise HawkStereoError(f"{dataset} holds no dataset folder (im0.png, im1.png, calib.txt, disp0*.pfm)")
    for folder in dirs:
        try:
            pairs.append(datasets.load_dataset_dir(folder))
        except HawkStereoError as exc:  # a bad folder is reported, the rest still evaluated
            errors.append(str(exc))
    return pairs, errors


def config_available(config: dict) -> bool:
    """Whether the stages a config names can be loaded here (optional models may be absent)."""
    from hawkstereo.enhance import ENHANCERS
    from hawkstereo.upscale import UPSCALERS

    try:
        ENHANCERS.get(config["enhance"])
        UPSCALERS.get(config["upscale"])
        return True
    except (HawkStereoError, ImportError, AttributeError):
        return False


@dataclass(frozen=True)
class EvaluationRun:
    rows: list[dict]
    markdown: str
    errors: list[str]  # pairs or configs skipped, with the reason


def run_evaluation(
    pairs,
    config_list,
    out_dir: Path,
    far_threshold_px: float,
    matcher_params: dict,
    images: bool,
    stem: str = "eval",
    errors: list[str] | None = None,
    progress: Callable[[], None] | None = None,
) -> EvaluationRun:
    """Every pair x config, scored and written as ``stem.json`` + ``stem.md`` (and PNGs with ``images``).

    ``errors``: earlier skips (folders that did not load), listed with this run's under "Skipped".
    """
    errors = list(errors or [])
    rows = evaluate(
        pairs,
        config_list,
        far_threshold_px,
        matcher_params,
        out_dir / "images" if images else None,
        progress=progress,
        on_error=errors.append,
    )
    md = table(rows)
    if errors:
        md += "\nSkipped:\n" + "".join(f"- {e}\n" for e in errors)
    write_results(
        out_dir,
        stem,
        {"far_threshold_px": far_threshold_px, "matcher_params": matcher_params, "rows": rows, "errors": errors},
        md,
    )
    return EvaluationRun(rows, md, errors)
