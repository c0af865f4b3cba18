"""A 2D occupancy grid for a robot's planner (ROS map-server format) and a height raster, from the fused map.

Free space comes from the frames' rays: per frame (`FreeRays.add`, one hash update of the cells the rays
cross: flat in the map's size) each cell keeps the lowest height a ray crossed it at. At the end
(`occupancy_grid`), per cell of ``cell_m``:

- the local ground is the centre of the ground layer of the map's points in each ``ground_tile_m`` tile
  (`_tile_ground`), capped by the median of the 3x3 tiles around it (a crown's underside in one tile does
  not lift it) and filled from the nearest tile where a tile saw no ground;
- **occupied**: at least one map point between ``band_m`` above the local ground and the rig's height
  above it (the camera's median height above the local ground along the path, plus ``clearance_m``);
- **free**: not occupied, and crossed by a ray within ``band_m`` of the local ground (a standing obstacle
  would have stopped it) or holding ground points only;
- **unknown** otherwise (kept unknown: nothing seen there).

`write_ros_map` writes ``map.pgm`` + ``map.yaml`` as Nav2's map server reads them (trinary: 0 occupied,
254 free, 205 unknown; origin = the lower-left cell's corner); `write_height_raster` a 16-bit PNG of the
highest point above the local ground in millimetres, with a JSON that says so.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

FREE, OCCUPIED, UNKNOWN = 0, 1, 2
PGM_VALUES = {FREE: 254, OCCUPIED: 0, UNKNOWN: 205}  # map_server trinary with negate 0


class FreeRays:
    """Per x-y cell of ``cell_m`` (global integer indices), the lowest height at which a frame's ray crossed it."""

    def __init__(self, cell_m: float = 0.1, capacity: int = 1 << 14):
        self.cell_m = float(cell_m)
        self._hash = self._make(capacity)

    @staticmethod
    def _make(capacity: int):
        import open3d as o3d

        c = o3d.core
        return c.HashMap(int(capacity), c.int32, (2,), c.float32, (1,), c.Device("CPU:0"))

    @property
    def capacity(self) -> int:
        """Cells the hash map holds before it grows (`fusion.grown`)."""
        return int(self._hash.capacity())

    def add(self, camera_xyz: np.ndarray, points_world: np.ndarray, low_m: float = 0.3, range_m: float = 20.0) -> int:
        """One frame: the cells crossed by the last stretch of each ray (to points within ``range_m``), where
        it is at most ``low_m`` above the point it ends on, with the ray's height there. A ray that ends on
        the ground crosses the cells before it low, where a standing obstacle would have stopped it; one that
        ends on a box's top or in a crown stays high over what lies under it, and proves nothing there."""
        if len(points_world) == 0:
            return 0
        c = self.cell_m
        cam = np.asarray(camera_xyz, np.float64)
        p = np.asarray(points_world[::3], np.float64)  # a frame puts many points in each cell: a third will do
        # beyond range_m a stereo depth is known to decimetres, and a ray's last stretch is metres long (74 m
        # reach on Karlsruhe: 56 M samples a frame)
        p = p[np.hypot(p[:, 0] - camera_xyz[0], p[:, 1] - camera_xyz[1]) <= range_m]
        if not len(p):
            return 0
        cells = np.floor(p[:, :2] / c).astype(np.int64)
        key = (cells[:, 0] << 32) + (cells[:, 1] & 0xFFFFFFFF)
        # one ray per end cell, to its lowest point; the points are in pixel order, so neighbours share an
        # end cell: the lowest of each run first (its first lowest point), then the sort over the runs
        runs = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
        run_of = np.repeat(np.arange(len(runs)), np.diff(np.r_[runs, len(key)]))
        lowest = np.flatnonzero(p[:, 2] == np.minimum.reduceat(p[:, 2], runs)[run_of])
        lowest = lowest[np.r_[True, run_of[lowest][1:] != run_of[lowest][:-1]]]
        order = lowest[np.lexsort((p[lowest, 2], key[lowest]))]
        first = order[np.r_[True, key[order][1:] != key[order][:-1]]]
        ends = p[first]
        drop = np.maximum(cam[2] - ends[:, 2], 1e-6)
        t0 = np.clip(1.0 - low_m / drop, 0.0, 1.0)  # where the ray comes within low_m of its end's height
        span = (1.0 - t0) * np.hypot(ends[:, 0] - cam[0], ends[:, 1] - cam[1])
        steps = np.maximum(np.ceil(span / (c / 2)).astype(np.int64), 1) + 1
        ray = np.repeat(np.arange(len(ends)), steps)
        k = np.arange(steps.sum()) - np.repeat(np.cumsum(steps) - steps, steps)
        t = t0[ray] + (1.0 - t0)[ray] * k / (steps - 1)[ray]
        # the samples axis by axis (the same sums as cam + t (end - cam) on Nx3 arrays, a third of the memory
        # traffic: this is the fusion's largest step on a 640x400 orchard frame)
        sx, sy = (np.floor((cam[i] + t * (ends[:, i] - cam[i])[ray]) / c).astype(np.int64) for i in (0, 1))
        skey = (sx << 32) + (sy & 0xFFFFFFFF)
        # a ray's samples lie half a cell apart, so neighbours share a cell: the lowest of each run first,
        # then the lowest per cell over the runs (a sort of a few times fewer keys)
        runs = np.flatnonzero(np.r_[True, skey[1:] != skey[:-1]])
        run_low = np.minimum.reduceat(cam[2] + t * (ends[:, 2] - cam[2])[ray], runs)
        order = np.argsort(skey[runs], kind="stable")
        first = np.flatnonzero(np.r_[True, np.diff(skey[runs][order]) != 0])
        lowest = np.minimum.reduceat(run_low[order], first)
        pick = runs[order][first]
        ids = np.ascontiguousarray(np.c_[sx[pick], sy[pick]].astype(np.int32))
        self._lower(ids, lowest)
        return len(ids)

    def _lower(self, cells: np.ndarray, heights: np.ndarray) -> None:
        from hawkstereo.mapping.fusion import activate, grown

        self._hash = grown(self._hash, len(cells), self._make)
        b = activate(self._hash, cells, np.inf)
        low = self._hash.value_tensor().numpy()
        low[b, 0] = np.minimum(low[b, 0], heights)

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """The crossed cells (int32 Nx2) and their lowest ray heights: what ``absorb`` takes."""
        from hawkstereo.mapping.fusion import hash_entries

        keys, (low,) = hash_entries(self._hash)
        return keys, low[:, 0]

    def absorb(self, state: tuple[np.ndarray, np.ndarray]) -> None:
        """Add another tile's rays: each cell keeps the lower of the two heights, as if one map had seen both."""
        cells, heights = state
        if len(cells):
            self._lower(cells, heights)

    def cells(self) -> tuple[np.ndarray, np.ndarray]:
        """All crossed cells (int64 Nx2) and the lowest height a ray crossed each at."""
        buf = self._hash.active_buf_indices().numpy().astype(np.int64)
        return self._hash.key_tensor().numpy()[buf].astype(np.int64), self._hash.value_tensor().numpy()[buf, 0]


