"""`hawkstereo batch` throughput: in-process, and a Dask LocalCluster of 1 and 2 worker processes.

A synthetic 640x400 (OAK-D 400P) folder sequence of textured, shifted pairs, SGBM; each setting is
run ``--repeats`` times into a fresh output folder and the median frames/s is reported. The time
counts from the first frame submitted to the last written (the cluster's start-up, about a second,
is measured apart). Writes JSON + markdown.

    python benchmarks/bench_batch.py [--frames 32] [--repeats 3] [--matcher sgbm] [--out out/bench_batch]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from hawkstereo.batch import run_batch
from hawkstereo.calib import StereoCalibration, write_middlebury_calib
from hawkstereo.imageio import write_image
from hawkstereo.report import environment, markdown_table, write_results


def make_sequence(root: Path, frames: int, size=(640, 400), disparity=24) -> Path:
    rng = np.random.default_rng(0)
    for k in range(frames):
        wide = cv2.GaussianBlur(rng.random((size[1], size[0] + disparity)).astype(np.float32), (0, 0), 1.5)
        wide = cv2.normalize(wide, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
        write_image(root / "left" / f"{k:05d}.png", wide[:, : size[0]])
        write_image(root / "right" / f"{k:05d}.png", wide[:, disparity:])
    write_middlebury_calib(StereoCalibration(450.0, 450.0, size[0] / 2, size[1] / 2, 0.075, width=size[0],
                                             height=size[1], max_disparity=64), root / "calib.txt")
    return root


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=32)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--matcher", default="sgbm")
    parser.add_argument("--out", type=Path, default=Path("out/bench_batch"))
    args = parser.parse_args(argv)
    settings = {"enhance": "none", "upscale": "none", "matcher": args.matcher, "matcher_params": {},
                "fovea_px": None, "max_depth_m": None, "check_rectified": False}
    load_before = os.getloadavg()[0]  # other work on the machine skews worker scaling: recorded with the result
    work = Path(tempfile.mkdtemp(prefix="bench_batch_"))
    try:
        source = make_sequence(work / "seq", args.frames)
        rows = []
        for label, scheduler, workers in (("local (in-process)", "local", None), ("dask, 1 worker", "processes", 1),
                                          ("dask, 2 workers", "processes", 2)):
            rates, totals = [], []
            for r in range(args.repeats):
                out = work / f"out_{scheduler}_{workers}_{r}"
                start = time.perf_counter()
                summary = run_batch(source, out, settings, scheduler=scheduler, workers=workers, progress=False)
                totals.append(time.perf_counter() - start)
                assert summary["done"] == args.frames, summary["failures"]
                rates.append(args.frames / summary["wall_s"])
                shutil.rmtree(out)
            rows.append({"setting": label, "frames_per_s": statistics.median(rates),
                         "total_s": statistics.median(totals), "runs": rates})
        one = next(r for r in rows if r["setting"] == "dask, 1 worker")["frames_per_s"]
        for row in rows:
            row["speedup_vs_1_worker"] = row["frames_per_s"] / one
    finally:
        shutil.rmtree(work, ignore_errors=True)
    env = environment()
    load = {"before": round(load_before, 2), "after": round(os.getloadavg()[0], 2)}
    md = (f"Batch throughput, {args.frames} frames 640x400, `{args.matcher}`, median of {args.repeats} runs, "
          f"{env['cpu_count']} CPU cores ({env['processor']}, Python {env['python']}), 1-min load average "
          f"{load['before']} before / {load['after']} after:\n\n"
          + markdown_table(rows, ["setting", "frames_per_s", "speedup_vs_1_worker", "total_s"],
                           ["setting", "frames/s", "x 1 worker", "total s (incl. start-up)"]))
    write_results(args.out, "bench_batch", {"frames": args.frames, "matcher": args.matcher, "load_average": load, "rows": rows}, md)
    print(md)


if __name__ == "__main__":
    main()
