"""Choose the presets (fast, hawk, best) by measurement on every GT pair of ../shared/data, and calibrate
the per-pixel depth uncertainty on the same pairs, with leave-one-out.

``hawkstereo bench presets``: for every candidate configuration and pair: bad-3 (invalid = bad), density,
the far field (GT disparity <= 10 px) at common coverage (pixels every candidate gave a depth to) and with
invalid counted (100 %), and the time per 640x400 frame (Motorcycle resampled to 640x400, median of
``--repeats`` rounds, each round timing every candidate once, so the ratio to native SGBM 3-way is measured
in the same run).

Rules (fixed before the run, `RULES`, docs/presets.md):

- fast: the quickest candidate among the native classic ones (no upscaling, no learned model) whose mean
  bad-3 is within 1 point of the best of them;
- hawk: no model file needed (classic matchers, bicubic or the shipped HESR); among candidates within
  0.5 bad-3 points of the best such mean bad-3 and at most 3x native SGBM 3-way's time, the lowest mean
  far-field error at common coverage (ties within 0.05 points: the quicker);
- best: any candidate; among those within 1 bad-3 point of the lowest mean bad-3 and at most 20x native
  SGBM 3-way's time (issue 19 item 3's target; none that quick: any within the margin), the lowest mean
  far-field error at common coverage.

The pairs come in two sets, weighted alike: the real GT pairs of ../shared/data, and the rendered orchard
pairs of ``hawkstereo synth orchard`` (``--synthetic``, `hawkstereo.datasets.synthetic_orchard_pairs`, 400p),
the field the presets are for. A candidate's score is the mean of its two set means. Each rule is also
applied with every group held out in turn (a real pair, or one rendered pose in all its lightings, which
share their geometry) and the chosen candidate per fold is reported. The uncertainty table
(``src/hawkstereo/uncertainty_table.json``, written with ``--write-table``) is fitted on all candidates'
pixels of the real pairs; its 2-sigma coverage per preset is reported per
held-out real pair with the table fitted on the other pairs.

Writes ``bench_presets.json`` and ``bench_presets.md`` under ``--out``, and the markdown to ``--docs``
(committed: docs/presets.md, whose hand-written "Reading" section follows the generated part).
"""

from __future__ import annotations

import json
import statistics
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import click
import numpy as np

from hawkstereo.bench import data_option, docs_option, out_option

FAR_PX = 10.0  # far field: GT disparity at most this (native px)
CLASSIC = ("bm", "sgbm", "sgbm-3way")
BASE = {"enhance": "none", "matcher": "sgbm-3way", "upscale": "none"}  # times are ratios to this, same run
FAR_FIELDS = ("far_rel_err_common", "far_rel_err_all", "far_common_coverage")  # only pairs with a real calibration
SAMPLE_STRIDE = 3  # every third valid pixel feeds the uncertainty fit
LR_CHECK = {"lr_check": 1.0}  # the learned matcher with its left-right check (docs/matchers.md)
# --smoke: a test of the benchmark on two pairs and a few candidates
SMOKE_PAIRS = ("Motorcycle-skimage", "Teddy-2003")
SMOKE_CANDIDATES = (
    "none/sgbm",
    "none/sgbm-3way",
    "hehdr/sgbm-3way",
    "hehdr/sgbm-3way/bicubic-fovea10",
    "none/hitnet",
    "hehdr/hitnet+sgbm-3way/bicubic-fovea10",
)


@dataclass(frozen=True)
class Rules:
    """The preset rules' margins: bad-3 and far-field error in points of %, time as a ratio to `BASE`."""

    fast_bad3_margin: float = 1.0
    hawk_bad3_margin: float = 0.5
    hawk_max_ratio: float = 3.0  # issue 19 item 4: `hawk` at most 3x SGBM 3-way
    hawk_far_tie: float = 0.05
    best_bad3_margin: float = 1.0  # issue 19 item 3: at most +1 bad-3 point against today's best ...
    best_max_ratio: float = 20.0  # ... at most 20x native SGBM 3-way per 640x400 frame


RULES = Rules()


