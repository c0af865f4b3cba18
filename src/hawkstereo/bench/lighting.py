"""Lighting benchmark: does an enhancer keep stereo matching stable when the light changes?

``hawkstereo bench lighting`` runs matchers (BM, SGBM, HITNet when its model is found) x
enhancers (none, HE, CLAHE, multi-scale Retinex, hehdr-paper, hehdr) on

- every ground-truth pair of the shared data (`datasets.gt_pairs`), in its own lighting and with
  each seeded lighting change of `hawkstereo.bench.relight` applied to the right view;
- the real exposure change AdirondackE (Adirondack's left view and GT, the right view re-shot);
- MiddEval3 Motorcycle/MotorcycleE and Piano/PianoL (no GT): agreement of the changed pair's
  disparity with the unchanged pair's (same matcher and enhancer), within 3 px, over the pixels
  the unchanged pair has a disparity for; reported as ``bad3`` = 100 - agreement.

Scores: bad-3 (% of GT pixels off by more than 3 px, invalid counted as bad) and the paper's
accuracy = 100 - bad-3. SGBM also runs the ``hehdr`` ablations (each design step switched off
in turn). Search range: the calibration's, else (pairs without calibration) 1.1 x the largest GT
disparity + 1, as Middlebury's ``ndisp`` is set from its GT.

Cases (`build_cases`) -> run (`run_cases`, `run_ablations`: one `Row` per score) -> summary
(`summarise`, `summarise_ablations`, both through `aggregate`; `targets` against `LIMITS`) ->
report (`markdown`, `plot`). Writes ``lighting.json`` (every score, the summary, the targets,
parameters, versions, machine, enhancer timings on a 640x400 image), ``lighting.md`` and
``lighting.png`` under ``--out``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import click
import numpy as np

from hawkstereo.bench import data_option, out_option
from hawkstereo.bench.relight import CHANGES, DEFAULT_SEED, apply_change
from hawkstereo.calib import StereoCalibration
from hawkstereo.calib_formats import load_calibration
from hawkstereo.errors import HawkStereoError
from hawkstereo.imageio import read_grey

ENHANCERS_RUN = ["none", "he", "clahe", "retinex", "hehdr-paper", "hehdr"]
MATCHERS_RUN = ["bm", "sgbm", "hitnet"]
QUICK_CONDITIONS = ["none", "exposure0.4", "exposure2.5", "shadows"]
AGREEMENT_PAIRS = [("Motorcycle", "MotorcycleE"), ("Piano", "PianoL")]
REAL_CHANGE = "real"
REAL_GT_PAIR = "AdirondackE"  # the real exposure change that has GT; its own column in the summary
REAL_CHANGED_GT = {REAL_GT_PAIR}  # gt_pairs names that are a real lighting change
AGREEMENT_PX = 3.0  # no-GT pairs: a disparity agrees with the unchanged pair's within this many px
TIMING_SIZE = (640, 400)  # (w, h) of the enhancer timing image
TIMING_REPS = 21


@dataclass(frozen=True)
class Limits:
    """What hehdr (with SGBM) must reach: beat the better of HE and CLAHE on changed pairs and on
    AdirondackE, lose at most ``fine_delta_max`` bad-3 points against raw on well-lit pairs, and take
    at most ``time_ms_max`` per 640x400 image."""

    fine_delta_max: float = 0.5
    time_ms_max: float = 10.0


LIMITS = Limits()

# hehdr ablations: each row switches off (or swaps) one design step of the final hehdr.
ABLATIONS: dict[str, tuple[str, dict]] = {
    "A paper form (per-image stats)": ("hehdr-paper", {}),
    "A' paper form (shared stats)": ("hehdr-paper", {"stats": "shared"}),
    "B log, 1 Gaussian, full removal, linear": (
        "hehdr",
        dict(clip_match=False, keep_clipped=False, illum="gaussian", alpha=1.0, tone="linear", sd=25.0),
    ),
    "C + guided (edge-preserving) illumination": (
        "hehdr",
        dict(clip_match=False, keep_clipped=False, alpha=1.0, tone="linear", sd=25.0),
    ),
    "D + partial removal alpha=0.5": ("hehdr", dict(clip_match=False, keep_clipped=False, tone="linear", sd=25.0)),
    "E + quantile tone map (normal target)": ("hehdr", dict(clip_match=False, keep_clipped=False)),
    "F + clip matching between the views": ("hehdr", dict(keep_clipped=False)),
    "G + clipped pixels kept flat = hehdr": ("hehdr", {}),
    "G, linear domain (no log)": ("hehdr", dict(domain="linear")),
    "G, Gaussian illumination": ("hehdr", dict(illum="gaussian")),
    "G, uniform tone target (HE-like)": ("hehdr", dict(tone="uniform")),
    "G, no illumination step": ("hehdr", dict(illum="none")),
    "G, alpha=1 (full removal)": ("hehdr", dict(alpha=1.0)),
    "G, alpha=0.3": ("hehdr", dict(alpha=0.3)),
    "G, radius W/4 and alpha=1 (spatial preset)": ("hehdr", dict(radius_frac=0.25, alpha=1.0)),
}


# ---------------------------------------------------------------- cases


@dataclass(frozen=True)
class Case:
    pair: str
    condition: str  # a lighting change, or "real"
    kind: str  # "gt" or "agreement"
    left: np.ndarray
    right: np.ndarray
    calib: StereoCalibration
    gt: np.ndarray | None = None
    ref_left: np.ndarray | None = None  # agreement: the unchanged pair
    ref_right: np.ndarray | None = None


def build_cases(data: Path, conditions: list[str], seed: int = DEFAULT_SEED) -> list[Case]:
    from hawkstereo.datasets import gt_pairs
    from hawkstereo.evaluation import matching_calibration

    cases = []
    for pair in gt_pairs(data):
        calib, _ = matching_calibration(pair)  # the disparity range the foundation's eval uses
        if pair.name in REAL_CHANGED_GT:
            # a real exposure change of a base pair: scored as is, no synthetic change on top
            cases.append(Case(pair.name, REAL_CHANGE, "gt", pair.left, pair.right, calib, pair.gt))
            continue
        for change in conditions:
            right = apply_change(pair.right, change, pair=pair.name, seed=seed)
            cases.append(Case(pair.name, change, "gt", pair.left, right, calib, pair.gt))
    return cases + _agreement_cases(data / "middeval3_trainingQ")


def _agreement_cases(mid: Path) -> list[Case]:
    cases = []
    for base, changed in AGREEMENT_PAIRS:
        b, c = mid / base, mid / changed
        if not all((d / f).is_file() for d in (b, c) for f in ("im0.png", "im1.png", "calib.txt")):
            continue
        cal = load_calibration(c / "calib.txt")
        cases.append(
            Case(
                changed,
                REAL_CHANGE,
                "agreement",
                read_grey(c / "im0.png"),
                read_grey(c / "im1.png"),
                cal,
                ref_left=read_grey(b / "im0.png"),
                ref_right=read_grey(b / "im1.png"),
            )
        )
    return cases


def check_conditions(conditions: Iterable[str]) -> list[str]:
    conditions = list(conditions)
    for c in conditions:
        if c not in CHANGES:
            raise HawkStereoError(f"unknown lighting condition '{c}'; known: {', '.join(CHANGES)}")
    return conditions


# ---------------------------------------------------------------- run


@dataclass(frozen=True)
class Row:
    """One score: a matcher and an enhancer on one case."""

    pair: str
    condition: str
    kind: str
    matcher: str
    enhance: str
    bad3: float
    accuracy: float
    density: float
    epe: float
    ref_density: float | None = None  # agreement rows: % of pixels the unchanged pair has a disparity for


@dataclass(frozen=True)
class AblationRow(Row):
    """One score of an hehdr ablation (SGBM): ``enhance`` with ``params``."""

    variant: str = ""
    params: dict = field(default_factory=dict)


def _scores(pred: np.ndarray, gt: np.ndarray) -> dict:
    from hawkstereo.metrics import disparity_metrics

    m = disparity_metrics(pred, gt)
    return {"bad3": m["bad3"], "accuracy": m["accuracy"], "density": m["density"], "epe": m["epe"]}


def _agreement(pred: np.ndarray, ref: np.ndarray) -> dict:
    known = np.isfinite(ref)
    if not known.any():
        return {"bad3": 100.0, "accuracy": 0.0, "density": 0.0, "epe": float("nan"), "ref_density": 0.0}
    ok = known & np.isfinite(pred) & (np.abs(pred - ref) <= AGREEMENT_PX)
    agree = 100.0 * ok.sum() / known.sum()
    return {
        "bad3": 100.0 - agree,
        "accuracy": agree,
        "density": 100.0 * float((known & np.isfinite(pred)).sum()) / known.sum(),
        "epe": float("nan"),
        "ref_density": 100.0 * known.mean(),
    }


def load_matchers(names: list[str], data: Path) -> tuple[dict, list[str]]:
    from hawkstereo.stereo import MATCHERS
    from hawkstereo.stereo.learned import HITNET_FILE, make_onnx_matcher

    matchers, notes = {}, []
    for name in names:
        if name == "hitnet":
            path = data / "stereo_models" / HITNET_FILE
            if not path.is_file():
                notes.append(f"hitnet skipped: model not found at {path}")
                continue
            matchers[name] = make_onnx_matcher(str(path))
        else:
            matchers[name] = MATCHERS.get(name)
    return matchers, notes


@dataclass(frozen=True)
class TimedMatchers:
    """The matchers by name; each call's seconds are kept per matcher."""

    fns: dict[str, Callable]
    seconds: dict[str, list[float]] = field(default_factory=dict)

    def __call__(self, name: str, left: np.ndarray, right: np.ndarray, calib) -> np.ndarray:
        start = time.perf_counter()
        d = self.fns[name](left, right, calib=calib, eta=1.0, params={})
        self.seconds.setdefault(name, []).append(time.perf_counter() - start)
        return d

    def medians(self) -> dict[str, float]:
        return {m: float(np.median(self.seconds[m])) if self.seconds.get(m) else float("nan") for m in self.fns}


