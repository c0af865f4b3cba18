"""``hawkstereo map SEQUENCE``: a recorded sequence in, a fused 3D map (and its numbers) out."""

from __future__ import annotations

from pathlib import Path

import click

from hawkstereo.mapping.fusion import VOXEL_RANGE_M, check_voxel
from hawkstereo.options import (
    count_option,
    folder_option,
    frames_option,
    pipeline_options,
    positive_option,
    progress_option,
    scheduler_options,
)


@click.command("map")
@click.argument("sequence", type=click.Path(path_type=Path))
@folder_option("--out", "out_dir", "output folder [default: out/map/<sequence name>]")
@pipeline_options
@click.option(
    "--poses",
    default="auto",
    show_default=True,
    help="auto (truth/INS, else vio where an IMU covers the frames, else vo) | gt | vio | vo | imu | icp | gt+icp "
    "| imu+icp",
)
@click.option(
    "--voxel",
    "voxel_m",
    type=float,
    default=0.05,
    show_default=True,
    callback=lambda ctx, param, value: check_voxel(value, "--voxel"),  # the allowed range, before any frame
    help=f"voxel size of the map (m), {VOXEL_RANGE_M[0]:g} .. {VOXEL_RANGE_M[1]:g}",
)
@count_option("--min-frames", 2, "a voxel enters the map when at least this many frames saw it")
@positive_option(
    "--max-relative-sigma", "max_relative_sigma", 0.05, "keep points whose depth std is at most this fraction"
)
@positive_option("--sigma-d", "sigma_d_px", 0.25, "disparity precision of the matcher at the native grid (px)")
@click.option(
    "--pixel-sigma",
    is_flag=True,
    help="gate and weight points by the pipeline's per-pixel depth sigma instead of the range limit alone",
)
@click.option(
    "--carve-range",
    "carve_range_m",
    type=click.FloatRange(min=0, max=1000),
    default=None,
    help="free space: each frame's rays remove map voxels they pass through up to this range (m); "
    "default: the frame's own reach (its precision limit); 0 = off",
)
@click.option(
    "--drop-occluded/--keep-occluded",
    default=True,
    show_default=True,
    help="drop the points that every camera with them in view sees behind a confirmed surface (wrong matches "
    "beyond a wall, which no ray passes through); measured on EuRoC and Karlsruhe in docs/map_nav.md",
)
@click.option(
    "--mesh/--no-mesh", default=True, show_default=True, help="a TSDF of the frames, meshed into map_mesh.ply"
)
@frames_option
@click.option("--trunks", is_flag=True, help="find tree trunks (trunks.csv) and score them against truth if any")
@click.option("--consistency", is_flag=True, help="residual of each frame against the map before it (slower)")
@click.option(
    "--rerun",
    "rerun_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="also write a Rerun recording (.rrd)",
)
@scheduler_options
@count_option(
    "--tile-frames",
    None,
    "build the map in tiles of this many frames, each fused on its own (on a Dask worker with --scheduler) "
    "and merged; carving does not cross tiles, and poses must not depend on the map (no icp)",
)
@progress_option
def map_command(
    sequence, out_dir, max_relative_sigma, sigma_d_px, pixel_sigma, trunks, rerun_path, no_progress, **map_options
):
    """Fuse a stereo sequence (hawkstereo folder, Karlsruhe, EuRoC) into a 3D point-cloud map."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from hawkstereo.mapping.build import MapConfig, build_map
    from hawkstereo.mapping.clouds import CloudGate
    from hawkstereo.mapping.evaluate import truth_cloud
    from hawkstereo.mapping.report import map_summary, write_map_outputs
    from hawkstereo.outputs import check_replaceable_file, output_set
    from hawkstereo.sequences import open_sequence

    if rerun_path is not None:
        check_replaceable_file(rerun_path, b"RRF", "--rerun")  # a user's file is never overwritten (issue 20)
    seq = open_sequence(sequence)
    out_dir = out_dir or Path("out/map") / seq.name
    gate = CloudGate(sigma_d_px=sigma_d_px, max_relative_sigma=max_relative_sigma, use_pixel_sigma=pixel_sigma)
    # the map options are named as MapConfig's fields; the pipeline options arrive as one `settings`
    config = MapConfig(pipeline=map_options.pop("settings"), gate=gate, **map_options)
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} frames"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
    )
    total = len(range(len(seq))[config.frames or slice(None)])
    with Progress(*columns, disable=no_progress, transient=True) as bar:
        task = bar.add_task(f"mapping {seq.name}", total=total)
        result = build_map(seq, config, progress=lambda: bar.advance(task))
    truth = truth_cloud(seq, max_depth_m=result.frames[0]["max_range_m"]) if seq.depth_paths else None
    summary, found = map_summary(seq, result, trunks=trunks, truth_xyz=truth)
    with output_set(out_dir) as staging:
        write_map_outputs(staging, seq, result, summary, found, rerun_path=rerun_path)
    for skip in result.skipped:
        click.echo(f"hawkstereo: skipped frame {skip['frame']} ({skip['file']}): {skip['reason']}", err=True)
    from hawkstereo.warnlog import note

    note(summary["warnings"], echo="first")  # each kind once here, all counted in the last line (issue 20)
    line = (
        f"{out_dir}: {summary['points_in_map']:,} points from {summary['frames_used']} frames "
        f"({result.pose_source} poses), horizontal view {summary['hfov_deg']['frame_measured']:.0f} -> "
        f"{summary['hfov_deg']['map_measured']:.0f} deg, {summary['timings_s']['total']:.1f} s"
    )
    if "surface_distance" in summary:
        line += f", distance to true surface median {100 * summary['surface_distance']['median_m']:.1f} cm"
    if "trunks" in summary:
        score = summary["trunks"].get("score")
        line += f", {summary['trunks']['found']} trunks" + (
            f" ({score['matched']}/{score['truth_visible']} true trunks matched)" if score else ""
        )
        rows = summary["rows"]
        line += f", {rows['rows']} rows, {rows['missing_trees']} missing trees"
    click.echo(line)