@dataclass
class OccupancyGrid:
    cells: np.ndarray  # H x W uint8: FREE, OCCUPIED, UNKNOWN; row 0 at the lowest y
    height_m: np.ndarray  # H x W float32: highest map point above the local ground (NaN: no point)
    ground_m: np.ndarray  # H x W float32: the local ground's height
    origin: tuple[int, int]  # global cell indices (x, y) of cells[0, 0]
    cell_m: float
    rig_height_m: float
    band_m: float

    def counts(self) -> dict:
        return {
            name: int((self.cells == v).sum())
            for name, v in (("free", FREE), ("occupied", OCCUPIED), ("unknown", UNKNOWN))
        }


# The ground layer's centre, not its low tail: each tile's heights from its 5th percentile up to GROUND_LAYER_M,
# binned at GROUND_BIN_M and smoothed over about the depth noise; the densest bin is the ground. The 5th
# percentile alone sits about 1.6 sigma of the depth noise below the ground (12 cm on the rendered 1 m passes),
# which lifted the ground's own noise into the trunk and obstacle bands.
GROUND_LAYER_M = 0.5
GROUND_BIN_M = 0.01
_GROUND_SMOOTH = np.array([1.0, 2.0, 3.0, 4.0, 3.0, 2.0, 1.0])  # about +-3 cm at 1 cm bins