@dataclass(frozen=True)
class PairRow:
    pair: str
    candidate: str
    bad3: float
    bad3_valid: float
    density: float
    epe: float
    total_s: float
    fovea_area_fraction: float | None
    far_rel_err_common: float | None = None
    far_rel_err_all: float | None = None
    far_common_coverage: float | None = None


@dataclass(frozen=True)
class CandidateSummary:
    bad3: float
    density: float
    far_common: float
    far_all: float
    time_ms: float
    ratio: float  # time_ms / the base's
    fovea_area_640x400: float | None = None


@dataclass(frozen=True)
class Choice:
    fast: str
    hawk: str
    best: str


@dataclass(frozen=True)
class Fold:
    held_out: str
    fast: str
    hawk: str
    best: str


@dataclass(frozen=True)
class CoverageRow:
    preset: str
    candidate: str
    pair: str
    coverage_loo: float
    coverage_in_sample: float
    pixels: int


def row_dict(row: PairRow) -> dict:
    """A row for JSON and tables: the far-field fields only where the pair has them (a real calibration)."""
    return {k: v for k, v in asdict(row).items() if not (k in FAR_FIELDS and v is None)}


# cases


def candidates() -> dict[str, dict]:
    c = {}
    for e in ("none", "hehdr"):
        for m in CLASSIC:
            c[f"{e}/{m}"] = {"enhance": e, "matcher": m, "upscale": "none"}
    for e in ("none", "hehdr"):
        for u in ("bicubic", "hesr"):
            for f in (6.0, 10.0, 16.0):
                c[f"{e}/sgbm-3way/{u}-fovea{f:g}"] = {"enhance": e, "matcher": "sgbm-3way", "upscale": u, "fovea_px": f}
    c["hehdr/sgbm/bicubic-fovea10"] = {"enhance": "hehdr", "matcher": "sgbm", "upscale": "bicubic", "fovea_px": 10.0}
    # hawk since 2026-12-17: HEHDR only where the views are lit differently (bench adaptive, docs/hehdr.md)
    c["auto/sgbm-3way/bicubic-fovea10"] = {
        "enhance": "auto",
        "matcher": "sgbm-3way",
        "upscale": "bicubic",
        "fovea_px": 10.0,
    }
    for e in ("none", "hehdr"):
        for m in ("hitnet", "hitnet-tiled"):
            c[f"{e}/{m}"] = {"enhance": e, "matcher": m, "upscale": "none"}
            c[f"{e}/{m}+sgbm-3way/bicubic-fovea10"] = {
                "enhance": e,
                "matcher": m,
                "upscale": "bicubic",
                "fovea_px": 10.0,
                "fovea_matcher": "sgbm-3way",
            }
    # best since 2026-12-17: HITNet only on the tiles where SGBM 3-way is unsure (the gate chosen leave-one-out,
    # `bench.presets_learned.gate_choice`, docs/presets_learned.md)
    c["none/hitnet-tiled-gate0.2+sgbm-3way/bicubic-fovea10"] = {
        "enhance": "none",
        "matcher": "hitnet-tiled",
        "upscale": "bicubic",
        "fovea_px": 10.0,
        "fovea_matcher": "sgbm-3way",
        "matcher_params": {"gate": 0.2},
    }
    # the deep fovea by block matching (BM's 15 px window, 31 px on the x2 grid): a scratch run on the GT pairs
    # with a far field and the orchards (2026-12-18) gave a lower far-field error than SGBM 3-way's at 0.77x the time
    c["auto/sgbm-3way+bm/bicubic-fovea10"] = {
        "enhance": "auto",
        "matcher": "sgbm-3way",
        "upscale": "bicubic",
        "fovea_px": 10.0,
        "fovea_matcher": "bm",
    }
    c["none/hitnet-tiled-gate0.2+bm/bicubic-fovea10"] = {
        "enhance": "none",
        "matcher": "hitnet-tiled",
        "upscale": "bicubic",
        "fovea_px": 10.0,
        "fovea_matcher": "bm",
        "matcher_params": {"gate": 0.2},
    }
    c["none/hitnet-tiled-lr1"] = {
        "enhance": "none",
        "matcher": "hitnet-tiled",
        "upscale": "none",
        "matcher_params": LR_CHECK,
    }
    return c


