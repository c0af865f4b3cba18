"""What limits the trunks: the same detector and score on the map of the true depth and on the stereo map.

``hawkstereo bench trunks`` maps each sequence twice with its truth poses: once from the rendered true depth
(every pixel within the stereo map's reach, fused by the same `VoxelMap` and the two-frame rule), once from
the default pipeline (`build_map`); both go through `trunks.detect_trunks` and `score_trunks`, scored on issue
18's population (the visible trunks within `trunks.NEAR_PATH_M` of the path; targets: precision >= 0.9,
recall >= 0.6, median position error <= 5 cm, radius error <= 2 cm). Beside them, the stereo depth error on
the pixels of trunks (true surface points within 2 cm of a true trunk, 0.2-1.5 m up) against the other pixels
nearer than 3 m, on every sixth frame. Sequences: the rendered row passes of `bench.odometry` (320x200, 8 spp)
and the 1 m passes of `bench.map` (640x400, 32 spp). Writes map_trunks.json/.md.
"""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from hawkstereo.bench import out_option, table_page, write_page
from hawkstereo.options import cache_option

MAP_CASES = ("orderly_noon_h1", "orderly_mixed_h1")  # bench.map's 1 m passes (names without frames and spp)


def sequences(cache: Path) -> list[Path]:
    from hawkstereo.bench.map import SYNTHETIC, ensure_sequence
    from hawkstereo.bench.odometry import HALF_SIZE_ROWS, ensure_path_sequence

    rows = [ensure_path_sequence(c, cache) for c in HALF_SIZE_ROWS]
    return rows + [ensure_sequence(c, cache) for c in SYNTHETIC if c.name.rsplit("_f", 1)[0] in MAP_CASES]


def true_depth_map(seq, frames: list[int], reach_m: float, voxel_m: float, min_frames: int):
    """The map of the sequence's true depth (truth poses), every pixel within ``reach_m``."""
    from hawkstereo.mapping.evaluate import true_points
    from hawkstereo.mapping.fusion import VoxelMap

    vmap = VoxelMap(voxel_m)
    for k in frames:
        world = true_points(seq, k, reach_m)[3]
        vmap.integrate(world, np.full(len(world), 128.0), None, seq.truth_poses[k][:3, 3])
    xyz, _, seen = vmap.points(min_frames)
    return xyz, seen


def trunk_pixel_errors(seq, table: np.ndarray, every: int = 6) -> dict:
    """|stereo depth - true depth| on trunk pixels and on the other pixels nearer than 3 m (default pipeline), and
    the signed median disparity error (stereo - truth, px) on trunk pixels and on the others, within 6 m."""
    from hawkstereo.mapping.evaluate import true_points
    from hawkstereo.pipeline import run_pipeline
    from hawkstereo.settings import PipelineSettings

    kwargs = PipelineSettings().pipeline_kwargs(check_rectification=False)
    fb = seq.calib.fx * seq.calib.baseline_m  # depth -> disparity
    on, off, on_px, off_px = [], [], [], []
    for k in range(0, len(seq), every):
        left, right = seq.read(k)
        depth = run_pipeline(left, right, seq.calib, **kwargs).depth_m
        rows, cols, true_z, world = true_points(seq, k, 6.0)
        gap = np.hypot(world[:, None, 0] - table[None, :, 0], world[:, None, 1] - table[None, :, 1]) - table[None, :, 3]
        trunk = (np.abs(gap).min(axis=1) < 0.02) & (world[:, 2] > 0.2) & (world[:, 2] < 1.5)
        error = np.abs(depth[rows, cols] - true_z)
        ok = np.isfinite(error)
        on.append(error[trunk & ok])
        off.append(error[~trunk & ok & (true_z < 3.0)])
        # signed, in disparity: a bias of the matcher on trunks (toward the background behind them) shows here
        signed = fb / depth[rows, cols] - fb / true_z
        on_px.append(signed[trunk & ok])
        off_px.append(signed[~trunk & ok])
    on, off = np.concatenate(on), np.concatenate(off)
    on_px, off_px = np.concatenate(on_px), np.concatenate(off_px)
    return {
        "trunk_disparity_bias_px": float(np.median(on_px)),
        "other_disparity_bias_px": float(np.median(off_px)),
        "trunk_pixels": int(len(on)),
        "trunk_error_median_m": float(np.median(on)),
        "trunk_error_p90_m": float(np.percentile(on, 90)),
        "trunk_share_over_20cm": float((on > 0.2).mean()),
        "other_error_median_m": float(np.median(off)),
        "other_error_p90_m": float(np.percentile(off, 90)),
    }


