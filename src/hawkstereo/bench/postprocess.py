"""The disparity post-processors (none, wls, median, fill) on every GT pair of ../shared/data.

``hawkstereo bench postprocess``: for plain SGBM (enhance none, matcher sgbm) and the ``fast`` and
``hawk`` presets, each post-processor: mean bad-3 (invalid counted as bad), bad-3 on valid pixels,
density, the far field (GT disparity <= 10 px) at common coverage (pixels that all four post-processors
of the same base gave a depth to) and with invalid counted as 100 %, and the wall time per pair (mean
over the pairs, run_pipeline end to end).

Rule (fixed before the run, `RULE`): a post-processor wins only if, for every base, it lowers mean bad-3
by at least 0.5 points without raising the mean far-field error at common coverage by more than 0.05
points nor the far-field error with invalid counted. bad-3 on valid pixels is reported beside it: a
filter that densifies with guesses raises it.

Writes ``bench_postprocess.json`` and ``bench_postprocess.md`` under ``--out``, and the markdown to
``--docs`` (committed: docs/postprocess.md).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import click
import numpy as np

from hawkstereo.bench import data_option, docs_option, out_option

FAR_PX = 10.0  # far field: GT disparity at most this (native px)
BASES = {"sgbm": {"matcher": "sgbm"}, "fast": {"preset": "fast"}, "hawk": {"preset": "hawk"}}
BASELINE = "none"  # the post-processor every other one is judged against
FAR_FIELDS = ("far_rel_err_common", "far_rel_err_all", "far_common_coverage")  # only pairs with a real calibration


@dataclass(frozen=True)
class WinRule:
    """What a post-processor must do on every base, against `BASELINE`, to win (points of %)."""

    min_bad3_drop: float = 0.5
    max_far_common_rise: float = 0.05
    max_far_all_rise: float = 0.0


RULE = WinRule()


@dataclass(frozen=True)
class PairRow:
    pair: str
    base: str
    postprocess: str
    bad3: float
    bad3_valid: float
    density: float
    time_s: float
    post_s: float
    far_rel_err_common: float | None = None
    far_rel_err_all: float | None = None
    far_common_coverage: float | None = None


@dataclass(frozen=True)
class SummaryRow:
    base: str
    postprocess: str
    bad3: float
    bad3_valid: float
    density: float
    far_common: float
    far_all: float
    ms_per_pair: float
    post_ms: float


SUMMARY_COLUMNS = [
    "base",
    "postprocess",
    "bad3",
    "bad3_valid",
    "density",
    "far_common",
    "far_all",
    "ms_per_pair",
    "post_ms",
]
PAIR_COLUMNS = [
    "pair",
    "base",
    "postprocess",
    "bad3",
    "bad3_valid",
    "density",
    "far_rel_err_common",
    "far_rel_err_all",
    "time_s",
]


def row_dict(row: PairRow) -> dict:
    """A row for JSON and tables: the far-field fields only where the pair has them (a real calibration)."""
    return {k: v for k, v in asdict(row).items() if not (k in FAR_FIELDS and v is None)}


# run (the cases are the GT pairs x `BASES` x the post-processors)


def run_pair(pair, postprocessors) -> list[PairRow]:
    """Every base x post-processor on one pair; the far field across the post-processors of each base."""
    from hawkstereo.evaluation import matching_calibration
    from hawkstereo.metrics import disparity_metrics, far_field_common
    from hawkstereo.pipeline import run_pipeline

    calib, real = matching_calibration(pair)
    rows = []
    for base, stages in BASES.items():
        base_rows, disps = {}, {}
        for post in postprocessors:
            t0 = time.perf_counter()
            result = run_pipeline(pair.left, pair.right, calib, postprocess=post, **stages)
            wall = time.perf_counter() - t0
            d = result.disparity.values
            m = disparity_metrics(d, pair.gt)
            base_rows[post] = PairRow(
                pair.name,
                base,
                post,
                m["bad3"],
                m["bad3_valid"],
                m["density"],
                wall,
                result.timings_s.get("postprocess", 0.0),
            )
            if real:
                disps[post] = d
        fair = far_field_common(disps, pair.gt, calib, FAR_PX) if disps else {}
        rows += [PairRow(**{**asdict(r), **fair.get(post, {})}) for post, r in base_rows.items()]
    return rows


# summary


def mean(values) -> float:
    """Mean of the finite values (None and NaN skipped); NaN when there are none."""
    values = [v for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(values)) if values else float("nan")


def summarise(rows: list[PairRow], postprocessors) -> list[SummaryRow]:
    """Per base and post-processor: means over the pairs (times in ms)."""
    out = []
    for base in BASES:
        for post in postprocessors:
            r = [x for x in rows if x.base == base and x.postprocess == post]
            out.append(
                SummaryRow(
                    base,
                    post,
                    mean(x.bad3 for x in r),
                    mean(x.bad3_valid for x in r),
                    mean(x.density for x in r),
                    mean(x.far_rel_err_common for x in r),
                    mean(x.far_rel_err_all for x in r),
                    1000 * mean(x.time_s for x in r),
                    1000 * mean(x.post_s for x in r),
                )
            )
    return out


def wins(summary: list[SummaryRow], rule: WinRule = RULE) -> dict[str, bool]:
    """Each post-processor other than `BASELINE`: whether it meets ``rule`` on every base."""
    by = {(s.base, s.postprocess): s for s in summary}
    bases = list(dict.fromkeys(s.base for s in summary))
    out = {}
    for post in dict.fromkeys(s.postprocess for s in summary if s.postprocess != BASELINE):
        out[post] = all(_beats(by[(b, post)], by[(b, BASELINE)], rule) for b in bases)
    return out


def _beats(s: SummaryRow, none: SummaryRow, rule: WinRule) -> bool:
    return (
        s.bad3 <= none.bad3 - rule.min_bad3_drop
        and s.far_common <= none.far_common + rule.max_far_common_rise
        and s.far_all <= none.far_all + rule.max_far_all_rise
    )


# report


def reading(summary: list[dict]) -> str:
    """The paragraph under the summary table, its numbers taken from the summary rows (sentences about a
    post-processor the run did not have are left out)."""
    by = {(r["base"], r["postprocess"]): r for r in summary}
    bases = list(dict.fromkeys(r["base"] for r in summary))
    posts = {r["postprocess"] for r in summary}
    out = ["Reading the numbers:"]
    if "fill" in posts:
        valid = [by[(b, "none")]["bad3_valid"] for b in bases], [by[(b, "fill")]["bad3_valid"] for b in bases]
        out.append(
            "`fill` keeps every valid pixel's value, so its far_common equals `none`'s by construction (the common "
            "set is `none`'s valid set); its bad-3 gain is density: every filled pixel is a guess (bad-3 on valid "
            f"pixels rises from {min(valid[0]):.1f}-{max(valid[0]):.1f} % to {min(valid[1]):.1f}-{max(valid[1]):.1f} "
            "%), and the uncertainty table was fitted on matched pixels, not filled ones."
        )
    presets = [b for b in bases if b in ("fast", "hawk")]
    if "wls" in posts and presets:
        drop = np.mean([by[(b, "none")]["bad3"] - by[(b, "wls")]["bad3"] for b in presets])
        far = by[(presets[0], "none")]["far_common"], by[(presets[0], "wls")]["far_common"]
        out.append(
            f"`wls` lowers bad-3 on the presets by {drop:.2f} points on average but raises bad-3 on valid pixels "
            f"and far_common ({far[0]:.2f} -> {far[1]:.2f} % for `{presets[0]}`), so it loses."
        )
    if "median" in posts:
        move = max(abs(by[(b, "median")]["bad3"] - by[(b, "none")]["bad3"]) for b in bases)
        out.append(f"`median` moves bad-3 by at most {move:.2f} points.")
    out.append(
        "The shipped default stays `none`: turning `fill` on would change every output of `depth` and `map` (and "
        "the calibrated 2-sigma coverage), which is the lead's decision; `--postprocess fill` gives it to those "
        "who want a dense map."
    )
    return " ".join(out)


def markdown(p: dict) -> str:
    from hawkstereo.report import markdown_table

    won = [k for k, v in p["wins"].items() if v]
    out = [
        "# Disparity post-processing: WLS, median, hole filling",
        "",
        "Generated by `hawkstereo bench postprocess` on every GT pair of ../shared/data "
        f"({', '.join(p['pairs'])}); this shared CPU machine, {p['environment'].get('date_utc', '')}.",
        "",
        "`run_pipeline(..., postprocess=NAME)` / `hawkstereo depth --postprocess NAME` "
        "(`hawkstereo.postprocess.POSTPROCESSORS`), applied to the native disparity after matching and before "
        "the reliability checks (textureless pixels stay invalid), depth and uncertainty:",
        "",
        "- `none`: the matcher's map (default);",
        "- `wls`: `cv2.ximgproc.createDisparityWLSFilter` (lambda 8000, sigma colour 1.5) with the right view's "
        "disparity from `createRightMatcher`; classic OpenCV matchers only (a learned matcher is refused with "
        "one line);",
        "- `median`: 5x5 median over the valid pixels of each window, invalid pixels kept invalid;",
        "- `fill`: row-wise fill as RealSense's hole filling (farthest of the nearest valid left/right neighbours).",
        "",
        "bad3: % of GT pixels off by > 3 px, invalid counted as bad; bad3_valid: the same over valid pixels only; "
        f"far_common: median relative depth error (%) on far pixels (GT disparity <= {p['far_threshold_px']:g} px) "
        "that all four post-processors of the same base gave a depth to; far_all: over all far pixels, invalid = "
        "100 % (far pairs: Motorcycle, ETH3D); ms_per_pair: run_pipeline wall time per pair (mean over the pairs, "
        "their own sizes); post_ms: the post-processing stage alone. Means over the pairs.",
        "",
        markdown_table(p["summary"], SUMMARY_COLUMNS),
        "",
        "Rule (fixed before the run): a post-processor wins only if, for every base, it lowers mean bad-3 by at "
        f"least {RULE.min_bad3_drop:g} points without raising far_common by more than {RULE.max_far_common_rise:g} "
        "points nor far_all.",
        "",
        f"Winners under the rule: {', '.join(won) if won else 'none'}.",
        "",
        reading(p["summary"]),
        "",
        "## Per pair",
        "",
        markdown_table(p["rows"], PAIR_COLUMNS),
        "",
    ]
    return "\n".join(out) + "\n"


def run_benchmark(data: Path, out: Path, docs: Path | None, progress=None) -> str:
    from hawkstereo.datasets import gt_pairs
    from hawkstereo.postprocess import POSTPROCESSORS
    from hawkstereo.report import environment, write_results

    pairs = gt_pairs(data)
    rows = []
    for pair in pairs:
        rows += run_pair(pair, POSTPROCESSORS)
        if progress:
            progress(pair.name)
    summary = summarise(rows, POSTPROCESSORS)
    payload = {
        "environment": environment(),
        "far_threshold_px": FAR_PX,
        "pairs": [p.name for p in pairs],
        "rows": [row_dict(r) for r in rows],
        "summary": [asdict(s) for s in summary],
        "wins": wins(summary),
    }
    md = markdown(payload)
    write_results(out, "bench_postprocess", payload, md)
    if docs:
        Path(docs).write_text(md)
    return md


@click.command("postprocess")
@data_option("shared data folder (its GT pairs)")
@out_option("bench_postprocess")
@docs_option("docs/postprocess.md")
def bench_postprocess_command(data, out, docs):
    """The disparity post-processors (none, wls, median, fill) on SGBM and the fast/hawk presets, every GT pair."""
    click.echo(run_benchmark(data, out, docs, progress=lambda name: click.echo(name, err=True)))