def set_of(pair: str) -> str:
    """Which set a pair belongs to: rendered orchard pairs are named ``<layout and pose>/<lighting>``."""
    return "synthetic" if "/" in pair else "real"


def group_of(pair: str) -> str:
    """What leave-one-out holds out together: a real pair, or one rendered pose in all its lightings."""
    return pair.split("/")[0]


def learned(cfg: dict) -> bool:
    return "hitnet" in cfg["matcher"] or "hitnet" in (cfg.get("fovea_matcher") or "")


def _norm(c: dict) -> tuple:
    fovea = c.get("fovea_px")
    return (
        c.get("enhance") or "none",
        c["matcher"],
        c.get("upscale") if fovea else "none",
        fovea,
        (c.get("fovea_matcher") or c["matcher"]) if fovea else None,
        tuple(sorted((c.get("matcher_params") or {}).items())),
    )


def same_config(a: dict, b: dict) -> bool:
    return _norm(a) == _norm(b)


# run


def samples_of(result, pair, calib, stride: int = SAMPLE_STRIDE) -> dict:
    """Calibration samples of one result: source -> (roughness bin, depth-equivalent error, |error|)."""
    from hawkstereo import uncertainty

    d = result.disparity.values
    ok = np.isfinite(d) & np.isfinite(pair.gt)
    idx = np.flatnonzero(ok.ravel())[::stride]
    bins = uncertainty.bin_index(uncertainty.roughness(d)).ravel()[idx]
    e = uncertainty.depth_error_px(d, pair.gt, calib.doffs).ravel()[idx]
    err = np.abs(d - pair.gt).ravel()[idx]
    src = result.disparity_source.ravel()[idx]
    out = {}
    for k, name in enumerate(result.config["disparity_sources"]):
        m = (src == k) & np.isfinite(e)
        if m.any():
            out[name] = (bins[m], e[m].astype(np.float32), err[m].astype(np.float32))
    return out


def run_pair(pair, cands: dict) -> tuple[list[PairRow], dict]:
    """Every candidate on one pair: its rows (the far field across the candidates) and calibration samples."""
    from hawkstereo.evaluation import matching_calibration
    from hawkstereo.metrics import disparity_metrics, far_field_common
    from hawkstereo.pipeline import run_pipeline

    calib, real = matching_calibration(pair)
    rows, samples, disps = [], {}, {}
    for name, cfg in cands.items():
        result = run_pipeline(pair.left, pair.right, calib, **cfg)
        d = result.disparity.values
        m = disparity_metrics(d, pair.gt)
        rows.append(
            PairRow(
                pair.name,
                name,
                m["bad3"],
                m["bad3_valid"],
                m["density"],
                m["epe"],
                result.timings_s["total"],
                result.config.get("fovea_area_fraction"),
            )
        )
        samples[(name, pair.name)] = samples_of(result, pair, calib)
        if real:
            disps[name] = d
    fair = far_field_common(disps, pair.gt, calib, FAR_PX) if disps else {}
    return [PairRow(**{**asdict(r), **fair.get(r.candidate, {})}) for r in rows], samples


def _network_memo():
    """HITNet answering each distinct window once while one pair's candidates run (the network is deterministic,
    so the rows are the same; only their ``total_s`` is not each candidate's own: timing is `time_candidates`)."""
    from contextlib import nullcontext

    from hawkstereo.bench.presets_learned import one_run_per_window
    from hawkstereo.stereo.learned import default_hitnet_path

    return one_run_per_window() if default_hitnet_path().is_file() else nullcontext()


def time_candidates(cands: dict, repeats: int) -> tuple[dict[str, float], float, dict]:
    """Median ms per 640x400 frame of each candidate and of `BASE`, in rounds of every candidate so drift
    hits all alike; and each candidate's deep-fovea area fraction on that frame."""
    from hawkstereo.datasets import motorcycle_640x400
    from hawkstereo.pipeline import run_pipeline

    left, right, calib = motorcycle_640x400()
    timed = {n: [] for n in cands}
    timed["_base"] = []
    area = {}
    for name, cfg in cands.items():  # warm-up: model sessions, caches
        area[name] = run_pipeline(left, right, calib, **cfg).config.get("fovea_area_fraction")
    for _ in range(repeats):
        for name, cfg in [("_base", BASE), *cands.items()]:
            t0 = time.perf_counter()
            run_pipeline(left, right, calib, **cfg)
            timed[name].append(time.perf_counter() - t0)
    times = {n: 1000 * statistics.median(v) for n, v in timed.items()}
    base_ms = times.pop("_base")
    return times, base_ms, area


