"""Enhancement only where it pays: choose `enhance.adaptive`'s threshold by leave-one-out, and score it.

``hawkstereo bench adaptive``: every real GT pair of ../shared/data as lit (AdirondackE is its real
re-exposure) and with each of `bench.relight`'s changes on the right view, plus the rendered orchard
pairs of ``--synthetic`` (lit alike: one exposure for both views), each matched by native SGBM 3-way
with no enhancement and with HEHDR. Per case: the views' `lighting_mismatch` and both bad-3.

The threshold is the one that minimises the mean bad-3 of "HEHDR above it, nothing below" with the two
sets (real, synthetic) weighted alike, as bench presets weighs them; it is chosen again with each group
held out (a real pair with all its relit variants, or one rendered pose in all its lightings) and the
held-out cases are scored with their fold's threshold. Reported: the folds' thresholds, and on the
held-out cases the mean bad-3 where the views are lit alike (against native SGBM 3-way) and the share of
HEHDR's gain kept where they differ. Writes ``adaptive.json`` and ``adaptive.md`` under ``--out``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import click
import numpy as np

from hawkstereo.bench import data_option, docs_option, out_option, publish, synthetic_option

CHANGES = ("none", "exposure0.4", "exposure2.5", "gamma0.5", "gamma2.0", "vignette", "gradient", "shadows")
MATCHER = "sgbm-3way"


@dataclass(frozen=True)
class CaseRow:
    pair: str
    group: str  # held out together
    kind: str  # "real" or "synthetic": the two sets weigh alike
    change: str  # "none" where the views are lit alike as recorded; "real" for a real re-exposure
    mismatch: float
    bad3_none: float
    bad3_hehdr: float

    @property
    def lit_alike(self) -> bool:
        return self.change == "none"


def _cases(data: Path, synthetic: Path | None):
    from hawkstereo.bench.lighting import REAL_CHANGED_GT
    from hawkstereo.bench.relight import apply_change
    from hawkstereo.datasets import gt_pairs, synthetic_orchard_pairs

    for pair in gt_pairs(data):
        changes = ("real",) if pair.name in REAL_CHANGED_GT else CHANGES
        for change in changes:
            right = pair.right if change in ("none", "real") else apply_change(pair.right, change, pair=pair.name)
            group = pair.name.removesuffix("E") if change == "real" else pair.name  # AdirondackE with Adirondack
            yield pair, right, change, group, "real"
    if synthetic is not None and Path(synthetic).is_dir():
        for pair in synthetic_orchard_pairs(synthetic):
            yield pair, pair.right, "none", pair.name.split("/")[0], "synthetic"


def run_cases(data: Path, synthetic: Path | None, log=print) -> list[CaseRow]:
    from hawkstereo.enhance.adaptive import lighting_mismatch
    from hawkstereo.evaluation import matching_calibration
    from hawkstereo.metrics import disparity_metrics
    from hawkstereo.pipeline import prepare_pair, run_pipeline
    from hawkstereo.settings import PipelineSettings

    rows = []
    for pair, right, change, group, kind in _cases(data, synthetic):
        calib, _ = matching_calibration(pair)
        grey_left, grey_right = prepare_pair(pair.left, right, calib)
        bad3 = {}
        for enhance in ("none", "hehdr"):
            settings = PipelineSettings(preset=None, enhance=enhance, matcher=MATCHER, upscale="none")
            result = run_pipeline(pair.left, right, calib, settings)
            bad3[enhance] = disparity_metrics(result.disparity.values, pair.gt)["bad3"]
        mismatch = lighting_mismatch(grey_left, grey_right)
        rows.append(CaseRow(pair.name, group, kind, change, mismatch, bad3["none"], bad3["hehdr"]))
        log(f"{pair.name} {change}: mismatch {mismatch:.3f}, bad-3 none {bad3['none']:.2f}, hehdr {bad3['hehdr']:.2f}")
    return rows


NO_GT_PAIRS = ("oakd_stereodemo", "ardvo_vineyard_olive_examples")  # NAME_left.* / NAME_right.* image pairs
NO_GT_SEQUENCES = ("euroc_V1_01_easy_micro", "karlsruhe_2010_03_09_drive_0023")
SEQUENCE_FRAMES = 5  # frames spread over each sequence


def recording_mismatches(data: Path) -> list[dict]:
    """The mismatch, hence the choice, on the real recordings without GT: what the default does there."""
    import cv2

    from hawkstereo.enhance.adaptive import choose_enhancer
    from hawkstereo.pipeline import prepare_pair
    from hawkstereo.sequences import open_sequence

    out = []
    for folder in NO_GT_PAIRS:
        for left_path in sorted((Path(data) / folder).glob("*_left.*")):
            right_path = left_path.with_name(left_path.name.replace("_left", "_right"))
            left, right = (cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in (left_path, right_path))
            if left is not None and right is not None and left.shape == right.shape:
                mismatch = choose_enhancer(left, right)[1]
                out.append({"recording": f"{folder}/{left_path.stem.removesuffix('_left')}", "mismatch": mismatch})
    for folder in NO_GT_SEQUENCES:
        if (Path(data) / folder).is_dir():
            seq = open_sequence(Path(data) / folder)
            for index in np.linspace(0, len(seq) - 1, SEQUENCE_FRAMES).astype(int):
                left, right = prepare_pair(*seq.read(int(index)), seq.calib)
                out.append({"recording": f"{folder}#{index}", "mismatch": choose_enhancer(left, right)[1]})
    return out


def gated(row: CaseRow, threshold: float) -> float:
    return row.bad3_hehdr if row.mismatch > threshold else row.bad3_none


def set_mean(rows, value) -> float:
    """The mean over the sets (real, synthetic) of each set's mean of ``value(row)``."""
    sets = {}
    for row in rows:
        sets.setdefault(row.kind, []).append(value(row))
    return float(np.mean([np.mean(v) for v in sets.values()]))


