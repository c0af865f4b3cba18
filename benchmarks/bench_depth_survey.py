"""`hawkstereo depth` on every calibrated real pair in the shared data: points, density, depth.

No GT here (that is `hawkstereo eval`): this checks the whole path to a PLY on real recordings
and records how many points and what depths come out. Writes JSON + markdown.

    python benchmarks/bench_depth_survey.py [--data ../shared/data] [--enhance none] [--upscale none]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from rich.progress import track

from hawkstereo.cli import main as hawkstereo
from hawkstereo.report import markdown_table, write_results


def calibrated_pairs(data: Path):
    for scene in sorted((data / "middeval3_trainingQ").glob("*/calib.txt")):
        d = scene.parent
        yield f"MiddEval3Q-{d.name}", d / "im0.png", d / "im1.png", scene
    if (data / "eth3d_two_view" / "playground").is_dir():
        d = data / "eth3d_two_view" / "playground"
        yield "ETH3D-playground", d / "im0.png", d / "im1.png", d / "calib.txt"
    oak = data / "oakd_stereodemo"
    for left in sorted(oak.glob("*_left.png")):
        yield f"OAK-D-{left.name[:-9]}", left, left.with_name(left.name.replace("_left", "_right")), \
            oak / "stereodemo_calibration.json"
    ka = data / "karlsruhe_2010_03_09_drive_0023"
    for left in sorted((ka / "images").glob("I1_*.png"))[:3]:
        yield f"Karlsruhe-{left.stem[3:]}", left, left.with_name("I2" + left.name[2:]), ka / "calib.txt"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("../shared/data"))
    parser.add_argument("--out", type=Path, default=Path("out/depth_survey"))
    parser.add_argument("--enhance", default="none")
    parser.add_argument("--upscale", default="none")
    parser.add_argument("--matcher", default="sgbm")
    args = parser.parse_args(argv)
    rows = []
    for name, left, right, calib in track(list(calibrated_pairs(args.data)), description="depth"):
        out = args.out / name
        code = hawkstereo(["depth", str(left), str(right), "--calib", str(calib), "--out", str(out),
                           "--enhance", args.enhance, "--upscale", args.upscale, "--matcher", args.matcher])
        row = {"pair": name, "exit": code}
        if code == 0:
            summary = json.loads((out / "summary.json").read_text())
            depth = np.load(out / "depth.npy")
            row.update(points=summary["points"], density=100 * summary["density"],
                       median_depth_m=summary["median_depth_m"],
                       p95_depth_m=float(np.nanpercentile(depth, 95)), total_ms=1000 * summary["timings_s"]["total"])
        rows.append(row)
    md = (f"`hawkstereo depth --enhance {args.enhance} --upscale {args.upscale} --matcher {args.matcher}`\n\n"
          + markdown_table(rows, ["pair", "exit", "points", "density", "median_depth_m", "p95_depth_m", "total_ms"]))
    write_results(args.out, "depth_survey", {"config": vars(args) | {"data": str(args.data), "out": str(args.out)},
                                             "rows": rows}, md)
    print(md)


if __name__ == "__main__":
    main()