def tile_low_tail(xyz: np.ndarray, tile_m: float, lo: np.ndarray, shape: tuple[int, int]):
    """Each point's tile (flat index) and each tile's 5th height percentile (NaN where a tile holds no point)."""
    t = np.floor(xyz[:, :2] / tile_m).astype(np.int64) - lo
    flat = t[:, 0] * shape[1] + t[:, 1]
    order = np.lexsort((xyz[:, 2], flat))
    flat_sorted, z_sorted = flat[order], xyz[order, 2]
    starts = np.flatnonzero(np.r_[True, flat_sorted[1:] != flat_sorted[:-1]])
    ends = np.r_[starts[1:], len(flat_sorted)]
    low = np.full(shape[0] * shape[1], np.nan)
    low[flat_sorted[starts]] = z_sorted[starts + ((ends - starts - 1) * 0.05).astype(np.int64)]
    return flat, low


def capped_and_filled(ground: np.ndarray) -> np.ndarray:
    """Tiles' ground capped 0.3 m above the median of the 3x3 tiles around (a crown's underside is not ground),
    holes from the nearest tile."""
    from scipy import ndimage

    filled = np.where(np.isfinite(ground), ground, np.nanmedian(ground))
    med = ndimage.generic_filter(filled, np.median, size=3, mode="nearest")
    ground = np.where(np.isfinite(ground), np.minimum(ground, med + 0.3), np.nan)
    holes = ~np.isfinite(ground)
    if holes.any() and (~holes).any():
        _, (ii, jj) = ndimage.distance_transform_edt(holes, return_indices=True)
        ground = ground[ii, jj]
    return ground


