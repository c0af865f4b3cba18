"""Lighting benchmark: does an enhancer keep stereo matching stable when the light changes?

``hawkstereo bench lighting`` runs matchers (BM, SGBM, HITNet when its model is found) x
enhancers (none, HE, CLAHE, multi-scale Retinex, hehdr-paper, hehdr) on

- every ground-truth pair of the shared data (`datasets.gt_pairs`), in its own lighting and with
  each seeded lighting change of `hawkstereo.lighting` applied to the right view;
- the real exposure change AdirondackE (Adirondack's left view and GT, the right view re-shot);
- MiddEval3 Motorcycle/MotorcycleE and Piano/PianoL (no GT): agreement of the changed pair's
  disparity with the unchanged pair's (same matcher and enhancer), within 3 px, over the pixels
  the unchanged pair has a disparity for; reported as ``bad3`` = 100 - agreement.

Scores: bad-3 (% of GT pixels off by more than 3 px, invalid counted as bad) and the paper's
accuracy = 100 - bad-3. SGBM also runs the ``hehdr`` ablations (each design step switched off
in turn). Search range: the calibration's, else (pairs without calibration) 1.1 x the largest GT
disparity + 1, as Middlebury's ``ndisp`` is set from its GT.

Writes ``lighting.json`` (every score, the summary, the targets, parameters, versions, machine,
enhancer timings on a 640x400 image), ``lighting.md`` and ``lighting.png`` under ``--out``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np

from hawkstereo.calib import StereoCalibration, load_calibration
from hawkstereo.errors import HawkStereoError
from hawkstereo.imageio import read_grey
from hawkstereo.lighting import CHANGES, DEFAULT_SEED, apply_change

ENHANCERS_RUN = ["none", "he", "clahe", "retinex", "hehdr-paper", "hehdr"]
MATCHERS_RUN = ["bm", "sgbm", "hitnet"]
QUICK_CONDITIONS = ["none", "exposure0.4", "exposure2.5", "shadows"]
AGREEMENT_PAIRS = [("Motorcycle", "MotorcycleE"), ("Piano", "PianoL")]
REAL_CHANGE = "real"
REAL_CHANGED_GT = {"AdirondackE"}  # gt_pairs names that are a real lighting change

# hehdr ablations: each row switches off (or swaps) one design step of the final hehdr.
ABLATIONS: dict[str, tuple[str, dict]] = {
    "A paper form (per-image stats)": ("hehdr-paper", {}),
    "A' paper form (shared stats)": ("hehdr-paper", {"stats": "shared"}),
    "B log, 1 Gaussian, full removal, linear": ("hehdr", dict(clip_match=False, keep_clipped=False, illum="gaussian",
                                                                alpha=1.0, tone="linear", sd=25.0)),
    "C + guided (edge-preserving) illumination": ("hehdr", dict(clip_match=False, keep_clipped=False, alpha=1.0,
                                                                  tone="linear", sd=25.0)),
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


@dataclass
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
    mid = data / "middeval3_trainingQ"
    for base, changed in AGREEMENT_PAIRS:
        b, c = mid / base, mid / changed
        if not all((d / f).is_file() for d in (b, c) for f in ("im0.png", "im1.png", "calib.txt")):
            continue
        cal = load_calibration(c / "calib.txt")
        cases.append(Case(changed, REAL_CHANGE, "agreement", read_grey(c / "im0.png"), read_grey(c / "im1.png"),
                          cal, ref_left=read_grey(b / "im0.png"), ref_right=read_grey(b / "im1.png")))
    return cases


def _scores(pred: np.ndarray, gt: np.ndarray) -> dict:
    from hawkstereo.metrics import disparity_metrics

    m = disparity_metrics(pred, gt)
    return {"bad3": m["bad3"], "accuracy": m["accuracy"], "density": m["density"], "epe": m["epe"]}


def _agreement(pred: np.ndarray, ref: np.ndarray) -> dict:
    known = np.isfinite(ref)
    if not known.any():
        return {"bad3": 100.0, "accuracy": 0.0, "density": 0.0, "epe": float("nan"), "ref_density": 0.0}
    ok = known & np.isfinite(pred) & (np.abs(pred - ref) <= 3.0)
    agree = 100.0 * ok.sum() / known.sum()
    return {"bad3": 100.0 - agree, "accuracy": agree,
            "density": 100.0 * float((known & np.isfinite(pred)).sum()) / known.sum(),
            "epe": float("nan"), "ref_density": 100.0 * known.mean()}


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


def time_enhancers(names: list[str], left: np.ndarray, right: np.ndarray, reps: int = 21) -> dict:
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

        l, r, _ = skdata.stereo_motorcycle()
        left, right, src = to_grey(l), to_grey(r), "skimage Motorcycle"
    size = (640, 400)
    return (cv2.resize(left, size, interpolation=cv2.INTER_AREA),
            cv2.resize(right, size, interpolation=cv2.INTER_AREA), src + " resized to 640x400")


def run_benchmark(data: Path, out: Path, *, quick: bool = False, matchers: list[str] | None = None,
                  conditions: list[str] | None = None, ablations: bool = True, seed: int = DEFAULT_SEED,
                  progress=None) -> dict:
    from hawkstereo.enhance import ENHANCERS

    data, out = Path(data), Path(out)
    if not data.is_dir():
        raise HawkStereoError(f"data folder not found: {data}; pass --data /path/to/shared/data")
    conditions = list(conditions or (QUICK_CONDITIONS if quick else list(CHANGES)))
    for c in conditions:
        if c not in CHANGES:
            raise HawkStereoError(f"unknown lighting condition '{c}'; known: {', '.join(CHANGES)}")
    t_start = time.perf_counter()
    cases = build_cases(data, conditions, seed)
    if not cases:
        raise HawkStereoError(f"no stereo pairs found under {data}")
    match_fns, notes = load_matchers(list(matchers or MATCHERS_RUN), data)
    enh_fns = {name: ENHANCERS.get(name) for name in ENHANCERS_RUN}
    rows = []
    match_time: dict[str, list[float]] = {m: [] for m in match_fns}

    def match(mname, left, right, calib):
        start = time.perf_counter()
        d = match_fns[mname](left, right, calib=calib, eta=1.0, params={})
        match_time[mname].append(time.perf_counter() - start)
        return d

    def score(case, mname, enh_pair, ref_pair):
        d = match(mname, *enh_pair, case.calib)
        if case.kind == "gt":
            return _scores(d, case.gt)
        ref = match(mname, *ref_pair, case.calib)
        return _agreement(d, ref)

    for i, case in enumerate(cases):
        for ename, efn in enh_fns.items():
            enh = efn(case.left, case.right)
            ref = efn(case.ref_left, case.ref_right) if case.kind == "agreement" else None
            for mname in match_fns:
                s = score(case, mname, enh, ref)
                rows.append({"pair": case.pair, "condition": case.condition, "kind": case.kind,
                             "matcher": mname, "enhance": ename, **s})
        if progress:
            progress(f"[{i + 1}/{len(cases)}] {case.pair} {case.condition} ({time.perf_counter() - t_start:.0f} s)")

    ablation_rows = []
    if ablations and "sgbm" in match_fns and not quick:
        for label, (ename, params) in ABLATIONS.items():
            fn = ENHANCERS.get(ename)
            for case in cases:
                enh = fn(case.left, case.right, **params)
                ref = fn(case.ref_left, case.ref_right, **params) if case.kind == "agreement" else None
                s = score(case, "sgbm", enh, ref)
                ablation_rows.append({"variant": label, "enhance": ename, "params": params, "pair": case.pair,
                                      "condition": case.condition, "kind": case.kind, **s})
        if progress:
            progress(f"ablations done ({time.perf_counter() - t_start:.0f} s)")

    tl, tr, tsrc = _timing_pair(data)
    timing = time_enhancers(ENHANCERS_RUN, tl, tr)
    summary = summarise(rows)
    payload = {
        "benchmark": "lighting",
        "data": str(data),
        "quick": quick,
        "seed": seed,
        "conditions": conditions,
        "matchers": list(match_fns),
        "enhancers": ENHANCERS_RUN,
        "notes": notes,
        "parameters": _parameters(),
        "timing_enhancers_640x400": {"image": tsrc, "reps": 21, "results": timing},
        "timing_matchers_s_median": {m: float(np.median(v)) if v else float("nan") for m, v in match_time.items()},
        "summary": summary,
        "targets_hehdr_sgbm": targets(summary, timing),
        "ablations_sgbm": summarise_ablations(ablation_rows, rows),
        "results": rows,
        "ablation_results": ablation_rows,
        "wall_s": time.perf_counter() - t_start,
    }
    from hawkstereo.report import environment, write_results

    payload = {"environment": environment(), **payload}
    md = markdown(payload)

    out.mkdir(parents=True, exist_ok=True)
    write_results(out, "lighting", payload, md)
    plot(payload, out / "lighting.png")
    return payload


def _parameters() -> dict:
    import inspect

    from hawkstereo.enhance import hehdr as hh
    from hawkstereo.enhance import retinex
    from hawkstereo.lighting import __doc__ as lighting_doc

    def defaults(fn):
        return {k: v.default for k, v in inspect.signature(fn).parameters.items()
                if v.default is not inspect.Parameter.empty}

    return {
        "hehdr": defaults(hh.hehdr), "hehdr-paper": defaults(hh.hehdr_paper), "retinex": defaults(retinex.msr),
        "clahe": {"clip_limit": 2.0, "tiles": 8}, "matchers": "registry defaults (hawkstereo params)",
        "search_range": "calibration max_disparity, else 1.1 x max GT + 1",
        "lighting_changes": (lighting_doc or "").strip(),
        "agreement": "within 3 px of the unchanged pair (same matcher and enhancer), over its valid pixels",
    }


def _mean(values) -> float:
    values = [v for v in values if v is not None and not math.isnan(v)]
    return float(np.mean(values)) if values else float("nan")


def summarise(rows: list[dict]) -> dict:
    """Per matcher and enhancer: mean bad-3 on fine pairs, changed pairs, AdirondackE, agreement."""
    out: dict = {}
    for r in rows:
        out.setdefault(r["matcher"], {}).setdefault(r["enhance"], []).append(r)
    summary = {}
    for m, by_enh in out.items():
        summary[m] = {}
        raw_fine = {(r["pair"]): r["bad3"] for r in by_enh.get("none", [])
                    if r["kind"] == "gt" and r["condition"] == "none"}
        for e, rs in by_enh.items():
            gt = [r for r in rs if r["kind"] == "gt"]
            fine = [r for r in gt if r["condition"] == "none"]
            changed = [r for r in gt if r["condition"] != "none"]
            per_cond = {}
            for r in changed:
                per_cond.setdefault(r["condition"], []).append(r["bad3"])
            summary[m][e] = {
                "fine_mean": _mean(r["bad3"] for r in fine),
                "fine_delta_vs_raw": _mean(r["bad3"] - raw_fine[r["pair"]] for r in fine if r["pair"] in raw_fine),
                "fine_worst_delta_vs_raw": max((r["bad3"] - raw_fine[r["pair"]] for r in fine
                                                if r["pair"] in raw_fine), default=float("nan")),
                "changed_mean": _mean(r["bad3"] for r in changed),
                "per_condition": {c: _mean(v) for c, v in per_cond.items()},
                "AdirondackE": _mean(r["bad3"] for r in gt if r["pair"] == "AdirondackE"),
                "agreement_bad3_mean": _mean(r["bad3"] for r in rs if r["kind"] == "agreement"),
                "n_fine": len(fine), "n_changed": len(changed),
            }
    return summary


def targets(summary: dict, timing: dict) -> dict:
    s = summary.get("sgbm")
    if not s or "hehdr" not in s:
        return {"available": False}
    h, he, cl = s["hehdr"], s.get("he", {}), s.get("clahe", {})
    best_changed = min(he.get("changed_mean", math.inf), cl.get("changed_mean", math.inf))
    best_e = min(he.get("AdirondackE", math.inf), cl.get("AdirondackE", math.inf))
    ms = timing.get("hehdr", {}).get("ms_per_image", float("nan"))
    return {
        "available": True,
        "changed_mean": {"hehdr": h["changed_mean"], "he": he.get("changed_mean"), "clahe": cl.get("changed_mean"),
                         "met": h["changed_mean"] < best_changed},
        "AdirondackE": {"hehdr": h["AdirondackE"], "he": he.get("AdirondackE"), "clahe": cl.get("AdirondackE"),
                        "met": h["AdirondackE"] < best_e},
        "fine_delta_vs_raw": {"hehdr": h["fine_delta_vs_raw"], "he": he.get("fine_delta_vs_raw"),
                              "limit": 0.5, "met": h["fine_delta_vs_raw"] <= 0.5},
        "time_ms_640x400": {"hehdr": ms, "limit": 10.0, "met": ms <= 10.0},
    }


def summarise_ablations(ablation_rows: list[dict], rows: list[dict]) -> list[dict]:
    if not ablation_rows:
        return []
    raw_fine = {r["pair"]: r["bad3"] for r in rows
                if r["matcher"] == "sgbm" and r["enhance"] == "none" and r["kind"] == "gt" and r["condition"] == "none"}
    out = []
    for label in dict.fromkeys(r["variant"] for r in ablation_rows):
        rs = [r for r in ablation_rows if r["variant"] == label]
        gt = [r for r in rs if r["kind"] == "gt"]
        fine = [r for r in gt if r["condition"] == "none"]
        changed = [r for r in gt if r["condition"] != "none"]
        out.append({
            "variant": label, "enhance": rs[0]["enhance"], "params": rs[0]["params"],
            "fine_mean": _mean(r["bad3"] for r in fine),
            "fine_delta_vs_raw": _mean(r["bad3"] - raw_fine[r["pair"]] for r in fine if r["pair"] in raw_fine),
            "changed_mean": _mean(r["bad3"] for r in changed),
            "AdirondackE": _mean(r["bad3"] for r in gt if r["pair"] == "AdirondackE"),
            "agreement_bad3_mean": _mean(r["bad3"] for r in rs if r["kind"] == "agreement"),
            "per_condition": {c: _mean(r["bad3"] for r in changed if r["condition"] == c)
                              for c in dict.fromkeys(r["condition"] for r in changed)},
        })
    return out


def _f(v, d=1) -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{d}f}"


def markdown(payload: dict) -> str:
    summary, enh = payload["summary"], payload["enhancers"]
    env_t = payload["timing_enhancers_640x400"]
    lines = ["# Lighting benchmark", "",
             f"Conditions: {', '.join(payload['conditions'])} (seed {payload['seed']}), plus the real "
             "AdirondackE and, without GT, MotorcycleE / PianoL agreement with the unchanged pair. "
             "bad-3 in % (invalid counted as bad); accuracy = 100 - bad-3. Quick run: "
             f"{payload['quick']}. Wall time {payload['wall_s']:.0f} s.", ""]
    if payload["notes"]:
        lines += ["Notes: " + "; ".join(payload["notes"]), ""]
    t = payload["targets_hehdr_sgbm"]
    if t.get("available"):
        lines += ["## hehdr targets (SGBM)", "", "| target | hehdr | HE | CLAHE | met |", "|---|---|---|---|---|",
                  f"| changed-lighting pairs, mean bad-3 | {_f(t['changed_mean']['hehdr'], 2)} | "
                  f"{_f(t['changed_mean']['he'], 2)} | {_f(t['changed_mean']['clahe'], 2)} | {t['changed_mean']['met']} |",
                  f"| AdirondackE bad-3 | {_f(t['AdirondackE']['hehdr'], 2)} | {_f(t['AdirondackE']['he'], 2)} | "
                  f"{_f(t['AdirondackE']['clahe'], 2)} | {t['AdirondackE']['met']} |",
                  f"| fine pairs, mean bad-3 change vs raw (<= +0.5) | {_f(t['fine_delta_vs_raw']['hehdr'], 2)} | "
                  f"{_f(t['fine_delta_vs_raw']['he'], 2)} | | {t['fine_delta_vs_raw']['met']} |",
                  f"| time per 640x400 image, ms (<= 10) | {_f(t['time_ms_640x400']['hehdr'], 2)} | "
                  f"{_f(env_t['results'].get('he', {}).get('ms_per_image'), 2)} | | {t['time_ms_640x400']['met']} |", ""]
    lines += ["## Summary: mean bad-3 per matcher and enhancer", "",
              "| matcher | enhance | fine | fine vs raw | changed | " +
              " | ".join(payload["conditions"][1:] if payload["conditions"][0] == "none" else payload["conditions"]) +
              " | AdirondackE | no-GT disagreement |",
              "|" + "---|" * (7 + len([c for c in payload["conditions"] if c != "none"]))]
    conds = [c for c in payload["conditions"] if c != "none"]
    for m, by in summary.items():
        for e in enh:
            if e not in by:
                continue
            s = by[e]
            lines.append(f"| {m} | {e} | {_f(s['fine_mean'], 2)} | {s['fine_delta_vs_raw']:+.2f} | "
                         f"{_f(s['changed_mean'], 2)} | " + " | ".join(_f(s["per_condition"].get(c)) for c in conds) +
                         f" | {_f(s['AdirondackE'], 2)} | {_f(s['agreement_bad3_mean'], 2)} |")
    lines += ["", "## Enhancer time per 640x400 image (median, this process)", "",
              f"Image: {env_t['image']}.", "", "| enhance | ms | x HE |", "|---|---|---|"]
    for e, v in env_t["results"].items():
        lines.append(f"| {e} | {v['ms_per_image']:.2f} | {v['ratio_to_he']:.1f} |")
    lines += ["", "Matcher time per pair (median, s): " +
              ", ".join(f"{m} {v:.3f}" for m, v in payload["timing_matchers_s_median"].items()), ""]
    if payload["ablations_sgbm"]:
        lines += ["## hehdr ablations (SGBM)", "", "| variant | fine | fine vs raw | changed | AdirondackE | "
                  "no-GT disagreement | " + " | ".join(conds) + " |", "|" + "---|" * (6 + len(conds))]
        for a in payload["ablations_sgbm"]:
            lines.append(f"| {a['variant']} | {_f(a['fine_mean'], 2)} | {a['fine_delta_vs_raw']:+.2f} | "
                         f"{_f(a['changed_mean'], 2)} | {_f(a['AdirondackE'], 2)} | {_f(a['agreement_bad3_mean'], 2)} | "
                         + " | ".join(_f(a["per_condition"].get(c)) for c in conds) + " |")
        lines.append("")
    lines += ["## Per pair: bad-3 / accuracy (%)", "",
              "No-GT rows (kind agreement): 100 - agreement with the unchanged pair / agreement.", "",
              "| pair | condition | matcher | " + " | ".join(enh) + " |", "|" + "---|" * (3 + len(enh))]
    index = {(r["pair"], r["condition"], r["matcher"], r["enhance"]): r for r in payload["results"]}
    keys = list(dict.fromkeys((r["pair"], r["condition"], r["matcher"]) for r in payload["results"]))
    for pair, cond, m in keys:
        cells = []
        for e in enh:
            r = index.get((pair, cond, m, e))
            cells.append("" if r is None else f"{r['bad3']:.1f} / {r['accuracy']:.1f}")
        lines.append(f"| {pair} | {cond} | {m} | " + " | ".join(cells) + " |")
    env = payload.get("environment") or {}
    versions = ", ".join(f"{k} {v}" for k, v in (env.get("versions") or {}).items())
    lines += ["", f"Measured {env.get('date_utc', '?')} on {env.get('cpu_count', '?')} CPU cores "
              f"({env.get('machine', '?')}), Python {env.get('python', '?')}; {versions}.", ""]
    return "\n".join(lines)


def plot(payload: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hawkstereo.report import save_figure

    summary, enh = payload["summary"], payload["enhancers"]
    conds = [c for c in payload["conditions"]]
    groups = ["fine" if c == "none" else c for c in conds] + ["AdirondackE", "no-GT"]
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


@click.command("lighting")
@click.option("--data", "data", default="../shared/data", show_default=True, type=click.Path(),
              help="shared data folder (GT pairs, MiddEval3, stereo_models)")
@click.option("--out", "out", default="out/bench_lighting", show_default=True, type=click.Path())
@click.option("--quick", is_flag=True, help=f"conditions {', '.join(QUICK_CONDITIONS)} only, no ablations")
@click.option("--matchers", default=",".join(MATCHERS_RUN), show_default=True, help="comma list")
@click.option("--conditions", default=None, help=f"comma list of lighting changes (default all: {', '.join(CHANGES)})")
@click.option("--no-ablations", is_flag=True, help="skip the hehdr ablation runs (SGBM)")
@click.option("--seed", default=DEFAULT_SEED, show_default=True, help="seed of the lighting changes")
def bench_lighting_command(data, out, quick, matchers, conditions, no_ablations, seed):
    """Matchers x enhancers under seeded lighting changes, real exposure changes and no-GT agreement."""
    conds = [c.strip() for c in conditions.split(",") if c.strip()] if conditions else None
    mats = [m.strip() for m in matchers.split(",") if m.strip()]
    payload = run_benchmark(Path(data), Path(out), quick=quick, matchers=mats, conditions=conds,
                            ablations=not no_ablations, seed=seed, progress=lambda s: click.echo(s, err=True))
    t = payload["targets_hehdr_sgbm"]
    if t.get("available"):
        click.echo(f"hehdr (SGBM): changed {t['changed_mean']['hehdr']:.2f} (HE {t['changed_mean']['he']:.2f}, "
                   f"CLAHE {t['changed_mean']['clahe']:.2f}); AdirondackE {t['AdirondackE']['hehdr']:.2f} "
                   f"(HE {t['AdirondackE']['he']:.2f}); fine vs raw {t['fine_delta_vs_raw']['hehdr']:+.2f}; "
                   f"{t['time_ms_640x400']['hehdr']:.2f} ms per 640x400 image")
    click.echo(f"wrote {Path(out) / 'lighting.json'}, lighting.md, lighting.png ({payload['wall_s']:.0f} s)")