def score_case(case: Case, match: TimedMatchers, matcher: str, enhanced: tuple, ref_enhanced: tuple | None) -> dict:
    """GT scores of the enhanced pair, or (no GT) its agreement with the enhanced unchanged pair."""
    d = match(matcher, *enhanced, case.calib)
    if case.kind == "gt":
        return _scores(d, case.gt)
    return _agreement(d, match(matcher, *ref_enhanced, case.calib))


def _enhanced(fn: Callable, case: Case, **params) -> tuple[tuple, tuple | None]:
    """The case's pair through one enhancer, and (agreement cases) the unchanged pair through it."""
    ref = fn(case.ref_left, case.ref_right, **params) if case.kind == "agreement" else None
    return fn(case.left, case.right, **params), ref


def run_cases(cases: Sequence[Case], enhancers: dict[str, Callable], match: TimedMatchers, progress=None) -> list[Row]:
    start = time.perf_counter()
    rows = []
    for i, case in enumerate(cases):
        for ename, efn in enhancers.items():
            enh, ref = _enhanced(efn, case)
            for mname in match.fns:
                rows.append(
                    Row(case.pair, case.condition, case.kind, mname, ename, **score_case(case, match, mname, enh, ref))
                )
        if progress:
            progress(f"[{i + 1}/{len(cases)}] {case.pair} {case.condition} ({time.perf_counter() - start:.0f} s)")
    return rows