# summary


def mean(values) -> float:
    """Mean of the finite values (None and NaN skipped); NaN when there are none."""
    values = [v for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(values)) if values else float("nan")


def set_means(rows, field: str) -> dict[str, float]:
    """Each set's (real, synthetic) mean of ``field`` over its rows."""
    sets = sorted({set_of(r.pair) for r in rows})
    return {s: mean(getattr(r, field) for r in rows if set_of(r.pair) == s) for s in sets}


def set_mean(rows, field: str) -> float:
    """The mean over the sets present of each set's mean of ``field``: the sets weigh alike."""
    return mean(set_means(rows, field).values())


def summarise(
    rows: list[PairRow], names, pairs, times: dict, base_ms: float, area: dict | None = None
) -> dict[str, CandidateSummary]:
    """Per candidate: means over ``pairs`` and its time per 640x400 frame (and the ratio to the base's)."""
    out = {}
    for n in names:
        r = [x for x in rows if x.candidate == n and x.pair in pairs]
        out[n] = CandidateSummary(
            set_mean(r, "bad3"),
            set_mean(r, "density"),
            set_mean(r, "far_rel_err_common"),
            set_mean(r, "far_rel_err_all"),
            times[n],
            times[n] / base_ms,
            None if area is None else area.get(n),
        )
    return out


def choose(summary: dict[str, CandidateSummary], cands: dict, rules: Rules = RULES) -> Choice:
    """The three rules applied to one summary (see the module docstring)."""
    s = summary

    def far(n):  # no far-field pair in the subset: every candidate ties on it
        v = s[n].far_common
        return v if np.isfinite(v) else 0.0

    native_classic = [n for n, c in cands.items() if not learned(c) and c["upscale"] == "none"]
    best_native = min(s[n].bad3 for n in native_classic)
    fast = min(
        (n for n in native_classic if s[n].bad3 <= best_native + rules.fast_bad3_margin), key=lambda n: s[n].time_ms
    )
    classic = [n for n, c in cands.items() if not learned(c)]
    best_classic = min(s[n].bad3 for n in classic)
    ok = [
        n for n in classic if s[n].bad3 <= best_classic + rules.hawk_bad3_margin and s[n].ratio <= rules.hawk_max_ratio
    ]
    low = min(far(n) for n in ok)
    hawk = min((n for n in ok if far(n) <= low + rules.hawk_far_tie), key=lambda n: s[n].time_ms)
    lowest = min(s[n].bad3 for n in s)
    near = [n for n in s if s[n].bad3 <= lowest + rules.best_bad3_margin]
    quick = [n for n in near if s[n].ratio <= rules.best_max_ratio] or near
    best = min(quick, key=lambda n: (far(n), s[n].bad3))
    return Choice(fast, hawk, best)


def leave_one_out(rows: list[PairRow], names, pairs: list[str], times: dict, base_ms: float, cands: dict) -> list[Fold]:
    """The rules applied with each group (`group_of`: a real pair, or one rendered sequence) held out in turn."""
    folds = []
    for held in dict.fromkeys(group_of(p) for p in pairs):
        pick = choose(summarise(rows, names, [p for p in pairs if group_of(p) != held], times, base_ms), cands)
        folds.append(Fold(held, **asdict(pick)))
    return folds


def fold_agreement(folds: list[Fold], chosen: Choice) -> dict[str, int]:
    """Per preset: how many folds pick the candidate chosen on all pairs."""
    return {k: sum(getattr(f, k) == v for f in folds) for k, v in asdict(chosen).items()}


