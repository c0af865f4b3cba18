"""Click commands: ``hawkstereo synth orchard`` and ``hawkstereo synth sequence``."""

from __future__ import annotations

import click

from hawkstereo.options import cache_option, count_option, folder_option, progress_option

LIGHTING_CHOICES = click.Choice(["dusk", "noon", "mixed"])


@click.command("orchard")
@folder_option("--out", "out_dir", "dataset folder; pairs go to OUT/800p/<pair>/ and OUT/400p/<pair>/", required=True)
@click.option(
    "--lighting",
    "lightings",
    multiple=True,
    type=LIGHTING_CHOICES,
    help="lighting(s) to render (repeatable); default dusk, noon and mixed",
)
@click.option("--planting", type=click.Choice(["orderly", "disorderly"]), default="orderly", show_default=True)
@click.option("--seed", type=int, default=0, show_default=True, help="layout, texture, pose and noise seed")
@click.option("--pairs", type=int, default=2, show_default=True, help="camera poses per lighting")
@click.option(
    "--spp", type=int, default=9, show_default=True, help="samples per pixel at 1280x800 (rounded up to a square)"
)
@count_option(
    "--max-bounces", 3, "longest light path, Mitsuba's max_depth (2 = direct light only, 3 = one indirect bounce)"
)
@cache_option("textures and meshes cache")
@progress_option
def synth_orchard_command(out_dir, lightings, no_progress, **settings):
    """Render synthetic orchard stereo pairs (OAK-D rig, 800p and binned 400p) with exact GT."""
    from hawkstereo.synth.orchard import generate_orchard

    # the options are named as generate_orchard's keywords
    lightings = tuple(lightings) or ("dusk", "noon", "mixed")
    written = generate_orchard(out_dir, **settings, lightings=lightings, progress=not no_progress)
    click.echo(f"wrote {len(written)} pairs (two resolutions each) under {out_dir}")


@click.command("sequence")
@folder_option(
    "--out",
    "out_dir",
    "sequence folder (left/, right/, depth/, calib.txt, poses.csv, imu.csv, trunks.csv)",
    required=True,
)
@click.option(
    "--path",
    type=click.Choice(["turn", "row", "loop"]),
    default="turn",
    show_default=True,
    help="turn: a hovering UAV's full yaw turn; row: a ground robot along one row; loop: up one aisle, across, "
    "back down the next and on past the start (docs/synth.md)",
)
@click.option(
    "--frames", type=int, default=None, help="stereo frames over the path [default: 36 for turn, one per 20 cm else]"
)
@click.option("--duration", "duration_s", type=float, default=12.0, show_default=True, help="seconds for the turn")
@click.option(
    "--length",
    "length_m",
    type=float,
    default=None,
    help="row: metres driven; loop: metres of each aisle [default: 20 for row, 16 for loop]",
)
@click.option("--speed", "speed_mps", type=float, default=1.0, show_default=True, help="row/loop: mean speed, m/s")
@click.option("--lighting", type=LIGHTING_CHOICES, default="noon", show_default=True)
@click.option("--planting", type=click.Choice(["orderly", "disorderly"]), default="orderly", show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--height", "height_m", type=float, default=None, help="hover or camera-body height, m [default: 3 turn, 1 else]"
)
@click.option(
    "--move",
    "move_m",
    type=float,
    default=0.0,
    show_default=True,
    help="metres travelled along the row during the turn",
)
@click.option("--resolution", type=click.Choice(["400p", "800p"]), default="400p", show_default=True)
@click.option(
    "--scale",
    "size_scale",
    type=click.FloatRange(0.05, 1.0),
    default=1.0,
    show_default=True,
    help="shrink the frames (0.5 of 400p = 320x200, what `bench odometry` renders; a quarter of the cost)",
)
@click.option(
    "--spp",
    type=int,
    default=4,
    show_default=True,
    help="samples per pixel (rounded up to a square); 4 is quick, but its render noise dominates depth: "
    "use 32 to measure depth (docs/synth.md)",
)
@click.option(
    "--pitch",
    "camera_pitch_deg",
    type=float,
    default=10.0,
    show_default=True,
    help="camera pitched down by this many degrees",
)
@click.option("--no-depth", is_flag=True, help="do not write depth/NNNNNN.npy")
@cache_option("rendered textures and meshes")
@progress_option
def synth_sequence_command(out_dir, height_m, no_depth, no_progress, **settings):
    """Render a stereo sequence (a hovering UAV's yaw turn, or a ground robot's row or loop) with poses, IMU, trunks."""
    from hawkstereo.synth.sequence import generate_sequence

    if height_m is None:
        height_m = 3.0 if settings["path"] == "turn" else 1.0
    # the options are named as generate_sequence's keywords
    info = generate_sequence(out_dir, **settings, height_m=height_m, write_depth=not no_depth, progress=not no_progress)
    click.echo(f"wrote {info['frames']} stereo frames, poses, IMU ({info['imu_rate_hz']:g} Hz) and trunks to {out_dir}")