def trunk_targets(xyz: np.ndarray, seen: np.ndarray, views: np.ndarray, records, visible, weights=None) -> dict:
    """The trunks detected in a map (points ``xyz``, frames that saw each, camera positions ``views``; ``weights``:
    each point's inverse variance, where the map has one) scored on issue 18's population: `score_trunks`'s
    targets."""
    from hawkstereo.mapping.occupancy import LocalGround
    from hawkstereo.mapping.trunks import detect_trunks, score_trunks

    found = detect_trunks(xyz, viewpoints=views, local_ground=LocalGround(xyz), frames=seen, weights=weights)
    origin = (float(views[0, 0]), float(views[0, 1]))
    return score_trunks(found, records, origin_xy=origin, visible=visible, path_xy=views[:, :2])["targets"]


def run_trunks(cache: Path, log=print) -> dict:
    from hawkstereo.mapping.build import MapConfig, build_map
    from hawkstereo.mapping.evaluate import truth_cloud
    from hawkstereo.mapping.report import _truth_trunks
    from hawkstereo.sequences import open_sequence

    rows = []
    for path in sequences(Path(cache)):
        seq = open_sequence(path)
        config = MapConfig(poses="gt", mesh=False)
        stereo = build_map(seq, config)
        used = [f["frame"] for f in stereo.frames]
        reach = stereo.frames[0]["max_range_m"]
        truth = truth_cloud(seq, max_depth_m=reach)
        records, table, visible = _truth_trunks(seq, truth)
        views = stereo.poses[used, :3, 3]
        pixels = trunk_pixel_errors(seq, table)
        maps = {  # the true depth has no noise to weigh: its fit weighs by the frames
            "true depth": (*true_depth_map(seq, used, reach, config.voxel_m, config.min_frames), None),
            "stereo (default preset)": (stereo.xyz, stereo.n_frames, stereo.weight),
        }
        for depth, (xyz, seen, weights) in maps.items():
            row = {"sequence": seq.name, "depth": depth, **trunk_targets(xyz, seen, views, records, visible, weights)}
            if depth.startswith("stereo"):
                row.update(pixels)
            log(str(row))
            rows.append(row)
    return {"rows": rows}


# `score_trunks`'s targets (issue 18's population), as every trunk table heads them
TARGET_COLUMNS = {
    "visible": "trunks visible within 10 m",
    "matched": "matched",
    "recall": "recall (>= 0.6)",
    "precision": "precision (>= 0.9)",
    "position_error_median_m": "position error median m (<= 0.05)",
    "radius_error_median_m": "radius error median m (<= 0.02)",
}
COLUMNS = {
    "sequence": "sequence",
    "depth": "depth mapped",
    **TARGET_COLUMNS,
    "trunk_error_median_m": "stereo depth error on trunk pixels, median m",
    "trunk_error_p90_m": "p90 m",
    "other_error_median_m": "on other pixels < 3 m, median m",
    "other_error_p90_m": "p90 m ",
    "trunk_disparity_bias_px": "disparity error on trunk pixels, signed median px",
    "other_disparity_bias_px": "on other pixels < 6 m, signed median px",
}


def trunks_markdown(payload: dict, command: str) -> str:
    intro = (
        f"`{command}`: each sequence mapped with its truth poses from its true depth and from the default "
        "pipeline, the same trunk detector and score on both (issue 18's population: the visible trunks within "
        "10 m of the path). The stereo depth errors are on every sixth frame."
    )
    return table_page("What limits the trunks", intro, payload["rows"], COLUMNS)


@click.command("trunks")
@out_option("bench_trunks", dest="out_dir")
@cache_option("rendered sequences are kept here")
def bench_trunks_command(out_dir, cache_dir):
    """The trunk detector on the true depth's map and on the stereo map (docs/map_trunks.md)."""
    payload = run_trunks(cache_dir, log=lambda m: click.echo(m, err=True))
    command = f"hawkstereo bench trunks --cache {cache_dir} --out {out_dir}"
    write_page(out_dir, "map_trunks", payload, trunks_markdown(payload, command))
