"""The map on Dask: ``hawkstereo map --scheduler`` (and ``--tile-frames``) in-process and on a LocalCluster of 1
and 2 workers.

``hawkstereo bench map --dask`` maps the real sequences (EuRoC V1_01 micro, Karlsruhe 0023) with their truth
poses and the default settings, each setting ``repeats`` times, interleaved (local, 1 worker, 2 workers, then
again) so the machine's other load falls on all alike; it reports the median frames/s over the whole
`build_map` call (the cluster's start-up included: a map is one call), the client's fusion time per frame (what
the cluster cannot take), and whether each map is the in-process one voxel for voxel. The same three with the
map in tiles of `TILE_FRAMES` frames (tiles.py: matched and fused on the workers, merged on the client), whose
map differs by the carving across tiles: its points and carved voxels against the one-run map's. Writes
map_dask.json/.md.
"""

from __future__ import annotations

import os
import statistics
import time
from pathlib import Path

from hawkstereo.bench.batch import SETTINGS as DEPTH_SETTINGS

TILE_FRAMES = 15  # EuRoC micro's 29 frames: two tiles, one for each of two workers
# (label, scheduler, workers, tile frames)
SETTINGS = tuple((s.label, s.scheduler, s.workers, None) for s in DEPTH_SETTINGS) + tuple(
    (f"{s.label}, tiles of {TILE_FRAMES}", s.scheduler, s.workers, TILE_FRAMES) for s in DEPTH_SETTINGS
)

SEQUENCES = (
    ("EuRoC V1_01 (micro)", "euroc_V1_01_easy_micro"),
    ("Karlsruhe 2010_03_09_0023", "karlsruhe_2010_03_09_drive_0023"),
)


def _sorted_map(result):
    import numpy as np

    order = np.lexsort(result.xyz.T)  # the hash map lists its voxels in no fixed order
    return result.xyz[order], result.n_frames[order]


def _one_map(path: Path, scheduler: str, workers: int | None, tile_frames: int | None) -> tuple[dict, object]:
    from hawkstereo.mapping.build import MapConfig, build_map
    from hawkstereo.sequences import open_sequence

    seq = open_sequence(path)
    start, cpu = time.perf_counter(), time.process_time()
    result = build_map(seq, MapConfig(poses="gt", scheduler=scheduler, workers=workers, tile_frames=tile_frames))
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    frames = len(result.frames)
    run = {
        "frames": frames,
        "wall_s": wall,
        "frames_per_s": frames / wall,
        "client_cpu_s_per_frame": cpu / frames,  # the client's own CPU (in-process: the matching too)
        "fuse_ms_per_frame": 1000 * statistics.median(r["fuse_s"] for r in result.frames),
        "depth_computed": result.stats["depth_computed"],
        "points": len(result.xyz),
        "voxels_carved": result.stats["voxels_carved"],
    }
    return run, _sorted_map(result)


def run_dask(data_root: Path, repeats: int = 2, log=print) -> dict:
    import numpy as np

    rows = []
    load_before = os.getloadavg()[0]
    for name, folder in SEQUENCES:
        path = Path(data_root) / folder
        if not path.is_dir():
            log(f"{name}: {path} not found, skipped")
            continue
        runs, maps = {s[0]: [] for s in SETTINGS}, {}
        for _ in range(repeats):
            for label, *setting in SETTINGS:
                run, fused = _one_map(path, *setting)
                runs[label].append(run)
                maps.setdefault(label, fused)
                log(f"{name}, {label}: {run['frames_per_s']:.2f} frames/s")
        local = SETTINGS[0][0]
        local_xyz, local_seen = maps[local]
        base = statistics.median(r["frames_per_s"] for r in runs[local])
        for label, _, _, tile_frames in SETTINGS:
            mine = runs[label]
            xyz, seen = maps[label]
            same = xyz.shape == local_xyz.shape and np.array_equal(xyz, local_xyz) and np.array_equal(seen, local_seen)
            fps = statistics.median(r["frames_per_s"] for r in mine)
            rows.append(
                {
                    "sequence": name,
                    "setting": label,
                    "tile_frames": tile_frames,
                    "frames": mine[0]["frames"],
                    "frames_per_s": fps,
                    "x_in_process": fps / base,
                    "client_cpu_s_per_frame": statistics.median(r["client_cpu_s_per_frame"] for r in mine),
                    "fuse_ms_per_frame": statistics.median(r["fuse_ms_per_frame"] for r in mine),
                    "same_map_as_in_process": bool(same),
                    "points": mine[0]["points"],
                    "points_x_in_process": mine[0]["points"] / runs[local][0]["points"],
                    "voxels_carved": mine[0]["voxels_carved"],
                    "runs_frames_per_s": [round(r["frames_per_s"], 3) for r in mine],
                }
            )
    load = {"before": round(load_before, 2), "after": round(os.getloadavg()[0], 2)}
    return {"repeats": repeats, "load_average": load, "rows": rows}


COLUMNS = {
    "sequence": "sequence",
    "setting": "depth computed",
    "frames": "frames",
    "frames_per_s": "frames/s (median)",
    "x_in_process": "x in-process",
    "client_cpu_s_per_frame": "client CPU s/frame",
    "fuse_ms_per_frame": "fusion ms/frame (client)",
    "same_map_as_in_process": "same map",
    "points_x_in_process": "points x in-process",
    "voxels_carved": "voxels carved",
    "runs_frames_per_s": "runs",
}


def dask_markdown(payload: dict, command: str) -> str:
    from hawkstereo.report import markdown_table

    env, load = payload["environment"], payload["load_average"]
    return (
        "# The map on Dask: its depth, and the map in tiles\n\n"
        f"`{command}`; {env['cpu_count']} cores ({env['processor']}), 1-min load average {load['before']} before / "
        f"{load['after']} after (other jobs shared the machine: frames/s are what this load left). Truth poses, "
        f"the default settings, median of {payload['repeats']} interleaved runs; a run is the whole map call, "
        "the cluster's start-up included. Without tiles the frames' depth runs on the workers and the fusion on "
        "the client in frame order, so the map is the same voxel for voxel. With tiles (`--tile-frames`) each tile "
        "is matched and fused on a worker and the client merges them; a tile's rays carve only its own voxels.\n\n"
        + markdown_table(payload["rows"], list(COLUMNS), list(COLUMNS.values()), digits=3)
    )


def write_dask(out: Path, payload: dict, command: str) -> None:
    from hawkstereo.report import environment, write_results

    write_results(out, "map_dask", payload, dask_markdown({"environment": environment(), **payload}, command))
