"""``hawkstereo map SEQUENCE``: a recorded sequence in, a fused 3D map (and its numbers) out."""

from __future__ import annotations

import math
from pathlib import Path

import click

from hawkstereo.cli import _parse_params, _preset_stage_options
from hawkstereo.errors import HawkStereoError
from hawkstereo.mapping.fusion import VOXEL_RANGE_M, check_voxel


def _frames(spec: str | None):
    if not spec:
        return None
    try:
        parts = [int(p) if p else None for p in spec.split(":")]
    except ValueError:
        raise HawkStereoError(f"--frames '{spec}': expected START:STOP[:STEP] with integers, e.g. 0:100:2") from None
    if len(parts) > 3 or (len(parts) == 3 and parts[2] is not None and parts[2] <= 0):
        raise HawkStereoError(f"--frames '{spec}': expected START:STOP[:STEP] with a positive STEP")
    return tuple(parts)


def _positive(name):
    def check(ctx, param, value):
        if value is not None and not (math.isfinite(value) and value > 0):  # inf passed 'value > 0'
            raise HawkStereoError(f"{name} must be a finite positive number, got {value}")
        return value

    return check


@click.command("map")
@click.argument("sequence", type=click.Path(path_type=Path))
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="output folder [default: out/map/<sequence name>]",
)
@_preset_stage_options
@click.option(
    "--poses",
    default="auto",
    show_default=True,
    help="auto (truth/INS, else IMU, else ICP) | gt | imu | icp | gt+icp | imu+icp",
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
@click.option(
    "--min-frames",
    type=int,
    default=2,
    show_default=True,
    help="a voxel enters the map when at least this many frames saw it",
)
@click.option(
    "--max-relative-sigma",
    type=float,
    default=0.05,
    show_default=True,
    callback=_positive("--max-relative-sigma"),
    help="keep points whose depth std is at most this fraction",
)
@click.option(
    "--sigma-d",
    "sigma_d_px",
    type=float,
    default=0.25,
    show_default=True,
    callback=_positive("--sigma-d"),
    help="disparity precision of the matcher at the native grid (px)",
)
@click.option(
    "--pixel-sigma",
    is_flag=True,
    help="gate and weight points by the pipeline's per-pixel depth sigma instead of the range limit alone",
)
@click.option(
    "--max-depth",
    "max_depth_m",
    type=float,
    default=None,
    callback=_positive("--max-depth"),
    help="drop points farther than this (m), on top of the precision limit",
)
@click.option("--frames", "frames_spec", default=None, metavar="START:STOP[:STEP]", help="use a slice of the frames")
@click.option("--trunks", is_flag=True, help="find tree trunks (trunks.csv) and score them against truth if any")
@click.option("--consistency", is_flag=True, help="residual of each frame against the map before it (slower)")
@click.option(
    "--rerun",
    "rerun_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="also write a Rerun recording (.rrd)",
)
@click.option("--no-progress", is_flag=True)
def map_command(
    sequence,
    out_dir,
    preset,
    enhance,
    upscale,
    matcher,
    params,
    fovea_px,
    fovea_matcher,
    poses,
    voxel_m,
    min_frames,
    max_relative_sigma,
    sigma_d_px,
    pixel_sigma,
    max_depth_m,
    frames_spec,
    trunks,
    consistency,
    rerun_path,
    no_progress,
):
    """Fuse a stereo sequence (hawkstereo folder, Karlsruhe, EuRoC) into a 3D point-cloud map."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from hawkstereo.mapping.build import MapConfig, build_map
    from hawkstereo.mapping.clouds import CloudGate
    from hawkstereo.mapping.evaluate import truth_cloud
    from hawkstereo.mapping.report import map_summary, write_map_outputs
    from hawkstereo.outputs import check_replaceable_file, output_set
    from hawkstereo.sequences import open_sequence

    if min_frames < 1:
        raise HawkStereoError(f"--min-frames must be at least 1, got {min_frames}")
    if rerun_path is not None:
        check_replaceable_file(rerun_path, b"RRF", "--rerun")  # a user's file is never overwritten (issue 20)
    seq = open_sequence(sequence)
    out_dir = out_dir or Path("out/map") / seq.name
    gate = CloudGate(
        sigma_d_px=sigma_d_px,
        max_relative_sigma=max_relative_sigma,
        max_depth_m=max_depth_m,
        use_pixel_sigma=pixel_sigma,
    )
    from hawkstereo.presets import DEFAULT_PRESET, resolve

    resolve(preset or DEFAULT_PRESET)  # an unknown preset: one line before any frame is read
    config = MapConfig(
        preset=preset or DEFAULT_PRESET,
        enhance=enhance,
        upscale=upscale,
        matcher=matcher,
        matcher_params=_parse_params(params),
        fovea_px=fovea_px,
        fovea_matcher=fovea_matcher,
        poses=poses,
        gate=gate,
        voxel_m=voxel_m,
        min_frames=min_frames,
        frames=_frames(frames_spec),
        consistency=consistency,
    )
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} frames"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
    )
    total = len(range(len(seq))[slice(*config.frames)]) if config.frames else len(seq)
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
    click.echo(line)
