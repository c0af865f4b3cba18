"""Choose the presets (fast, hawk, best) by measurement on every GT pair of ../shared/data, and calibrate
the per-pixel depth uncertainty on the same pairs, with leave-one-out.

For every candidate configuration and pair: bad-3 (invalid = bad), density, the far field (GT disparity
<= 10 px) at common coverage (pixels every candidate gave a depth to) and with invalid counted (100 %),
and the time per 640x400 frame (Motorcycle resampled to 640x400, median of --repeats rounds, each round
timing every candidate once, so the ratio to native SGBM 3-way is measured in the same run).

Rules (fixed before the run, docs/presets.md):

- fast: the quickest candidate among the native classic ones (no upscaling, no learned model) whose mean
  bad-3 is within 1 point of the best of them;
- hawk: no model file needed (classic matchers, bicubic or the shipped HESR); among candidates within
  0.5 bad-3 points of the best such mean bad-3 and at most 5x native SGBM 3-way's time, the lowest mean
  far-field error at common coverage (ties within 0.05 points: the quicker);
- best: any candidate; among those within 0.5 bad-3 points of the lowest mean bad-3, the lowest mean
  far-field error at common coverage.

Each rule is also applied to every leave-one-out subset (5 of the 6 pairs) and the chosen candidate per
fold is reported. The uncertainty table (``src/hawkstereo/uncertainty_table.json``) is fitted on all
candidates' pixels; its 2-sigma coverage per preset is reported per held-out pair with the table fitted
on the other pairs.

    python benchmarks/bench_presets.py [--repeats 3] [--out out/bench_presets] [--docs docs/presets.md]
        [--write-table]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from hawkstereo import uncertainty
from hawkstereo.datasets import gt_pairs, motorcycle_640x400
from hawkstereo.evaluation import matching_calibration
from hawkstereo.metrics import disparity_metrics, far_field_common
from hawkstereo.pipeline import run_pipeline
from hawkstereo.presets import PRESETS
from hawkstereo.report import environment, markdown_table, write_results

FAR_PX = 10.0
CLASSIC = ("bm", "sgbm", "sgbm-3way")


def candidates() -> dict[str, dict]:
    c = {}
    for e in ("none", "hehdr"):
        for m in CLASSIC:
            c[f"{e}/{m}"] = {"enhance": e, "matcher": m, "upscale": "none"}
    for e in ("none", "hehdr"):
        for u in ("bicubic", "hesr"):
            for f in (6.0, 10.0, 16.0):
                c[f"{e}/sgbm-3way/{u}-fovea{f:g}"] = {"enhance": e, "matcher": "sgbm-3way", "upscale": u,
                                                      "fovea_px": f}
    c["hehdr/sgbm/bicubic-fovea10"] = {"enhance": "hehdr", "matcher": "sgbm", "upscale": "bicubic", "fovea_px": 10.0}
    for e in ("none", "hehdr"):
        for m in ("hitnet", "hitnet-tiled"):
            c[f"{e}/{m}"] = {"enhance": e, "matcher": m, "upscale": "none"}
            c[f"{e}/{m}+sgbm-3way/bicubic-fovea10"] = {"enhance": e, "matcher": m, "upscale": "bicubic",
                                                       "fovea_px": 10.0, "fovea_matcher": "sgbm-3way"}
    return c


def learned(cfg: dict) -> bool:
    return "hitnet" in cfg["matcher"] or "hitnet" in (cfg.get("fovea_matcher") or "")


def samples_of(result, pair, calib, stride: int = 3) -> dict:
    """Calibration samples of one result: source -> (roughness bin, depth-equivalent error, |error|)."""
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


def coverage(table: dict, samples: dict) -> tuple[float, int]:
    hit = n = 0
    for name, (bins, e, _) in samples.items():
        entry, _ = uncertainty._entry(table, name)
        sigma = np.asarray(entry["sigma_d_px"], np.float32)[bins]
        hit += int(np.sum(e <= 2 * sigma))
        n += len(e)
    return (100.0 * hit / n if n else float("nan")), n


def mean(values):
    values = [v for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(values)) if values else float("nan")


def summarise(rows, names, pairs, times, base_ms, area=None):
    out = {}
    for n in names:
        r = [x for x in rows if x["candidate"] == n and x["pair"] in pairs]
        out[n] = {"bad3": mean(x["bad3"] for x in r), "density": mean(x["density"] for x in r),
                  "far_common": mean(x.get("far_rel_err_common") for x in r),
                  "far_all": mean(x.get("far_rel_err_all") for x in r),
                  "time_ms": times[n], "ratio": times[n] / base_ms}
        if area is not None:
            out[n]["fovea_area_640x400"] = area.get(n)
    return out


def choose(summary: dict, cands: dict) -> dict:
    s = summary
    native_classic = [n for n, c in cands.items() if not learned(c) and c["upscale"] == "none"]
    best_bad3 = min(s[n]["bad3"] for n in native_classic)
    fast = min((n for n in native_classic if s[n]["bad3"] <= best_bad3 + 1.0), key=lambda n: s[n]["time_ms"])
    classic = [n for n, c in cands.items() if not learned(c)]
    best_classic = min(s[n]["bad3"] for n in classic)
    ok = [n for n in classic if s[n]["bad3"] <= best_classic + 0.5 and s[n]["ratio"] <= 5.0]
    def far(n):  # no far-field pair in the subset: every candidate ties on it
        v = s[n]["far_common"]
        return v if np.isfinite(v) else 0.0

    low = min(far(n) for n in ok)
    hawk = min((n for n in ok if far(n) <= low + 0.05), key=lambda n: s[n]["time_ms"])
    lowest = min(s[n]["bad3"] for n in s)
    best = min((n for n in s if s[n]["bad3"] <= lowest + 0.5), key=lambda n: (far(n), s[n]["bad3"]))
    return {"fast": fast, "hawk": hawk, "best": best}


def _norm(c: dict) -> tuple:
    fovea = c.get("fovea_px")
    return (c.get("enhance") or "none", c["matcher"], c.get("upscale") if fovea else "none", fovea,
            (c.get("fovea_matcher") or c["matcher"]) if fovea else None)


def same_config(a: dict, b: dict) -> bool:
    return _norm(a) == _norm(b)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("../shared/data"))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path("out/bench_presets"))
    parser.add_argument("--docs", type=Path, default=Path("docs/presets.md"))
    parser.add_argument("--write-table", action="store_true", help="write src/hawkstereo/uncertainty_table.json")
    parser.add_argument("--smoke", action="store_true", help="two pairs, few candidates (a test of the script)")
    args = parser.parse_args(argv)

    cands = candidates()
    pairs = gt_pairs(args.data)
    if args.smoke:
        pairs = [p for p in pairs if p.name in ("Motorcycle-skimage", "Teddy-2003")]
        cands = {k: v for k, v in cands.items() if k in ("none/sgbm", "none/sgbm-3way", "hehdr/sgbm-3way",
                                                          "hehdr/sgbm-3way/bicubic-fovea10", "none/hitnet",
                                                          "hehdr/hitnet+sgbm-3way/bicubic-fovea10")}
    rows, samples = [], {}  # samples[(candidate, pair)] = source -> arrays
    started = time.time()
    for pair in pairs:
        calib, real = matching_calibration(pair)
        disps = {}
        for name, cfg in cands.items():
            result = run_pipeline(pair.left, pair.right, calib, **cfg)
            d = result.disparity.values
            m = disparity_metrics(d, pair.gt)
            rows.append({"pair": pair.name, "candidate": name, "bad3": m["bad3"], "bad3_valid": m["bad3_valid"],
                         "density": m["density"], "epe": m["epe"], "total_s": result.timings_s["total"],
                         "fovea_area_fraction": result.config.get("fovea_area_fraction")})
            samples[(name, pair.name)] = samples_of(result, pair, calib)
            if real:
                disps[name] = d
        if disps:
            fair = far_field_common(disps, pair.gt, calib, FAR_PX)
            for row in rows:
                if row["pair"] == pair.name and row["candidate"] in fair:
                    row.update(fair[row["candidate"]])
        print(f"{pair.name}: {time.time() - started:.0f} s", flush=True)

    # time per 640x400 frame, rounds of every candidate so drift hits all alike
    left, right, tcalib = motorcycle_640x400()
    base = {"enhance": "none", "matcher": "sgbm-3way", "upscale": "none"}
    timed = {n: [] for n in cands}
    timed["_base"] = []
    area = {}
    for name, cfg in list(cands.items()):  # warm-up: model sessions, caches
        area[name] = run_pipeline(left, right, tcalib, **cfg).config.get("fovea_area_fraction")
    for _ in range(args.repeats):
        for name, cfg in [("_base", base), *cands.items()]:
            t0 = time.perf_counter()
            run_pipeline(left, right, tcalib, **cfg)
            timed[name].append(time.perf_counter() - t0)
    times = {n: 1000 * statistics.median(v) for n, v in timed.items()}
    base_ms = times.pop("_base")

    names = list(cands)
    all_pairs = [p.name for p in pairs]
    summary = summarise(rows, names, all_pairs, times, base_ms, area)
    chosen = choose(summary, cands)
    folds = []
    for held in all_pairs:
        rest = [p for p in all_pairs if p != held]
        pick = choose(summarise(rows, names, rest, times, base_ms), cands)
        folds.append({"held_out": held, **pick})
    agreement = {k: sum(f[k] == chosen[k] for f in folds) for k in chosen}
    shipped = {k: next((n for n, c in cands.items() if same_config(c, {**PRESETS[k]})), None) for k in PRESETS}

    # uncertainty: fit on every candidate's pixels; leave-one-out coverage of each preset
    items = list(samples.items())
    full_table = uncertainty.fit_table([s for _, s in items])
    cov_rows = []
    for preset, cand in chosen.items():
        for held in all_pairs:
            table = uncertainty.fit_table([s for (n, p), s in items if p != held])
            loo, n = coverage(table, samples[(cand, held)])
            ins, _ = coverage(full_table, samples[(cand, held)])
            cov_rows.append({"preset": preset, "candidate": cand, "pair": held, "coverage_loo": loo,
                             "coverage_in_sample": ins, "pixels": n})
    if args.write_table:
        path = Path(uncertainty.__file__).with_name("uncertainty_table.json")
        path.write_text(json.dumps(full_table, indent=1) + "\n")
        uncertainty.shipped_table.cache_clear()

    payload = {"environment": environment(), "far_threshold_px": FAR_PX, "repeats": args.repeats,
               "candidates": cands, "rows": rows, "summary": summary, "time_640x400_ms": times,
               "base_sgbm3way_ms": base_ms, "chosen": chosen, "folds": folds, "fold_agreement": agreement,
               "shipped_presets": shipped, "coverage": cov_rows, "uncertainty_table": full_table}
    md = markdown(payload)
    write_results(args.out, "bench_presets", payload, md)
    if args.docs:
        args.docs.write_text(md)
    print(md)


def markdown(p: dict) -> str:
    s, chosen = p["summary"], p["chosen"]
    role = {v: k for k, v in chosen.items()}
    srows = [{"candidate": n, "chosen as": role.get(n, ""), "bad3": v["bad3"], "density": v["density"],
              "far_common": v["far_common"], "far_all": v["far_all"], "ms_640x400": v["time_ms"],
              "x_sgbm3way": v["ratio"], "sr_area": v.get("fovea_area_640x400")} for n, v in s.items()]
    out = [
        "# Presets: what `--preset fast|hawk|best` run, and how they were chosen", "",
        "Generated by `python benchmarks/bench_presets.py --write-table` on every GT pair of ../shared/data "
        f"({', '.join(sorted({r['pair'] for r in p['rows']}))}); this 2-core shared machine, "
        f"{p['environment'].get('date_utc', '')}.", "",
        "| preset | enhance | matcher | deep fovea | needs |", "|---|---|---|---|---|",
    ]
    for k, c in PRESETS.items():
        fovea = "none" if not c["fovea_px"] else (f"{c['upscale']} x2 on far tiles, d <= {c['fovea_px']:g} px, "
                                                  f"{c['fovea_matcher'] or c['matcher']}")
        needs = "the HITNet ONNX model (`HAWKSTEREO_HITNET`)" if "hitnet" in c["matcher"] else "nothing"
        out.append(f"| `{k}` | {c['enhance']} | {c['matcher']} | {fovea} | {needs} |")
    out += ["", "`hawkstereo depth L R --calib C` with no stage options runs `hawk`: the best classic pipeline, "
            "which needs no model file.", "",
            "## Rules (fixed before the run)", "",
            "- **fast**: the quickest native classic candidate (no upscaling, no model) within 1 bad-3 point of the "
            "best of them.",
            "- **hawk**: no model file; within 0.5 bad-3 points of the best classic mean bad-3 and at most 5x native "
            "SGBM 3-way's time per 640x400 frame: the lowest mean far-field error at common coverage "
            "(ties within 0.05 points: the quicker).",
            "- **best**: any candidate within 0.5 bad-3 points of the lowest mean bad-3: the lowest mean far-field "
            "error at common coverage.", "",
            f"Chosen: fast = `{chosen['fast']}`, hawk = `{chosen['hawk']}`, best = `{chosen['best']}`. "
            f"Shipped in `hawkstereo.presets.PRESETS`: {p['shipped_presets']}.", "",
            "Leave-one-out (the rule applied to 5 of the 6 pairs; folds that pick the same candidate: "
            + ", ".join(f"{k} {v}/{len(p['folds'])}" for k, v in p["fold_agreement"].items()) + "):", "",
            markdown_table(p["folds"], ["held_out", "fast", "hawk", "best"]), "",
            "## Every candidate (means over the pairs)", "",
            "bad3: % of GT pixels off by > 3 px, invalid counted as bad; density %; far_common: median relative "
            f"depth error (%) on far pixels (GT disparity <= {p['far_threshold_px']:g} px) that every candidate "
            "gave a depth to; far_all: the same over all far pixels with an invalid pixel counted as 100 % (far "
            "pairs: Motorcycle, ETH3D); ms_640x400: median time per 640x400 frame; x_sgbm3way: ratio to native "
            f"SGBM 3-way ({p['base_sgbm3way_ms']:.1f} ms) measured in the same run; sr_area: fraction of the 640x400 "
            "frame the deep fovea super-resolved and matched (its far tiles).", "",
            markdown_table(srows, ["candidate", "chosen as", "bad3", "density", "far_common", "far_all", "ms_640x400",
                                   "x_sgbm3way", "sr_area"]), "",
            "## Per pair (the chosen presets and native SGBM / SGBM 3-way)", ""]
    keep = set(chosen.values()) | {"none/sgbm", "none/sgbm-3way"}
    prow = [{**r, "candidate": r["candidate"] + (f" ({role[r['candidate']]})" if r["candidate"] in role else "")}
            for r in p["rows"] if r["candidate"] in keep]
    out += [markdown_table(prow, ["pair", "candidate", "bad3", "bad3_valid", "density", "far_rel_err_common",
                                  "far_rel_err_all", "far_common_coverage", "total_s", "fovea_area_fraction"]), ""]
    out += ["## Learned near + deep fovea far, and tiles at the image's own resolution against squeezing", "",
            "HITNet squeezed into its 240x320 input (`hitnet`), the same fused with the SGBM 3-way deep fovea "
            "(`+sgbm-3way/bicubic-fovea10`: the deep value where both say far and agree within 2 px, weight ramped "
            "over fovea +- 2 px), HITNet on overlapping 240x320 tiles at full resolution (`hitnet-tiled`), and the "
            "tiles fused with the deep fovea.", ""]
    lrows = [r for r in p["rows"] if "hitnet" in r["candidate"] and r["candidate"].startswith("none/")]
    out += [markdown_table(lrows, ["pair", "candidate", "bad3", "density", "far_rel_err_common", "far_rel_err_all",
                                   "total_s"]), ""]
    out += ["## Uncertainty: is the true depth within 2 sigma?", "",
            "`PipelineResult.depth_sigma_m` = Z^2 sigma_d / (f B), sigma_d from the pixel's source and the local "
            "roughness of the disparity map (`hawkstereo.uncertainty`). Coverage = % of valid GT pixels with "
            "|Z - Z_gt| <= 2 sigma_Z (exactly: |D - D_gt| D / D_gt <= 2 sigma_d), the table fitted on the other "
            "five pairs (leave-one-out) and on all six (in-sample). Target 90-98 %.", "",
            markdown_table(p["coverage"], ["preset", "pair", "coverage_loo", "coverage_in_sample", "pixels"]), ""]
    for preset in chosen:
        vals = [r["coverage_loo"] for r in p["coverage"] if r["preset"] == preset]
        out.append(f"- {preset}: leave-one-out coverage {min(vals):.1f}-{max(vals):.1f} %, mean {np.mean(vals):.1f} %")
    t = p["uncertainty_table"]["sources"]
    out += ["", "sigma_d (native px) per roughness bin (edges "
            + ", ".join(str(e) for e in p["uncertainty_table"]["roughness_edges_px"]) + " px):", "",
            "| source | " + " | ".join(f"b{i}" for i in range(len(next(iter(t.values()))["sigma_d_px"]))) + " |",
            "|---|" + "---|" * len(next(iter(t.values()))["sigma_d_px"])]
    for name, v in t.items():
        out.append(f"| {name} | " + " | ".join(f"{x:.2f}" for x in v["sigma_d_px"]) + " |")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    main()