def best_threshold(rows) -> float:
    """The threshold with the lowest set-weighted mean bad-3: midpoints between the cases' mismatches
    (and both ends); ties go to the larger threshold (HEHDR on fewer pairs)."""
    values = sorted({r.mismatch for r in rows})
    candidates = [0.0] + [(a + b) / 2 for a, b in zip(values, values[1:])] + [values[-1] + 1.0]
    return min(candidates, key=lambda t: (round(set_mean(rows, lambda r: gated(r, t)), 9), -t))


def leave_one_out(rows) -> tuple[dict, list[tuple[CaseRow, float]]]:
    """Each group's threshold chosen without it, and every case with the threshold of its fold."""
    folds, held = {}, []
    for group in sorted({r.group for r in rows}):
        threshold = best_threshold([r for r in rows if r.group != group])
        folds[group] = threshold
        held += [(r, threshold) for r in rows if r.group == group]
    return folds, held


def summarise(rows, shipped: float) -> dict:
    folds, held = leave_one_out(rows)
    out = {"threshold_all": best_threshold(rows), "shipped_threshold": shipped, "folds": folds, "sets": {}}
    for kind in sorted({r.kind for r in rows}):
        alike = [(r, t) for r, t in held if r.kind == kind and r.lit_alike]
        differ = [(r, t) for r, t in held if r.kind == kind and not r.lit_alike]
        entry = {"lit_alike_cases": len(alike), "differ_cases": len(differ)}
        if alike:
            entry |= {
                "alike_bad3_native": float(np.mean([r.bad3_none for r, _ in alike])),
                "alike_bad3_hehdr": float(np.mean([r.bad3_hehdr for r, _ in alike])),
                "alike_bad3_gated": float(np.mean([gated(r, t) for r, t in alike])),
                "alike_worst_gated_minus_native": float(max(gated(r, t) - r.bad3_none for r, t in alike)),
            }
        if differ:
            gain_hehdr = float(np.mean([r.bad3_none - r.bad3_hehdr for r, _ in differ]))
            gain_gated = float(np.mean([r.bad3_none - gated(r, t) for r, t in differ]))
            entry |= {"differ_gain_hehdr": gain_hehdr, "differ_gain_gated": gain_gated}
            entry["differ_gain_kept"] = gain_gated / gain_hehdr if gain_hehdr > 0 else None
        out["sets"][kind] = entry
    recorded = [r for r in rows if r.change in ("none", "real")]  # bench presets' own pairs, as recorded
    out["as_recorded_set_mean_bad3"] = {
        "native": set_mean(recorded, lambda r: r.bad3_none),
        "hehdr": set_mean(recorded, lambda r: r.bad3_hehdr),
        "auto": set_mean(recorded, lambda r: gated(r, shipped)),
    }
    shipped_alike = [r for r in rows if r.lit_alike]
    out["shipped_alike_enhanced"] = sum(r.mismatch > shipped for r in shipped_alike)
    out["shipped_alike_cases"] = len(shipped_alike)
    return out