def run_ablations(cases: Sequence[Case], match: TimedMatchers, ablations: dict = ABLATIONS) -> list[AblationRow]:
    from hawkstereo.enhance import ENHANCERS

    rows = []
    for label, (ename, params) in ablations.items():
        fn = ENHANCERS.get(ename)
        for case in cases:
            enh, ref = _enhanced(fn, case, **params)
            rows.append(
                AblationRow(
                    case.pair,
                    case.condition,
                    case.kind,
                    "sgbm",
                    ename,
                    **score_case(case, match, "sgbm", enh, ref),
                    variant=label,
                    params=params,
                )
            )
    return rows


def time_enhancers(names: list[str], left: np.ndarray, right: np.ndarray, reps: int = TIMING_REPS) -> dict:
    """Median time per image (ms) of each enhancer on one pair, in this process; ratio to HE."""
    from hawkstereo.enhance import ENHANCERS

    out = {}
    for name in names:
        fn = ENHANCERS.get(name)
        fn(left, right)  # warm-up (LUTs, imports)
        times = []
        for _ in range(reps):
            start = time.perf_counter()
            fn(left, right)
            times.append(time.perf_counter() - start)
        out[name] = {"ms_per_image": 1000.0 * float(np.median(times)) / 2.0}
    he = out.get("he", {}).get("ms_per_image")
    for name in out:
        out[name]["ratio_to_he"] = out[name]["ms_per_image"] / he if he else float("nan")
    return out


