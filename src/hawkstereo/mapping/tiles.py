"""A map built in tiles: runs of consecutive frames, each fused on its own, merged by the same engines.

`hawkstereo map --tile-frames N` splits the frames into runs of N. Each run (a tile) is matched and fused by
`frames.fuse_frames` into its own voxel map, 2D rays and TSDF: on a Dask worker when ``--scheduler`` names a
cluster (the tile's matching and fusion both run there, so the fusion, the client's bottleneck when only the
depth is spread out (docs/map_dask.md), is spread too), else one after another in this process. The client
merges the tiles in frame order through each engine's ``absorb``: frame counts, weighted sums, the rays'
lowest heights and the TSDF's weighted means add up as if one map had integrated every frame.

What a tiled map gives up: free-space carving across tiles (a tile's rays carve only the voxels its own frames
saw), and poses refined against the map (ICP, `--consistency`), which need the map of every frame before:
a tiled run takes gt, vo, vio or imu poses. A tile that fails as a whole (a worker lost) is reported with
its frames in ``skipped`` and the map of the others is still written.
"""

from __future__ import annotations

import time
from dataclasses import replace

from hawkstereo.errors import HawkStereoError


def tile_runs(indices: list[int], tile_frames: int) -> list[list[int]]:
    """The frames in runs of ``tile_frames`` (the last may be shorter)."""
    if tile_frames < 1:
        raise HawkStereoError(f"--tile-frames {tile_frames}: a tile needs at least 1 frame")
    return [indices[i : i + tile_frames] for i in range(0, len(indices), tile_frames)]


def fuse_tile(seq, indices: list[int], config, gate, source: str, prior, progress=None) -> dict:
    """One tile from its frames to its engines' states (numpy, so it travels back from a Dask worker)."""
    from hawkstereo.mapping.frames import fuse_frames, matched_frames

    start = time.perf_counter()
    local = replace(config, scheduler="local", tile_frames=None)  # within a tile: one process, frame order
    with matched_frames(seq, indices, local, gate) as matched:
        fused = fuse_frames(seq, indices, matched, local, source, prior, progress)
    return {
        "vmap": fused.vmap.state(),
        "rays": fused.rays.state(),
        "tsdf": fused.tsdf.state() if fused.tsdf is not None else None,
        "used": fused.used[indices],
        "frames": fused.frames,
        "skipped": fused.skipped,
        "first_cloud": fused.first_cloud,
        "calib": fused.calib,
        "time_s": time.perf_counter() - start,
    }


def fuse_tiles(seq, indices: list[int], config, gate, source: str, prior, progress=None):
    """`frames.fuse_frames` over tiles of ``config.tile_frames`` frames, merged: (Fused, where it ran)."""
    from hawkstereo.cluster import close_client, open_client, worker_threads
    from hawkstereo.mapping.frames import Fused, tick

    if source.endswith("icp") or config.consistency:
        what = f"--poses {source}" if source.endswith("icp") else "--consistency"
        raise HawkStereoError(
            f"--tile-frames: {what} needs the map of every frame before each one, which a tile does not hold; "
            "use poses that do not depend on the map (gt, vo, vio, imu) or map without tiles"
        )
    runs = tile_runs(indices, config.tile_frames)
    merged = Fused.empty(seq, config, tiles=[])
    client, how = open_client(config.scheduler, config.workers)
    try:
        if client is None:
            tiles = (
                _attempt(lambda run=run: fuse_tile(seq, run, config, gate, source, prior, progress)) for run in runs
            )
        else:
            from hawkstereo.pipeline import warm_stages

            client.run(warm_stages, config.pipeline, worker_threads(client, config.scheduler))
            remote = client.scatter(seq, broadcast=True)
            futures = [client.submit(fuse_tile, remote, run, config, gate, source, prior, pure=False) for run in runs]
            tiles = (_attempt(future.result) for future in futures)  # merged in frame order as they come
        for run, tile in zip(runs, tiles):
            _absorb(merged, seq, run, tile)
            if client is not None:
                for _ in run:
                    tick(progress)
    finally:
        close_client(client, config.scheduler)
    return merged, f"{how}; {len(runs)} tiles of up to {config.tile_frames} frames"


def _attempt(run) -> dict | str:
    """The tile, or why it failed as a whole (its frames' own failures are already in its ``skipped``)."""
    try:
        return run()
    except HawkStereoError as exc:
        return str(exc)
    except Exception as exc:  # noqa: BLE001 - a lost worker or a tile's crash must not lose the other tiles
        return f"{type(exc).__name__}: {exc}"


def _absorb(merged, seq, run: list[int], tile: dict | str) -> None:
    entry = {"first_frame": run[0], "last_frame": run[-1]}
    if isinstance(tile, str):
        merged.skipped += [{"frame": k, "file": str(seq.left_paths[k]), "reason": f"tile failed: {tile}"} for k in run]
        merged.tiles.append({**entry, "failed": tile})
        return
    merged.vmap.absorb(tile["vmap"])
    merged.rays.absorb(tile["rays"])
    if merged.tsdf is not None and tile["tsdf"] is not None:
        merged.tsdf.absorb(tile["tsdf"])
    merged.used[run] = tile["used"]
    merged.frames += tile["frames"]
    merged.skipped += tile["skipped"]
    if merged.first_cloud is None:
        merged.first_cloud = tile["first_cloud"]
    if merged.calib is None:
        merged.calib = tile["calib"]
    merged.tiles.append({**entry, "frames_used": len(tile["frames"]), "time_s": tile["time_s"]})
