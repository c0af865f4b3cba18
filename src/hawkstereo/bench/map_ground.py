"""The local ground under stereo noise: the ground layer's centre (`occupancy._tile_ground`) against its 5th
height percentile (the estimator before it, kept here as the baseline), on the rendered row passes.

``hawkstereo bench ground`` (a command of its own: it takes the row passes from `bench.odometry`, which imports
`bench.map`) maps each row pass of the odometry benchmark (`bench.odometry.HALF_SIZE_ROWS`,
rendered once into CACHE/odometry_sequences, 320x200, 8 spp, 1 m above a flat ground at z = 0) with its truth
poses and the default settings, then scores each ground estimator: its error under the true ground, the share
of the map's ground points (within 5 cm of z = 0) that it puts in the obstacle band (0.2 m or more above it),
the occupancy grid against the truth's, and the trunks found. Writes map_ground.json/.md.
"""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from hawkstereo.bench import out_option, table_page, write_page
from hawkstereo.options import cache_option


def low_tail_ground(xyz: np.ndarray, tile_m: float, lo: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """The estimator before this one: each tile's 5th height percentile, capped and filled the same way
    (`occupancy._tile_ground`'s signature)."""
    from hawkstereo.mapping.occupancy import capped_and_filled, tile_low_tail

    return capped_and_filled(tile_low_tail(xyz, tile_m, lo, shape)[1].reshape(shape))


def score_estimator(name: str, fn, seq, result, truth_xyz, truth_grid, band_m: float = 0.2) -> dict:
    from hawkstereo.mapping import occupancy
    from hawkstereo.mapping.report import _truth_trunks
    from hawkstereo.mapping.trunks import detect_trunks, score_trunks

    xyz = result.xyz
    ground = occupancy.LocalGround(xyz, 1.0, ground_tiles=fn)
    true_ground = truth_xyz[np.abs(truth_xyz[:, 2]) < 0.01]  # the flat ground at z = 0, where the cameras saw it
    error = ground.at(true_ground[:, :2])  # the estimate minus the true height 0
    on_ground = np.abs(xyz[:, 2]) < 0.05
    lifted = xyz[on_ground, 2] - ground.at(xyz[on_ground, :2]) >= band_m
    used = [f["frame"] for f in result.frames]
    cams = result.poses[used, :3, 3]
    grid = occupancy.occupancy_grid(xyz, result.free_rays, cams, band_m=band_m, ground_tiles=fn)
    truth, table, visible = _truth_trunks(seq, truth_xyz)
    grid_score = occupancy.score_occupancy(grid, truth_grid, table)
    found = detect_trunks(xyz, viewpoints=cams, local_ground=ground, frames=result.n_frames, weights=result.weight)
    trunks = score_trunks(found, truth, origin_xy=(float(cams[0, 0]), float(cams[0, 1])), visible=visible)
    return {
        "estimator": name,
        "ground_error_median_m": float(np.median(error)),
        "ground_error_p90_abs_m": float(np.percentile(np.abs(error), 90)),
        "ground_points_in_obstacle_band": float(lifted.mean()),
        **{k: grid_score[k] for k in ("free_called_free", "free_called_occupied", "occupied_called_occupied")},
        "trunks_visible": trunks["truth_visible"],
        "trunks_matched": trunks["matched"],
        "trunk_false_positives": trunks["false_positives"],
        "trunk_error_median_m": trunks["position_error_m"]["median"],
    }


def run_ground(cache: Path, log=print) -> dict:
    from hawkstereo.bench.odometry import HALF_SIZE_ROWS, ensure_path_sequence
    from hawkstereo.mapping import occupancy
    from hawkstereo.mapping.build import MapConfig, build_map
    from hawkstereo.mapping.evaluate import truth_cloud
    from hawkstereo.sequences import open_sequence

    rows = []
    for case in HALF_SIZE_ROWS:
        seq = open_sequence(ensure_path_sequence(case, cache))
        result = build_map(seq, MapConfig(poses="gt", mesh=False))
        reach = result.frames[0]["max_range_m"]
        truth_xyz = truth_cloud(seq, max_depth_m=reach)
        truth_grid = occupancy.truth_occupancy(seq, 0.1, reach)
        for name, fn in (("5th percentile (before)", low_tail_ground), ("ground layer centre", None)):
            row = {"sequence": case.name, **score_estimator(name, fn, seq, result, truth_xyz, truth_grid)}
            log(str(row))
            rows.append(row)
    return {"rows": rows}


COLUMNS = {
    "sequence": "sequence",
    "estimator": "local ground",
    "ground_error_median_m": "error under the true ground, median m",
    "ground_error_p90_abs_m": "p90 abs m",
    "ground_points_in_obstacle_band": "ground points in the obstacle band",
    "free_called_free": "free called free",
    "free_called_occupied": "free called occupied",
    "occupied_called_occupied": "occupied called occupied",
    "trunks_matched": "trunks matched",
    "trunks_visible": "of visible",
    "trunk_false_positives": "false trunks",
    "trunk_error_median_m": "trunk position error median m",
}


def ground_markdown(payload: dict, command: str) -> str:
    intro = (
        f"`{command}`: the rendered row passes (320x200, 8 spp, 1 m above a flat ground), truth poses, the "
        "default settings; each estimator scored on the same map. The obstacle band starts 0.2 m above the "
        "local ground; a ground point there is a false obstacle."
    )
    return table_page("The local ground under stereo noise", intro, payload["rows"], COLUMNS)


@click.command("ground")
@out_option("bench_ground", dest="out_dir")
@cache_option("the row passes are rendered once into CACHE/odometry_sequences")
def bench_ground_command(out_dir, cache_dir):
    """The local ground under stereo noise on the rendered row passes (docs/map_ground.md)."""
    payload = run_ground(cache_dir, log=lambda m: click.echo(m, err=True))
    command = f"hawkstereo bench ground --cache {cache_dir} --out {out_dir}"
    write_page(out_dir, "map_ground", payload, ground_markdown(payload, command))