def _timing_pair(data: Path) -> tuple[np.ndarray, np.ndarray, str]:
    import cv2

    b = data / "middlebury_2b-t"
    if (b / "Adirondack_left.png").is_file():
        left, right, src = read_grey(b / "Adirondack_left.png"), read_grey(b / "Adirondack_right.png"), "Adirondack"
    else:
        from skimage import data as skdata

        from hawkstereo.imageio import to_grey

        left_rgb, right_rgb, _ = skdata.stereo_motorcycle()
        left, right, src = to_grey(left_rgb), to_grey(right_rgb), "skimage Motorcycle"
    return (
        cv2.resize(left, TIMING_SIZE, interpolation=cv2.INTER_AREA),
        cv2.resize(right, TIMING_SIZE, interpolation=cv2.INTER_AREA),
        f"{src} resized to {TIMING_SIZE[0]}x{TIMING_SIZE[1]}",
    )


def run_benchmark(
    data: Path,
    out: Path,
    *,
    quick: bool = False,
    matchers: list[str] | None = None,
    conditions: list[str] | None = None,
    ablations: bool = True,
    seed: int = DEFAULT_SEED,
    progress=None,
) -> dict:
    from hawkstereo.enhance import ENHANCERS

    data, out = Path(data), Path(out)
    if not data.is_dir():
        raise HawkStereoError(f"data folder not found: {data}; pass --data /path/to/shared/data")
    conditions = check_conditions(conditions or (QUICK_CONDITIONS if quick else list(CHANGES)))
    t_start = time.perf_counter()
    cases = build_cases(data, conditions, seed)
    if not cases:
        raise HawkStereoError(f"no stereo pairs found under {data}")
    match_fns, notes = load_matchers(list(matchers or MATCHERS_RUN), data)
    match = TimedMatchers(match_fns)
    rows = run_cases(cases, {name: ENHANCERS.get(name) for name in ENHANCERS_RUN}, match, progress)
    ablation_rows = []
    if ablations and "sgbm" in match_fns and not quick:
        ablation_rows = run_ablations(cases, match)
        if progress:
            progress(f"ablations done ({time.perf_counter() - t_start:.0f} s)")
    tl, tr, tsrc = _timing_pair(data)
    timing = time_enhancers(ENHANCERS_RUN, tl, tr)
    payload = build_payload(
        rows,
        ablation_rows,
        timing,
        data=data,
        quick=quick,
        seed=seed,
        conditions=conditions,
        matchers=list(match_fns),
        notes=notes,
        timing_image=tsrc,
        matcher_s=match.medians(),
        wall_s=time.perf_counter() - t_start,
    )
    report(payload, out)
    return payload


def _parameters() -> dict:
    import dataclasses
    import inspect

    from hawkstereo.bench.relight import __doc__ as relight_doc
    from hawkstereo.enhance import hehdr as hh
    from hawkstereo.enhance import retinex

    def defaults(fn):
        return {
            k: v.default
            for k, v in inspect.signature(fn).parameters.items()
            if v.default is not inspect.Parameter.empty
        }

    return {
        "hehdr": dataclasses.asdict(hh.HehdrParams()),
        "hehdr-paper": defaults(hh.hehdr_paper),
        "retinex": defaults(retinex.msr),
        "clahe": {"clip_limit": 2.0, "tiles": 8},
        "matchers": "registry defaults (hawkstereo params)",
        "search_range": "calibration max_disparity, else 1.1 x max GT + 1",
        "lighting_changes": (relight_doc or "").strip(),
        "agreement": f"within {AGREEMENT_PX:g} px of the unchanged pair (same matcher and enhancer), "
        "over its valid pixels",
        "limits": asdict(LIMITS),
    }


# ---------------------------------------------------------------- summary


