"""Is the x2 grid's far-field gain horizontal? A lead for `hawk`'s cost on the orchards (docs/fovea_tiles.md).

    python benchmarks/x2_across.py [SHARED_DATA] [SYNTH_ORCHARD_DIR] [OUT_DIR]

Over whole frames (not the deep fovea: no tiles, no gate), on the presets' pairs that have a far field: SGBM 3-way
at native resolution; on bicubic x2 views (both axes, the fovea's grid, block means back to native); and on views
x2 across only (x1 down, a 7 or 9 px window, column pairs averaged back). Far-field median relative depth error on
the pixels all four gave a depth to (`metrics.far_field_common`), and time per native pixel. Writes
OUT_DIR/x2_across.json and .md (default out/x2_across).
"""

import json
import statistics
import sys
import time
from functools import partial
from pathlib import Path

import cv2
import numpy as np

from hawkstereo.bench.presets import load_pairs, set_of
from hawkstereo.evaluation import matching_calibration
from hawkstereo.metrics import far_field_common
from hawkstereo.report import markdown_table
from hawkstereo.types import Disparity


def sgbm(left, right, ndisp: float, block: int, speckle: int) -> np.ndarray:
    m = cv2.StereoSGBM_create(
        0, 16 * int(np.ceil(ndisp / 16)), block, 8 * block**2, 32 * block**2, 1, 63, 10, speckle, 2,
        cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )  # fmt: skip
    raw = m.compute(left, right)
    d = raw.astype(np.float32) / 16
    d[raw < 0] = np.nan
    return d


def native(left, right, ndisp):
    return sgbm(left, right, ndisp, 5, 100)


def both(left, right, ndisp):
    up = [cv2.resize(v, None, fx=2, fy=2, interpolation=cv2.INTER_CUBIC) for v in (left, right)]
    return Disparity(sgbm(*up, 2 * ndisp, 11, 400), 2.0).to_native(left.shape).values


def across(left, right, ndisp, block):
    up = [cv2.resize(v, None, fx=2, fy=1, interpolation=cv2.INTER_CUBIC) for v in (left, right)]
    d = sgbm(*up, 2 * ndisp, block, 200)
    w = left.shape[1]
    a, b = d[:, 0 : 2 * w : 2], d[:, 1 : 2 * w : 2]
    return np.where(np.isfinite(a) & np.isfinite(b), (a + b) / 4, np.nan).astype(np.float32)


CASES = {
    "native": native,
    "x2 both axes": both,
    "x2 across, 7 px": partial(across, block=7),
    "x2 across, 9 px": partial(across, block=9),
}


def main(data: Path, synthetic: Path, out: Path) -> None:
    rows, ns = [], {k: [] for k in CASES}
    for pair in load_pairs(data, synthetic, smoke=False):
        calib, real = matching_calibration(pair)
        if not real:
            continue
        ndisp = calib.max_disparity or pair.left.shape[1] / 8
        disps = {}
        for name, fn in CASES.items():
            start = time.perf_counter()
            disps[name] = fn(pair.left, pair.right, ndisp)
            ns[name].append((time.perf_counter() - start) / pair.left.size * 1e9)
        fair = far_field_common(disps, pair.gt, calib, 10.0)
        if np.isfinite(fair["native"]["far_rel_err_common"]):
            rows.append({"pair": pair.name, **{k: v["far_rel_err_common"] for k, v in fair.items()}})
    sets = {s: [r for r in rows if set_of(r["pair"]) == s] for s in ("real", "synthetic")}
    summary = [
        {"pair": f"mean, {s} ({len(v)} pairs)", **{k: statistics.mean(r[k] for r in v) for k in CASES}}
        for s, v in sets.items()
        if v
    ]
    summary.append({"pair": "ns per native pixel (median)", **{k: statistics.median(v) for k, v in ns.items()}})
    out.mkdir(parents=True, exist_ok=True)
    (out / "x2_across.json").write_text(json.dumps({"rows": rows, "summary": summary}, indent=1))
    page = "# x2 across only against x2 both ways (far-field error %, whole frames)\n\n" + markdown_table(
        rows + summary, ["pair", *CASES], digits=3
    )
    (out / "x2_across.md").write_text(page)
    print(page)


if __name__ == "__main__":
    args = [Path(a) for a in sys.argv[1:]]
    defaults = [Path("../shared/data"), Path("data/synth_orchard"), Path("out/x2_across")]
    main(*(args + defaults[len(args) :]))
