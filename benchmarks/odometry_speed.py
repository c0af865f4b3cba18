"""Frames per second of `--poses vo` and `vio` on one sequence, with SGBM 3-way's time as the machine's yardstick.

    python benchmarks/odometry_speed.py [SEQUENCE] [OUT_DIR] [ROUNDS]

SEQUENCE: a recording `hawkstereo map` reads (default: bench map's 640x400 orderly noon 1 m pass in
.hawkstereo_cache/map_sequences). Every frame is read once first (the file cache), then each round times
`estimate_trajectory` with and without the IMU's factors (wall and CPU time a frame) and SGBM 3-way's compute
on the first frame (median of 9), so a time measured on other cores can be compared as a ratio. Writes
OUT_DIR/odometry_speed.json and .md (default out/odometry_speed). docs/odometry.md quotes its run.
"""

import json
import statistics
import sys
import time
from pathlib import Path

from hawkstereo.bench.cost import baseline_sgbm
from hawkstereo.mapping.odometry import estimate_trajectory
from hawkstereo.report import environment, markdown_table
from hawkstereo.sequences import open_sequence

DEFAULT = Path(".hawkstereo_cache/map_sequences/orderly_noon_h1_f36_spp32")


def timed(fn) -> tuple[float, float]:
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - wall, time.process_time() - cpu


def main(sequence: Path, out: Path, rounds: int) -> None:
    seq = open_sequence(sequence)
    n = len(seq)
    for i in range(n):
        seq.read(i)
    left, right = seq.read(0)
    sgbm = baseline_sgbm(left, seq.calib)  # the pipeline's defaults over its own range
    samples = {"vo": [], "vio": [], "sgbm": []}
    keyframes = None
    for _ in range(rounds):
        result = None

        def vo():
            nonlocal result
            result = estimate_trajectory(seq)

        samples["vo"].append(timed(vo))
        samples["vio"].append(timed(lambda: estimate_trajectory(seq, vio=True)))
        samples["sgbm"].append(statistics.median(timed(lambda: sgbm.compute(left, right))[0] for _ in range(9)))
        keyframes = len(result.keyframes)
    rows = [
        {
            "poses": name,
            "ms_per_frame": 1000 * statistics.median(w for w, _ in samples[name]) / n,
            "cpu_ms_per_frame": 1000 * statistics.median(c for _, c in samples[name]) / n,
        }
        for name in ("vo", "vio")
    ]
    sgbm_ms = 1000 * statistics.median(samples["sgbm"])
    for row in rows:
        row["frames_per_s"] = 1000 / row["ms_per_frame"]
        row["x_sgbm3way"] = row["ms_per_frame"] / sgbm_ms
    env = environment()
    payload = {"sequence": str(sequence), "frames": n, "size": list(left.shape), "keyframes": keyframes,
               "rounds": rounds, "sgbm3way_ms_first_frame": sgbm_ms, "rows": rows, "environment": env}  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    (out / "odometry_speed.json").write_text(json.dumps(payload, indent=1))
    page = (
        f"# Odometry speed\n\n{sequence.name}: {n} frames {left.shape[1]}x{left.shape[0]}, {keyframes} keyframes; "
        f"medians of {rounds} rounds; SGBM 3-way {sgbm_ms:.1f} ms on its first frame; {env['date_utc']}, "
        f"{env['cpu_count']} cores.\n\n"
        + markdown_table(rows, ["poses", "ms_per_frame", "cpu_ms_per_frame", "frames_per_s", "x_sgbm3way"], digits=1)
    )
    (out / "odometry_speed.md").write_text(page)
    print(page)


if __name__ == "__main__":
    args = sys.argv[1:]
    main(
        Path(args[0]) if args else DEFAULT,
        Path(args[1]) if len(args) > 1 else Path("out/odometry_speed"),
        int(args[2]) if len(args) > 2 else 3,
    )