@dataclass(frozen=True)
class Aggregate:
    """Mean bad-3 of one group of rows (one matcher and enhancer, or one ablation)."""

    fine_mean: float  # GT pairs in their own lighting
    fine_delta_vs_raw: float  # mean over those pairs of (bad-3 - raw's bad-3 on the same pair)
    fine_worst_delta_vs_raw: float
    changed_mean: float  # GT pairs under a seeded lighting change
    per_condition: dict[str, float]
    AdirondackE: float  # the pair REAL_GT_PAIR; named as its JSON key
    agreement_bad3_mean: float  # no-GT pairs: 100 - agreement with the unchanged pair
    n_fine: int
    n_changed: int


def _mean(values) -> float:
    values = [v for v in values if v is not None and not math.isnan(v)]
    return float(np.mean(values)) if values else float("nan")


def raw_fine_bad3(rows: Iterable[Row], matcher: str) -> dict[str, float]:
    """Per pair, the matcher's bad-3 without enhancement in the pair's own lighting: what 'vs raw' is against."""
    return {
        r.pair: r.bad3
        for r in rows
        if r.matcher == matcher and r.enhance == "none" and r.kind == "gt" and r.condition == "none"
    }


def aggregate(rows: Sequence[Row], raw_fine: dict[str, float]) -> Aggregate:
    gt = [r for r in rows if r.kind == "gt"]
    fine = [r for r in gt if r.condition == "none"]
    changed = [r for r in gt if r.condition != "none"]
    deltas = [r.bad3 - raw_fine[r.pair] for r in fine if r.pair in raw_fine]
    return Aggregate(
        fine_mean=_mean(r.bad3 for r in fine),
        fine_delta_vs_raw=_mean(deltas),
        fine_worst_delta_vs_raw=max(deltas, default=float("nan")),
        changed_mean=_mean(r.bad3 for r in changed),
        per_condition={
            c: _mean(r.bad3 for r in changed if r.condition == c) for c in dict.fromkeys(r.condition for r in changed)
        },
        AdirondackE=_mean(r.bad3 for r in gt if r.pair == REAL_GT_PAIR),
        agreement_bad3_mean=_mean(r.bad3 for r in rows if r.kind == "agreement"),
        n_fine=len(fine),
        n_changed=len(changed),
    )


def _groups(rows: Iterable[Row], key: Callable[[Row], object]) -> dict:
    out: dict = {}
    for r in rows:
        out.setdefault(key(r), []).append(r)
    return out


def summarise(rows: Sequence[Row]) -> dict:
    """Per matcher and enhancer: the `Aggregate` (as a dict) of its rows."""
    summary: dict = {}
    for (m, e), group in _groups(rows, lambda r: (r.matcher, r.enhance)).items():
        summary.setdefault(m, {})[e] = asdict(aggregate(group, raw_fine_bad3(rows, m)))
    return summary


def summarise_ablations(ablation_rows: Sequence[AblationRow], rows: Sequence[Row]) -> list[dict]:
    """Per ablation: its `Aggregate`, 'vs raw' against SGBM without enhancement in ``rows``."""
    raw_fine = raw_fine_bad3(rows, "sgbm")
    return [
        {"variant": label, "enhance": group[0].enhance, "params": group[0].params, **asdict(aggregate(group, raw_fine))}
        for label, group in _groups(ablation_rows, lambda r: r.variant).items()
    ]


def targets(summary: dict, timing: dict, limits: Limits = LIMITS) -> dict:
    """hehdr (SGBM) against `Limits`; ``summary`` as from `summarise`, ``timing`` as from `time_enhancers`."""
    s = summary.get("sgbm")
    if not s or "hehdr" not in s:
        return {"available": False}
    h, he, cl = s["hehdr"], s.get("he", {}), s.get("clahe", {})

    def versus_baselines(key):  # hehdr must beat the better of HE and CLAHE
        best = min(he.get(key, math.inf), cl.get(key, math.inf))
        return {"hehdr": h[key], "he": he.get(key), "clahe": cl.get(key), "met": h[key] < best}

    ms = timing.get("hehdr", {}).get("ms_per_image", float("nan"))
    return {
        "available": True,
        "changed_mean": versus_baselines("changed_mean"),
        "AdirondackE": versus_baselines("AdirondackE"),
        "fine_delta_vs_raw": {
            "hehdr": h["fine_delta_vs_raw"],
            "he": he.get("fine_delta_vs_raw"),
            "limit": limits.fine_delta_max,
            "met": h["fine_delta_vs_raw"] <= limits.fine_delta_max,
        },
        "time_ms_640x400": {"hehdr": ms, "limit": limits.time_ms_max, "met": ms <= limits.time_ms_max},
    }