def report_markdown(payload: dict) -> str:
    from hawkstereo.report import markdown_table

    s = payload["summary"]
    lines = [
        "# Enhancement only where it pays (`hawkstereo bench adaptive`)\n",
        f"Threshold on all cases: {s['threshold_all']:.4f}; shipped (`enhance.adaptive.MISMATCH_THRESHOLD`): "
        f"{s['shipped_threshold']:g}. Native SGBM 3-way, bad-3 % (invalid counted bad).\n",
        "The pairs as recorded (bench presets' pairs), SGBM 3-way, mean of the two sets' mean bad-3: "
        + ", ".join(f"{k} {v:.2f}" for k, v in s["as_recorded_set_mean_bad3"].items())
        + ".\n",
        "## Leave-one-out, held-out cases\n",
        markdown_table([{"set": k, **v} for k, v in s["sets"].items()], ["set", *_SET_KEYS], digits=3),
        "## Folds (threshold chosen without the group)\n",
        markdown_table([{"group": g, "threshold": t} for g, t in s["folds"].items()], ["group", "threshold"], digits=4),
        "## Real recordings without GT: what the default chooses\n",
        markdown_table(payload.get("recordings", []), ["recording", "mismatch", "enhanced"], digits=3),
        "## Cases\n",
        markdown_table(
            sorted(payload["rows"], key=lambda r: r["mismatch"]),
            ["pair", "change", "mismatch", "bad3_none", "bad3_hehdr"],
            digits=3,
        ),
    ]
    return "\n".join(lines)


_SET_KEYS = (
    "lit_alike_cases",
    "alike_bad3_native",
    "alike_bad3_hehdr",
    "alike_bad3_gated",
    "alike_worst_gated_minus_native",
    "differ_cases",
    "differ_gain_hehdr",
    "differ_gain_gated",
    "differ_gain_kept",
)


@click.command("adaptive")
@out_option("bench_adaptive")
@data_option("folder holding the GT pairs")
@synthetic_option()
@docs_option("docs", "also write bench_adaptive.json and adaptive.md here")
def bench_adaptive_command(out, data, synthetic, docs):
    """Choose and score the lit-alike threshold of `--enhance auto` by leave-one-out (docs/hehdr.md)."""
    from hawkstereo.enhance.adaptive import MISMATCH_THRESHOLD

    rows = run_cases(data, synthetic, log=lambda m: click.echo(m, err=True))
    payload = {"rows": [asdict(r) for r in rows], "summary": summarise(rows, MISMATCH_THRESHOLD)}
    payload["recordings"] = [{**r, "enhanced": r["mismatch"] > MISMATCH_THRESHOLD} for r in recording_mismatches(data)]
    payload["synthetic"] = str(synthetic) if synthetic else None
    markdown = report_markdown(payload)
    publish(out, docs, "bench_adaptive", "adaptive.md", payload, markdown)
    click.echo(markdown)