def shipped_presets(cands: dict) -> dict[str, str | None]:
    """The candidate each shipped preset runs (None: not among the candidates)."""
    from hawkstereo.presets import PRESETS

    return {k: next((n for n, c in cands.items() if same_config(c, {**PRESETS[k]})), None) for k in PRESETS}


def coverage(table: dict, samples: dict) -> tuple[float, int]:
    """% of the samples whose depth-equivalent error is within 2 sigma of ``table``; and their number."""
    from hawkstereo import uncertainty

    hit = n = 0
    for name, (bins, e, _) in samples.items():
        entry, _ = uncertainty._entry(table, name)
        sigma = np.asarray(entry["sigma_d_px"], np.float32)[bins]
        hit += int(np.sum(e <= 2 * sigma))
        n += len(e)
    return (100.0 * hit / n if n else float("nan")), n


def uncertainty_fit(samples: dict, chosen: Choice, pairs: list[str]) -> tuple[dict, list[CoverageRow]]:
    """The table fitted on every candidate's pixels, and each preset's coverage per pair, leave-one-out."""
    from hawkstereo import uncertainty

    items = list(samples.items())
    full_table = uncertainty.fit_table([s for _, s in items])
    rows = []
    for preset, cand in asdict(chosen).items():
        for held in pairs:
            table = uncertainty.fit_table([s for (n, p), s in items if p != held])
            loo, n = coverage(table, samples[(cand, held)])
            ins, _ = coverage(full_table, samples[(cand, held)])
            rows.append(CoverageRow(preset, cand, held, loo, ins, n))
    return full_table, rows


# report


def markdown(p: dict) -> str:
    return "\n".join(_md_presets(p) + _md_candidates(p) + _md_sets(p) + _md_pairs(p) + _md_uncertainty(p)) + "\n"


def _md_presets(p: dict) -> list[str]:
    from hawkstereo.presets import PRESETS
    from hawkstereo.report import markdown_table

    chosen = p["chosen"]
    out = [
        "# Presets: what `--preset fast|hawk|best` run, and how they were chosen",
        "",
        f"Generated by `hawkstereo bench presets{' --synthetic DIR' if _synthetic_note(p) else ''} --write-table` "
        "on every GT pair of ../shared/data "
        f"({', '.join(sorted({r['pair'] for r in p['rows'] if set_of(r['pair']) == 'real'}))})"
        + _synthetic_note(p)
        + f"; this 2-core shared machine, {p['environment'].get('date_utc', '')}.",
        "",
        "| preset | enhance | matcher | deep fovea | needs |",
        "|---|---|---|---|---|",
    ]
    for k, c in PRESETS.items():
        fovea = (
            "none"
            if not c["fovea_px"]
            else (f"{c['upscale']} x2 on far tiles, d <= {c['fovea_px']:g} px, {c['fovea_matcher'] or c['matcher']}")
        )
        needs = "the HITNet ONNX model (`HAWKSTEREO_HITNET`)" if "hitnet" in c["matcher"] else "nothing"
        params = ", ".join(f"{n}={v:g}" for n, v in (c.get("matcher_params") or {}).items())
        matcher = f"{c['matcher']} ({params})" if params else c["matcher"]
        out.append(f"| `{k}` | {c['enhance']} | {matcher} | {fovea} | {needs} |")
    r = RULES
    out += [
        "",
        "`hawkstereo depth L R --calib C` with no stage options runs `hawk`: the best classic pipeline, "
        "which needs no model file.",
        "",
        "## Rules (fixed before the run)",
        "",
        f"- **fast**: the quickest native classic candidate (no upscaling, no model) within {r.fast_bad3_margin:g} "
        "bad-3 point of the best of them.",
        f"- **hawk**: no model file; within {r.hawk_bad3_margin:g} bad-3 points of the best classic mean bad-3 and "
        f"at most {r.hawk_max_ratio:g}x native SGBM 3-way's time per 640x400 frame: the lowest mean far-field "
        f"error at common coverage (ties within {r.hawk_far_tie:g} points: the quicker).",
        f"- **best**: any candidate within {r.best_bad3_margin:g} bad-3 point of the lowest mean bad-3 and at most "
        f"{r.best_max_ratio:g}x native SGBM 3-way's time per 640x400 frame (issue 19 item 3's target; when none is "
        "that quick, any within the margin): the lowest mean far-field error at common coverage.",
        "",
        f"Chosen: fast = `{chosen['fast']}`, hawk = `{chosen['hawk']}`, best = `{chosen['best']}`. "
        f"Shipped in `hawkstereo.presets.PRESETS`: {p['shipped_presets']}.",
        "",
        "Leave-one-out (the rule applied with one real pair or one rendered pose held out; folds that "
        "pick the same candidate: "
        + ", ".join(f"{k} {v}/{len(p['folds'])}" for k, v in p["fold_agreement"].items())
        + "):",
        "",
        markdown_table(p["folds"], ["held_out", "fast", "hawk", "best"]),
        "",
    ]
    return out