def build_payload(
    rows: list[Row],
    ablation_rows: list[AblationRow],
    timing: dict,
    *,
    data: Path,
    quick: bool,
    seed: int,
    conditions: list[str],
    matchers: list[str],
    notes: list[str],
    timing_image: str,
    matcher_s: dict[str, float],
    wall_s: float,
) -> dict:
    summary = summarise(rows)
    return {
        "benchmark": "lighting",
        "data": str(data),
        "quick": quick,
        "seed": seed,
        "conditions": conditions,
        "matchers": matchers,
        "enhancers": ENHANCERS_RUN,
        "notes": notes,
        "parameters": _parameters(),
        "timing_enhancers_640x400": {"image": timing_image, "reps": TIMING_REPS, "results": timing},
        "timing_matchers_s_median": matcher_s,
        "summary": summary,
        "targets_hehdr_sgbm": targets(summary, timing),
        "ablations_sgbm": summarise_ablations(ablation_rows, rows),
        "results": [asdict(r) for r in rows],
        "ablation_results": [asdict(r) for r in ablation_rows],
        "wall_s": wall_s,
    }


# ---------------------------------------------------------------- report


def _f(v, d=1) -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{d}f}"


@dataclass(frozen=True)
class Column:
    """One table column: its header and how a cell is read from an item, so the two cannot drift apart."""

    header: str
    cell: Callable[[dict], str]


def _line(cells: Iterable[str]) -> str:
    return "|" + "|".join(f" {c} " if c else " " for c in cells) + "|"


def table(columns: Sequence[Column], items: Iterable[dict]) -> list[str]:
    return [
        _line(c.header for c in columns),
        "|" + "---|" * len(columns),
        *(_line(c.cell(item) for c in columns) for item in items),
    ]


def _key(key: str, fmt: Callable = str) -> Callable[[dict], str]:
    return lambda item: fmt(item[key])


def _aggregate_columns(conds: Sequence[str]) -> dict[str, Column | list[Column]]:
    """The columns of an `Aggregate`, shared by the summary and the ablation tables."""
    return {
        "fine": Column("fine", lambda s: _f(s["fine_mean"], 2)),
        "vs_raw": Column("fine vs raw", lambda s: f"{s['fine_delta_vs_raw']:+.2f}"),
        "changed": Column("changed", lambda s: _f(s["changed_mean"], 2)),
        "conditions": [Column(c, lambda s, c=c: _f(s["per_condition"].get(c))) for c in conds],
        "real": Column(REAL_GT_PAIR, lambda s: _f(s["AdirondackE"], 2)),
        "agreement": Column("no-GT disagreement", lambda s: _f(s["agreement_bad3_mean"], 2)),
    }


def summary_columns(conds: Sequence[str]) -> list[Column]:
    a = _aggregate_columns(conds)
    return [
        Column("matcher", _key("matcher")),
        Column("enhance", _key("enhance")),
        a["fine"],
        a["vs_raw"],
        a["changed"],
        *a["conditions"],
        a["real"],
        a["agreement"],
    ]


def ablation_columns(conds: Sequence[str]) -> list[Column]:
    a = _aggregate_columns(conds)
    return [
        Column("variant", _key("variant")),
        a["fine"],
        a["vs_raw"],
        a["changed"],
        a["real"],
        a["agreement"],
        *a["conditions"],
    ]


TARGET_COLUMNS = [Column(h, _key(h)) for h in ("target", "hehdr", "HE", "CLAHE", "met")]
TIMING_COLUMNS = [
    Column("enhance", _key("enhance")),
    Column("ms", lambda v: f"{v['ms_per_image']:.2f}"),
    Column("x HE", lambda v: f"{v['ratio_to_he']:.1f}"),
]


