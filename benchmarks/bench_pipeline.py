"""Per-stage time of the classical pipeline on a 640x400 pair (the OAK-D 400P grid).

Medians over repeats, and ratios to native SGBM measured in the same process (the machine is
shared and noisy: absolute numbers drift, ratios much less). Writes JSON + markdown.

    python benchmarks/bench_pipeline.py [--repeats 7] [--out out/bench_pipeline]
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path


from hawkstereo.datasets import motorcycle_640x400
from hawkstereo.pipeline import run_pipeline
from hawkstereo.report import markdown_table, write_results

CONFIGS = [(m, u) for u in ("none", "bicubic", "lanczos") for m in ("bm", "sgbm", "sgbm-3way", "sgbm-hh4")]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--out", type=Path, default=Path("out/bench_pipeline"))
    args = parser.parse_args(argv)

    left, right, calib = motorcycle_640x400()
    rows = []
    for matcher, upscale in CONFIGS:
        runs = [run_pipeline(left, right, calib, matcher=matcher, upscale=upscale).timings_s
                for _ in range(args.repeats)]
        row = {"matcher": matcher, "upscale": upscale}
        for stage in ("upscale", "match", "total"):
            row[f"{stage}_ms"] = 1000 * statistics.median(r[stage] for r in runs)
        rows.append(row)
    from hawkstereo.presets import PRESETS
    from hawkstereo.stereo.learned import default_hitnet_path

    for name, preset in PRESETS.items():  # the presets, timed the same way (best only with its model)
        if "hitnet" in preset["matcher"] and not default_hitnet_path().is_file():
            continue
        runs = [run_pipeline(left, right, calib, preset=name).timings_s for _ in range(args.repeats)]
        row = {"matcher": f"preset {name}", "upscale": preset["upscale"]}
        for stage in ("upscale", "match", "total"):
            row[f"{stage}_ms"] = 1000 * statistics.median(r.get(stage, 0.0) for r in runs)
        rows.append(row)
    base = next(r["total_ms"] for r in rows if r["matcher"] == "sgbm" and r["upscale"] == "none")
    base3 = next(r["total_ms"] for r in rows if r["matcher"] == "sgbm-3way" and r["upscale"] == "none")
    for row in rows:
        row["ratio_to_sgbm"] = row["total_ms"] / base
        row["ratio_to_sgbm3way"] = row["total_ms"] / base3
    md = ("Median of %d runs, 640x400 grey pair (Motorcycle resampled), this machine.\n\n" % args.repeats
          + markdown_table(rows, ["matcher", "upscale", "upscale_ms", "match_ms", "total_ms", "ratio_to_sgbm",
                                 "ratio_to_sgbm3way"]))
    write_results(args.out, "bench_pipeline", {"repeats": args.repeats, "rows": rows}, md)
    print(md)


if __name__ == "__main__":
    main()