def _tile_ground(xyz: np.ndarray, tile_m: float, lo: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Ground height per tile: the densest height of the tile's lowest layer (above), capped and filled."""
    from scipy import ndimage

    flat, low = tile_low_tail(xyz, tile_m, lo, shape)
    nbins = int(round(GROUND_LAYER_M / GROUND_BIN_M))
    rel = (xyz[:, 2] - low[flat]) / GROUND_BIN_M
    layer = (rel >= 0) & (rel < nbins)
    hist = np.bincount(flat[layer] * nbins + rel[layer].astype(np.int64), minlength=low.size * nbins)
    hist = ndimage.convolve1d(hist.reshape(low.size, nbins).astype(np.float64), _GROUND_SMOOTH, axis=1, mode="constant")
    peak = low + (np.argmax(hist, axis=1) + 0.5) * GROUND_BIN_M
    # the mean of the heights under the smoothing window at the peak: exact on an exact ground, not a bin centre
    near = np.abs(xyz[:, 2] - peak[flat]) <= GROUND_BIN_M * len(_GROUND_SMOOTH) / 2
    count = np.bincount(flat[near], minlength=low.size)
    ground = np.where(count > 0, np.bincount(flat[near], xyz[near, 2], low.size) / np.maximum(count, 1), low)
    return capped_and_filled(ground.reshape(shape))


class LocalGround:
    """The ground's height per ``tile_m`` tile of a map (`_tile_ground`): slopes and uneven rows, not one plane."""

    def __init__(self, xyz: np.ndarray, tile_m: float = 1.0, ground_tiles=None):
        from hawkstereo.errors import HawkStereoError

        xyz = np.asarray(xyz, np.float64)
        xyz = xyz[np.isfinite(xyz).all(axis=1)]
        if len(xyz) < 50:
            raise HawkStereoError(f"the local ground needs at least 50 map points, got {len(xyz)}")
        self.tile_m = float(tile_m)
        t = np.floor(xyz[:, :2] / tile_m).astype(np.int64)
        self.lo = t.min(axis=0)
        shape = tuple(int(v) for v in t.max(axis=0) - self.lo + 1)
        self.tiles = (ground_tiles or _tile_ground)(xyz, tile_m, self.lo, shape)

    def at(self, xy: np.ndarray) -> np.ndarray:
        """Ground height under each x-y (beyond the map: the nearest tile)."""
        t = np.floor(np.asarray(xy, np.float64).reshape(-1, 2) / self.tile_m).astype(np.int64) - self.lo
        t = np.clip(t, 0, np.array(self.tiles.shape) - 1)
        return self.tiles[t[:, 0], t[:, 1]]


def occupancy_grid(
    map_xyz: np.ndarray,
    rays: FreeRays | None,
    camera_positions: np.ndarray,
    *,
    band_m: float = 0.2,
    clearance_m: float = 0.1,
    ground_tile_m: float = 1.0,
    rig_height_m: float | None = None,
    ground_tiles=None,
) -> OccupancyGrid:
    """The grid at ``rays.cell_m`` (see the module's text); ``rig_height_m`` overrides the measured one;
    ``ground_tiles``: another estimator of `_tile_ground`'s signature (a benchmark's baseline)."""
    cell = rays.cell_m if rays is not None else 0.1
    xyz = np.asarray(map_xyz, np.float64)
    cams = np.asarray(camera_positions, np.float64).reshape(-1, 3)
    free_cells, low = rays.cells() if rays is not None else (np.zeros((0, 2), np.int64), np.zeros(0))
    pts = np.floor(xyz[:, :2] / cell).astype(np.int64)
    allc = np.concatenate([pts, free_cells, np.floor(cams[:, :2] / cell).astype(np.int64)])
    lo, hi = allc.min(axis=0), allc.max(axis=0)
    shape = tuple(int(v) for v in hi - lo + 1)  # (nx, ny)
    ratio = max(int(round(ground_tile_m / cell)), 1)
    tlo = np.floor_divide(lo, ratio)
    tshape = tuple(int(v) for v in np.floor_divide(hi, ratio) - tlo + 1)
    tiles = (ground_tiles or _tile_ground)(xyz, ratio * cell, tlo, tshape) if len(xyz) else np.zeros(tshape)
    gx, gy = np.meshgrid(np.arange(shape[0]) + lo[0], np.arange(shape[1]) + lo[1], indexing="ij")
    ground = tiles[np.floor_divide(gx, ratio) - tlo[0], np.floor_divide(gy, ratio) - tlo[1]]
    ci = pts - lo
    h = xyz[:, 2] - ground[ci[:, 0], ci[:, 1]]
    if rig_height_m is None:
        cc = np.floor(cams[:, :2] / cell).astype(np.int64) - lo
        rig_height_m = float(np.median(cams[:, 2] - ground[cc[:, 0], cc[:, 1]]))
    top = max(rig_height_m, band_m) + clearance_m
    height = np.full(shape, -np.inf)
    np.maximum.at(height, (ci[:, 0], ci[:, 1]), h)
    obstacle = np.zeros(shape, bool)
    band = (h >= band_m) & (h <= top)
    obstacle[ci[band, 0], ci[band, 1]] = True
    free = np.zeros(shape, bool)
    if len(free_cells):
        fc = free_cells - lo
        crossed_low = low - ground[fc[:, 0], fc[:, 1]] <= band_m  # a ray crossed below the band: nothing stands
        free[fc[crossed_low, 0], fc[crossed_low, 1]] = True
    free |= np.isfinite(height) & (height < band_m)  # ground seen, nothing in the band
    grid = np.full(shape, UNKNOWN, np.uint8)
    grid[free] = FREE
    grid[obstacle] = OCCUPIED
    height = np.where(np.isfinite(height), height, np.nan).astype(np.float32)
    # stored as rows = y, columns = x
    return OccupancyGrid(
        grid.T.copy(),
        height.T.copy(),
        ground.T.astype(np.float32),
        (int(lo[0]), int(lo[1])),
        cell,
        rig_height_m,
        band_m,
    )


def write_ros_map(out: Path, grid: OccupancyGrid, stem: str = "map") -> list[str]:
    """``stem.pgm`` (P5, top row = highest y) and ``stem.yaml`` for Nav2/ROS map_server."""
    from hawkstereo.imageio import atomic_write_bytes, atomic_write_text

    out = Path(out)
    pixels = np.zeros(grid.cells.shape, np.uint8)
    for value, grey in PGM_VALUES.items():
        pixels[grid.cells == value] = grey
    pixels = pixels[::-1]  # image rows run downwards, y upwards
    h, w = pixels.shape
    atomic_write_bytes(out / f"{stem}.pgm", f"P5\n{w} {h}\n255\n".encode() + pixels.tobytes())
    ox, oy = grid.origin[0] * grid.cell_m, grid.origin[1] * grid.cell_m
    yaml = (
        f"image: {stem}.pgm\nmode: trinary\nresolution: {grid.cell_m:.4f}\norigin: [{ox:.4f}, {oy:.4f}, 0.0]\n"
        "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    atomic_write_text(out / f"{stem}.yaml", yaml)
    return [f"{stem}.pgm", f"{stem}.yaml"]


def read_ros_map(yaml_path: Path) -> tuple[np.ndarray, dict]:
    """The grid (FREE/OCCUPIED/UNKNOWN, row 0 at the lowest y) and the yaml's fields, as a map server reads them."""
    import yaml

    meta = yaml.safe_load(Path(yaml_path).read_text())
    raw = Path(yaml_path).with_name(meta["image"]).read_bytes()
    header = raw.split(b"\n", 3)
    w, h = (int(v) for v in header[1].split())
    pixels = np.frombuffer(header[3], np.uint8, w * h).reshape(h, w)[::-1]
    occ = (255 - pixels.astype(float)) / 255.0  # negate 0: darker is more occupied
    cells = np.full((h, w), UNKNOWN, np.uint8)
    cells[occ > meta["occupied_thresh"]] = OCCUPIED
    cells[occ < meta["free_thresh"]] = FREE
    return cells, meta


def write_height_raster(out: Path, grid: OccupancyGrid, stem: str = "map_height") -> list[str]:
    """``stem.png``: 16-bit, the highest map point above the local ground in mm (0 = no point, 1 = at or below the
    ground), rows = y downwards like map.pgm; ``stem.json`` says so, with the grid's origin and the ground."""
    from hawkstereo.imageio import atomic_write_text, write_image

    out = Path(out)
    h = grid.height_m[::-1]
    mm = np.where(np.isfinite(h), np.clip(np.round(np.nan_to_num(h) * 1000), 1, 65535), 0).astype(np.uint16)
    write_image(out / f"{stem}.png", mm)
    meta = {
        "image": f"{stem}.png",
        "encoding": "uint16 millimetres above the local ground of the highest map point in the cell; 0 = no point",
        "resolution_m": grid.cell_m,
        "origin_m": [grid.origin[0] * grid.cell_m, grid.origin[1] * grid.cell_m],
        "rows": "top row = highest y (as map.pgm)",
        "rig_height_m": grid.rig_height_m,
        "obstacle_band_m": [grid.band_m, grid.rig_height_m],
        "ground_m": {
            "min": float(np.nanmin(grid.ground_m)),
            "median": float(np.nanmedian(grid.ground_m)),
            "max": float(np.nanmax(grid.ground_m)),
        },
        "cells": grid.counts(),
    }
    atomic_write_text(out / f"{stem}.json", json.dumps(meta, indent=1) + "\n")
    return [f"{stem}.png", f"{stem}.json"]


def score_occupancy(grid: OccupancyGrid, truth: OccupancyGrid, trunks: np.ndarray | None = None) -> dict:
    """Share of the truly free cells called free and of the truly occupied called occupied (over the cells the
    two grids share; ``truth`` from exact depth and poses), and of the true trunks (x, y, z, radius rows) whose
    cell is called occupied."""
    if grid.cell_m != truth.cell_m:
        raise ValueError("grids of different resolutions")

    def at(g: OccupancyGrid, ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
        jx, jy = ix - g.origin[0], iy - g.origin[1]
        ok = (jx >= 0) & (jy >= 0) & (jx < g.cells.shape[1]) & (jy < g.cells.shape[0])
        out = np.full(ix.shape, UNKNOWN, np.uint8)
        out[ok] = g.cells[jy[ok], jx[ok]]
        return out

    iy, ix = np.mgrid[0 : truth.cells.shape[0], 0 : truth.cells.shape[1]]
    ix, iy = ix.ravel() + truth.origin[0], iy.ravel() + truth.origin[1]
    t, p = truth.cells.ravel(), at(grid, ix, iy)
    share = lambda mask, value: float(np.mean(p[mask] == value)) if mask.any() else None  # noqa: E731
    out = {
        "cells_truly_free": int((t == FREE).sum()),
        "cells_truly_occupied": int((t == OCCUPIED).sum()),
        "free_called_free": share(t == FREE, FREE),
        "free_called_occupied": share(t == FREE, OCCUPIED),
        "occupied_called_occupied": share(t == OCCUPIED, OCCUPIED),
        "occupied_called_free": share(t == OCCUPIED, FREE),
    }
    if trunks is not None and len(trunks):
        # a trunk's cells: those within its radius (and half a cell's diagonal) of its centre; the centre cell
        # itself lies inside the wood, where no ray reaches
        c = grid.cell_m
        seen, hit = [], []
        for x, y, _, r in np.asarray(trunks, np.float64)[:, :4]:
            span = np.arange(np.floor((x - r - c) / c), np.floor((x + r + c) / c) + 1).astype(np.int64)
            gx, gy = np.meshgrid(
                span, np.arange(np.floor((y - r - c) / c), np.floor((y + r + c) / c) + 1).astype(np.int64)
            )
            near = np.hypot((gx + 0.5) * c - x, (gy + 0.5) * c - y) <= r + c * 0.71
            gx, gy = gx[near], gy[near]
            seen.append(bool((at(truth, gx, gy) == OCCUPIED).any()))
            hit.append(bool((at(grid, gx, gy) == OCCUPIED).any()))
        seen, hit = np.array(seen), np.array(hit)
        out["trunks_in_view"] = int(seen.sum())  # the exact depth's grid holds the trunk
        out["trunks_called_occupied"] = float(hit[seen].mean()) if seen.any() else None
    return out


def truth_occupancy(seq, cell_m: float, max_depth_m: float, step: int = 2, **kwargs) -> OccupancyGrid | None:
    """The same grid from a synthetic sequence's exact depth and poses: the truth the map's grid is scored against."""
    from hawkstereo.mapping.evaluate import true_points

    if not seq.depth_paths or seq.truth_poses is None:
        return None
    rays, clouds, cams = FreeRays(cell_m), [], []
    for k in range(len(seq)):
        frame = true_points(seq, k, max_depth_m, step)
        if frame is None:
            continue
        world, pose = frame[3], seq.truth_poses[k]
        rays.add(pose[:3, 3], world)
        clouds.append(world)
        cams.append(pose[:3, 3])
    if not clouds:
        return None
    return occupancy_grid(np.concatenate(clouds), rays, np.array(cams), **kwargs)


def occupancy_summary(seq, result) -> tuple[dict, OccupancyGrid | None]:
    """map.json's ``occupancy`` for a built map (with the score against the truth where the sequence has exact
    depth), and the grid."""
    used = [f["frame"] for f in result.frames]
    cams = result.poses[used, :3, 3]
    if result.free_rays is None or not len(result.xyz):
        return {"written": False, "reason": "no map points"}, None
    grid = occupancy_grid(result.xyz, result.free_rays, cams)
    info = {"cell_m": grid.cell_m, "rig_height_m": grid.rig_height_m, "band_m": grid.band_m, **grid.counts()}
    truth = truth_occupancy(seq, grid.cell_m, result.frames[0]["max_range_m"], rig_height_m=grid.rig_height_m)
    if truth is not None:
        trunks = None
        if seq.trunks_path is not None:
            from hawkstereo.mapping.trunks import read_trunks_csv

            t = read_trunks_csv(seq.trunks_path)
            trunks = np.column_stack([t.x, t.y, t.z_base, t.radius])
        info["score"] = score_occupancy(grid, truth, trunks)
    return info, grid


def occupancy_outputs(out: Path, seq, result) -> tuple[list[str], dict, OccupancyGrid | None]:
    """map.pgm/.yaml and map_height.png/.json for a built map, ``occupancy_summary``'s dict, and the grid."""
    info, grid = occupancy_summary(seq, result)
    if grid is None:
        return [], info, None
    return write_ros_map(out, grid) + write_height_raster(out, grid), info, grid