def target_items(t: dict, he_ms: float | None) -> list[dict]:
    """The rows of the targets table, from `targets` (``he_ms``: HE's time per image)."""
    c, a, f, tm = t["changed_mean"], t["AdirondackE"], t["fine_delta_vs_raw"], t["time_ms_640x400"]

    def item(target, v, he, clahe=""):
        return {"target": target, "hehdr": _f(v["hehdr"], 2), "HE": _f(he, 2), "CLAHE": clahe, "met": str(v["met"])}

    return [
        item("changed-lighting pairs, mean bad-3", c, c["he"], _f(c["clahe"], 2)),
        item(f"{REAL_GT_PAIR} bad-3", a, a["he"], _f(a["clahe"], 2)),
        item(f"fine pairs, mean bad-3 change vs raw (<= {f['limit']:+g})", f, f["he"]),
        item(f"time per 640x400 image, ms (<= {tm['limit']:g})", tm, he_ms),
    ]


def _conditions_changed(payload: dict) -> list[str]:
    return [c for c in payload["conditions"] if c != "none"]


def _intro(payload: dict) -> list[str]:
    lines = [
        "# Lighting benchmark",
        "",
        f"Conditions: {', '.join(payload['conditions'])} (seed {payload['seed']}), plus the real "
        "AdirondackE and, without GT, MotorcycleE / PianoL agreement with the unchanged pair. "
        "bad-3 in % (invalid counted as bad); accuracy = 100 - bad-3. Quick run: "
        f"{payload['quick']}. Wall time {payload['wall_s']:.0f} s.",
        "",
    ]
    if payload["notes"]:
        lines += ["Notes: " + "; ".join(payload["notes"]), ""]
    return lines


def targets_section(payload: dict) -> list[str]:
    t = payload["targets_hehdr_sgbm"]
    if not t.get("available"):
        return []
    he_ms = payload["timing_enhancers_640x400"]["results"].get("he", {}).get("ms_per_image")
    return ["## hehdr targets (SGBM)", "", *table(TARGET_COLUMNS, target_items(t, he_ms)), ""]


def summary_section(payload: dict) -> list[str]:
    items = [
        {"matcher": m, "enhance": e, **by[e]}
        for m, by in payload["summary"].items()
        for e in payload["enhancers"]
        if e in by
    ]
    return [
        "## Summary: mean bad-3 per matcher and enhancer",
        "",
        *table(summary_columns(_conditions_changed(payload)), items),
    ]


def timing_section(payload: dict) -> list[str]:
    t = payload["timing_enhancers_640x400"]
    items = [{"enhance": e, **v} for e, v in t["results"].items()]
    matchers = ", ".join(f"{m} {v:.3f}" for m, v in payload["timing_matchers_s_median"].items())
    return [
        "",
        "## Enhancer time per 640x400 image (median, this process)",
        "",
        f"Image: {t['image']}.",
        "",
        *table(TIMING_COLUMNS, items),
        "",
        "Matcher time per pair (median, s): " + matchers,
        "",
    ]


def ablation_section(payload: dict) -> list[str]:
    if not payload["ablations_sgbm"]:
        return []
    return [
        "## hehdr ablations (SGBM)",
        "",
        *table(ablation_columns(_conditions_changed(payload)), payload["ablations_sgbm"]),
        "",
    ]


def per_pair_section(payload: dict) -> list[str]:
    enh = payload["enhancers"]
    index = {(r["pair"], r["condition"], r["matcher"], r["enhance"]): r for r in payload["results"]}
    keys = dict.fromkeys((r["pair"], r["condition"], r["matcher"]) for r in payload["results"])

    def cell(e):
        def read(key):
            r = index.get((*key, e))
            return "" if r is None else f"{r['bad3']:.1f} / {r['accuracy']:.1f}"

        return read

    columns = [
        Column("pair", lambda k: k[0]),
        Column("condition", lambda k: k[1]),
        Column("matcher", lambda k: k[2]),
        *[Column(e, cell(e)) for e in enh],
    ]
    return [
        "## Per pair: bad-3 / accuracy (%)",
        "",
        "No-GT rows (kind agreement): 100 - agreement with the unchanged pair / agreement.",
        "",
        *table(columns, keys),
    ]


def _environment_line(payload: dict) -> list[str]:
    env = payload.get("environment") or {}
    versions = ", ".join(f"{k} {v}" for k, v in (env.get("versions") or {}).items())
    return [
        "",
        f"Measured {env.get('date_utc', '?')} on {env.get('cpu_count', '?')} CPU cores "
        f"({env.get('machine', '?')}), Python {env.get('python', '?')}; {versions}.",
        "",
    ]