def _synthetic_note(p: dict) -> str:
    synth = sorted({r["pair"] for r in p["rows"] if set_of(r["pair"]) == "synthetic"})
    if not synth:
        return ""
    return (
        f" and {len(synth)} rendered orchard pairs at 400p ({len({group_of(n) for n in synth})} poses, "
        "`hawkstereo synth orchard`; the two sets weigh alike in every mean)"
    )


def _md_sets(p: dict) -> list[str]:
    from hawkstereo.report import markdown_table

    rows = p.get("set_summary") or []
    if not rows or len(rows[0]) <= 4:
        return []
    cols = list(rows[0])
    return [
        "## Every candidate on each set",
        "",
        "The means each combined score above is made of: the real GT pairs, and the rendered orchard frames.",
        "",
        markdown_table(rows, cols),
        "",
    ]


def _md_candidates(p: dict) -> list[str]:
    from hawkstereo.report import markdown_table

    role = {v: k for k, v in p["chosen"].items()}
    srows = [
        {
            "candidate": n,
            "chosen as": role.get(n, ""),
            "bad3": v["bad3"],
            "density": v["density"],
            "far_common": v["far_common"],
            "far_all": v["far_all"],
            "ms_640x400": v["time_ms"],
            "x_sgbm3way": v["ratio"],
            "sr_area": v.get("fovea_area_640x400"),
        }
        for n, v in p["summary"].items()
    ]
    return [
        "## Every candidate (means over the pairs)",
        "",
        "bad3: % of GT pixels off by > 3 px, invalid counted as bad; density %; far_common: median relative "
        f"depth error (%) on far pixels (GT disparity <= {p['far_threshold_px']:g} px) that every candidate "
        "gave a depth to; far_all: the same over all far pixels with an invalid pixel counted as 100 % (far "
        "pairs: Motorcycle, ETH3D); ms_640x400: median time per 640x400 frame; x_sgbm3way: ratio to native "
        f"SGBM 3-way ({p['base_sgbm3way_ms']:.1f} ms) measured in the same run; sr_area: fraction of the 640x400 "
        "frame the deep fovea super-resolved and matched (its far tiles).",
        "",
        markdown_table(
            srows,
            [
                "candidate",
                "chosen as",
                "bad3",
                "density",
                "far_common",
                "far_all",
                "ms_640x400",
                "x_sgbm3way",
                "sr_area",
            ],
        ),
        "",
    ]


def _md_pairs(p: dict) -> list[str]:
    from hawkstereo.report import markdown_table

    role = {v: k for k, v in p["chosen"].items()}
    keep = set(p["chosen"].values()) | {"none/sgbm", "none/sgbm-3way"}
    prow = [
        {**r, "candidate": r["candidate"] + (f" ({role[r['candidate']]})" if r["candidate"] in role else "")}
        for r in p["rows"]
        if r["candidate"] in keep
    ]
    lrows = [r for r in p["rows"] if "hitnet" in r["candidate"] and r["candidate"].startswith("none/")]
    return [
        "## Per pair (the chosen presets and native SGBM / SGBM 3-way)",
        "",
        "total_s: the pair's run in this benchmark, where HITNet answers each distinct window once per pair, so "
        "a learned candidate run after another with the same windows shows less than its own cost (the cost "
        "per frame is ms_640x400 above).",
        "",
        markdown_table(
            prow,
            [
                "pair",
                "candidate",
                "bad3",
                "bad3_valid",
                "density",
                "far_rel_err_common",
                "far_rel_err_all",
                "far_common_coverage",
                "total_s",
                "fovea_area_fraction",
            ],
        ),
        "",
        "## Learned near + deep fovea far, and tiles at the image's own resolution against squeezing",
        "",
        "HITNet squeezed into its 240x320 input (`hitnet`), the same fused with the SGBM 3-way deep fovea "
        "(`+sgbm-3way/bicubic-fovea10`: the deep value where both say far and agree within 2 px, weight ramped "
        "over fovea +- 2 px), HITNet on overlapping 240x320 tiles at full resolution (`hitnet-tiled`), and the "
        "tiles fused with the deep fovea.",
        "",
        markdown_table(
            lrows, ["pair", "candidate", "bad3", "density", "far_rel_err_common", "far_rel_err_all", "total_s"]
        ),
        "",
    ]