def markdown(payload: dict) -> str:
    sections = (
        _intro,
        targets_section,
        summary_section,
        timing_section,
        ablation_section,
        per_pair_section,
        _environment_line,
    )
    return "\n".join(line for section in sections for line in section(payload))


def plot(payload: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hawkstereo.report import save_figure

    summary, enh = payload["summary"], payload["enhancers"]
    conds = list(payload["conditions"])
    groups = ["fine" if c == "none" else c for c in conds] + [REAL_GT_PAIR, "no-GT"]
    mats = list(summary)
    fig, axes = plt.subplots(len(mats), 1, figsize=(max(9, 1.1 * len(groups) + 2), 3.2 * len(mats)), squeeze=False)
    width = 0.8 / len(enh)
    for ax, m in zip(axes[:, 0], mats):
        for j, e in enumerate(enh):
            s = summary[m].get(e)
            if s is None:
                continue
            vals = [s["fine_mean"] if c == "none" else s["per_condition"].get(c, float("nan")) for c in conds]
            vals += [s["AdirondackE"], s["agreement_bad3_mean"]]
            x = np.arange(len(groups)) + (j - (len(enh) - 1) / 2) * width
            ax.bar(x, vals, width, label=e)
        ax.set_xticks(np.arange(len(groups)))
        ax.set_xticklabels(groups, rotation=20, fontsize=8)
        ax.set_ylabel("bad-3 (%)")
        ax.set_title(f"{m}: mean bad-3 by lighting condition (lower is better)", fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, ncol=len(enh), fontsize=8, loc="upper center")
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    save_figure(fig, path)


def report(payload: dict, out: Path) -> None:
    """``lighting.json``, ``lighting.md`` and ``lighting.png`` under ``out``."""
    from hawkstereo.report import environment, write_results

    payload = {"environment": environment(), **payload}
    out.mkdir(parents=True, exist_ok=True)
    write_results(out, "lighting", payload, markdown(payload))
    plot(payload, out / "lighting.png")


@click.command("lighting")
@data_option("shared data folder (GT pairs, MiddEval3, stereo_models)")
@out_option("bench_lighting")
@click.option("--quick", is_flag=True, help=f"conditions {', '.join(QUICK_CONDITIONS)} only, no ablations")
@click.option("--matchers", default=",".join(MATCHERS_RUN), show_default=True, help="comma list")
@click.option("--conditions", default=None, help=f"comma list of lighting changes (default all: {', '.join(CHANGES)})")
@click.option("--no-ablations", is_flag=True, help="skip the hehdr ablation runs (SGBM)")
@click.option("--seed", default=DEFAULT_SEED, show_default=True, help="seed of the lighting changes")
def bench_lighting_command(data, out, quick, matchers, conditions, no_ablations, seed):
    """Matchers x enhancers under seeded lighting changes, real exposure changes and no-GT agreement."""
    conds = [c.strip() for c in conditions.split(",") if c.strip()] if conditions else None
    mats = [m.strip() for m in matchers.split(",") if m.strip()]
    payload = run_benchmark(
        Path(data),
        Path(out),
        quick=quick,
        matchers=mats,
        conditions=conds,
        ablations=not no_ablations,
        seed=seed,
        progress=lambda s: click.echo(s, err=True),
    )
    t = payload["targets_hehdr_sgbm"]
    if t.get("available"):
        click.echo(
            f"hehdr (SGBM): changed {t['changed_mean']['hehdr']:.2f} (HE {t['changed_mean']['he']:.2f}, "
            f"CLAHE {t['changed_mean']['clahe']:.2f}); AdirondackE {t['AdirondackE']['hehdr']:.2f} "
            f"(HE {t['AdirondackE']['he']:.2f}); fine vs raw {t['fine_delta_vs_raw']['hehdr']:+.2f}; "
            f"{t['time_ms_640x400']['hehdr']:.2f} ms per 640x400 image"
        )
    click.echo(f"wrote {Path(out) / 'lighting.json'}, lighting.md, lighting.png ({payload['wall_s']:.0f} s)")