def _md_uncertainty(p: dict) -> list[str]:
    from hawkstereo.report import markdown_table

    out = [
        "## Uncertainty: is the true depth within 2 sigma?",
        "",
        "`PipelineResult.depth_sigma_m` = Z^2 sigma_d / (f B), sigma_d from the pixel's source and the local "
        "roughness of the disparity map (`hawkstereo.uncertainty`). Coverage = % of valid GT pixels with "
        "|Z - Z_gt| <= 2 sigma_Z (exactly: |D - D_gt| D / D_gt <= 2 sigma_d), the table fitted on the other "
        "five pairs (leave-one-out) and on all six (in-sample). Target 90-98 %.",
        "",
        markdown_table(p["coverage"], ["preset", "pair", "coverage_loo", "coverage_in_sample", "pixels"]),
        "",
    ]
    for preset in p["chosen"]:
        vals = [r["coverage_loo"] for r in p["coverage"] if r["preset"] == preset]
        out.append(f"- {preset}: leave-one-out coverage {min(vals):.1f}-{max(vals):.1f} %, mean {np.mean(vals):.1f} %")
    t = p["uncertainty_table"]["sources"]
    bins = len(next(iter(t.values()))["sigma_d_px"])
    out += [
        "",
        "sigma_d (native px) per roughness bin (edges "
        + ", ".join(str(e) for e in p["uncertainty_table"]["roughness_edges_px"])
        + " px):",
        "",
        "| source | " + " | ".join(f"b{i}" for i in range(bins)) + " |",
        "|---|" + "---|" * bins,
    ]
    for name, v in t.items():
        out.append(f"| {name} | " + " | ".join(f"{x:.2f}" for x in v["sigma_d_px"]) + " |")
    return out


def load_pairs(data: Path, synthetic: Path | None, smoke: bool, progress=None) -> list:
    """The real GT pairs, then the rendered orchard frames (none when ``synthetic`` is None or absent)."""
    from hawkstereo.datasets import gt_pairs, synthetic_orchard_pairs

    pairs = gt_pairs(data)
    if smoke:
        return [p for p in pairs if p.name in SMOKE_PAIRS]
    if synthetic is not None and Path(synthetic).is_dir():
        pairs += synthetic_orchard_pairs(synthetic)
    if progress and not any(set_of(p.name) == "synthetic" for p in pairs):
        progress(
            f"no rendered orchard pairs under {synthetic}: the presets are chosen on the real pairs only "
            "(`hawkstereo synth orchard --out DIR` renders them; docs/presets.md)"
        )
    return pairs


SET_FIELDS = (("bad3", "bad3"), ("density", "density"), ("far_rel_err_common", "far_common"))  # row field, column


def set_summaries(rows: list[PairRow], names) -> list[dict]:
    """Per candidate and set: the means the combined score is made of."""
    out = []
    for n in names:
        mine = [x for x in rows if x.candidate == n]
        fields = {label: set_means(mine, f) for f, label in SET_FIELDS}
        row = {"candidate": n}
        for st in fields["bad3"]:
            row.update({f"{st}_{label}": by_set[st] for label, by_set in fields.items()})
        out.append(row)
    return out


def run_benchmark(
    data: Path,
    out: Path,
    docs: Path | None,
    repeats: int = 3,
    write_table: bool = False,
    smoke: bool = False,
    progress=None,
    synthetic: Path | None = None,
) -> str:
    from hawkstereo import uncertainty
    from hawkstereo.report import environment, write_results

    cands = candidates()
    pairs = load_pairs(data, synthetic, smoke, progress)
    if smoke:
        cands = {k: v for k, v in cands.items() if k in SMOKE_CANDIDATES}
    rows, samples = [], {}  # samples[(candidate, pair)] = source -> arrays
    started = time.time()
    for pair in pairs:
        with _network_memo():  # a window HITNet already answered on this pair is not run again
            pair_rows, pair_samples = run_pair(pair, cands)
        rows += pair_rows
        samples.update(pair_samples)
        if progress:
            progress(f"{pair.name}: {time.time() - started:.0f} s")
    times, base_ms, area = time_candidates(cands, repeats)

    names, all_pairs = list(cands), [p.name for p in pairs]
    summary = summarise(rows, names, all_pairs, times, base_ms, area)
    chosen = choose(summary, cands)
    folds = leave_one_out(rows, names, all_pairs, times, base_ms, cands)
    # The shipped uncertainty table stays fitted on the real pairs (the rendered frames' noise is a model's).
    real_pairs = [p for p in all_pairs if set_of(p) == "real"]
    real_samples = {k: v for k, v in samples.items() if set_of(k[1]) == "real"}
    full_table, cov_rows = uncertainty_fit(real_samples, chosen, real_pairs)
    if write_table:
        path = Path(uncertainty.__file__).with_name("uncertainty_table.json")
        path.write_text(json.dumps(full_table, indent=1) + "\n")
        uncertainty.shipped_table.cache_clear()

    payload = {
        "environment": environment(),
        "far_threshold_px": FAR_PX,
        "repeats": repeats,
        "candidates": cands,
        "rows": [row_dict(r) for r in rows],
        "summary": {n: asdict(s) for n, s in summary.items()},
        "time_640x400_ms": times,
        "base_sgbm3way_ms": base_ms,
        "chosen": asdict(chosen),
        "folds": [asdict(f) for f in folds],
        "fold_agreement": fold_agreement(folds, chosen),
        "shipped_presets": shipped_presets(cands),
        "set_summary": set_summaries(rows, names),
        "coverage": [asdict(c) for c in cov_rows],
        "uncertainty_table": full_table,
    }
    md = markdown(payload)
    write_results(out, "bench_presets", payload, md)
    if docs:
        Path(docs).write_text(md)
    return md


@click.command("presets")
@data_option("shared data folder (its GT pairs)")
@click.option("--repeats", type=int, default=3, show_default=True, help="timing rounds per 640x400 frame (median)")
@out_option("bench_presets")
@docs_option("docs/presets.md")
@click.option("--write-table", is_flag=True, help="write src/hawkstereo/uncertainty_table.json")
@click.option("--smoke", is_flag=True, help="two pairs, few candidates (a test of the benchmark)")
@click.option(
    "--learned",
    is_flag=True,
    help="instead: best's tile plans on wide-range pairs, onnxruntime options, INT8, HITNet only where SGBM 3-way "
    "is unsure (bench_presets_learned.json; --docs defaults to docs/presets_learned.md)",
)
@click.option(
    "--synthetic",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("data/synth_orchard"),
    show_default=True,
    help="datasets of `hawkstereo synth orchard` (searched recursively), the second set of pairs",
)
def bench_presets_command(data, repeats, out, docs, write_table, smoke, learned, synthetic):
    """Choose the presets by measurement on every GT pair; calibrate the depth uncertainty, leave-one-out."""
    if learned:
        from hawkstereo.bench import presets_learned

        if docs == Path("docs/presets.md"):
            docs = Path("docs/presets_learned.md")
        progress = lambda line: click.echo(line, err=True)  # noqa: E731
        click.echo(presets_learned.run(data, out, None if smoke else docs, repeats, progress, smoke))
        return
    click.echo(
        run_benchmark(
            data,
            out,
            docs,
            repeats,
            write_table,
            smoke,
            progress=lambda line: click.echo(line, err=True),
            synthetic=synthetic,
        )
    )
