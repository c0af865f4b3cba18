"""The command-line options every command shares: one name, default and help for each, turned into
`settings.PipelineSettings` in one place. `depth`, `batch` and `map` take `pipeline_options`; `eval`
takes the same parameter and number types; `batch` and `map` share `frames_option` (one slice syntax)
and `progress_option`. Importing this module loads click and the presets only, not the CLI."""

from __future__ import annotations

import functools
import math

import click

from hawkstereo.errors import HawkStereoError

ENHANCE_HELP = "none | he | clahe | retinex | hehdr-paper | hehdr | auto (hehdr where the views are lit differently)"
UPSCALE_HELP = "none | bicubic | lanczos | hesr | srresnet | onnx:PATH (x2 grey model)"
MATCHER_HELP = "bm | sgbm | sgbm-3way | sgbm-hh | sgbm-hh4 | hitnet | hitnet-tiled | onnx:PATH"
PARAM_HELP = (
    "matcher parameter in native-grid pixels (see `hawkstereo params`), or lr_check=PX for a learned matcher; "
    "repeatable"
)


class PositiveFloat(click.ParamType):
    """A finite number > 0 (click's FloatRange lets NaN and inf through)."""

    name = "NUMBER"

    def convert(self, value, param, ctx):
        try:
            number = float(value)
        except (TypeError, ValueError):
            number = float("nan")
        if not (math.isfinite(number) and number > 0):
            self.fail(f"'{value}' is not a positive number", param, ctx)
        return number


def parse_params(items) -> dict:
    """--param NAME=VALUE items -> {name: float}."""
    params = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise HawkStereoError(f"--param expects NAME=VALUE, got '{item}'")
        try:
            params[key.strip()] = float(value)
        except ValueError:
            raise HawkStereoError(f"--param {key}: '{value}' is not a number") from None
    return params


def parse_frames(text: str | None) -> slice | None:
    """--frames: 'START:STOP[:STEP]' (any part may be empty, STEP positive) or one index -> a slice."""
    if not text:
        return None
    try:
        parts = [int(p) if p.strip() else None for p in str(text).split(":")]
    except ValueError:
        parts = []
    if not 1 <= len(parts) <= 3 or (len(parts) == 1 and parts[0] is None):
        raise HawkStereoError(f"--frames '{text}': expected START:STOP[:STEP] with integers (0:100:2) or one index")
    if len(parts) == 3 and parts[2] is not None and parts[2] <= 0:
        raise HawkStereoError(f"--frames '{text}': STEP must be a positive integer, got {parts[2]}")
    if len(parts) == 1:
        index = parts[0]
        return slice(index, index + 1 if index != -1 else None)
    return slice(*parts)


PIPELINE_OPTIONS = (
    click.option(
        "--preset",
        default=None,
        metavar="fast|hawk|best",
        help="named stage settings chosen by measurement (docs/presets.md); default hawk; "
        "stage options given explicitly override it",
    ),
    click.option("--enhance", default=None, help=f"{ENHANCE_HELP} [preset]"),
    click.option("--upscale", default=None, help=f"{UPSCALE_HELP} [preset]"),
    click.option("--matcher", default=None, help=f"{MATCHER_HELP} [preset]"),
    click.option("--param", "params", multiple=True, metavar="NAME=VALUE", help=PARAM_HELP),
    click.option(
        "--fovea",
        "fovea_px",
        type=PositiveFloat(),
        default=None,
        metavar="PX",
        help="with --upscale: match the fine grid only on tiles where native disparity <= PX [preset]",
    ),
    click.option(
        "--fovea-matcher",
        default=None,
        help="the deep fovea's matcher (default: --matcher); a classic one with a learned --matcher "
        "fuses learned near with deep-fovea far [preset]",
    ),
    click.option(
        "--postprocess",
        default="none",
        show_default=True,
        metavar="none|wls|median|fill",
        help="disparity post-processing: WLS filter (classic matchers), 5x5 median on valid pixels, or "
        "row-wise hole filling; off by default, measured in docs/postprocess.md",
    ),
    click.option(
        "--check-rectified/--no-check-rectified",
        "check_rectification",
        default=True,
        show_default=True,
        help="refuse input whose features are vertically offset (a recording: its first frame)",
    ),
    click.option(
        "--max-megapixels",
        type=PositiveFloat(),
        default=40.0,
        show_default=True,
        help="refuse pairs with more pixels per view than this (after --upscale); see docs/reliability.md",
    ),
    click.option(
        "--min-depth", "min_depth_m", type=PositiveFloat(), default=None, help="drop depth nearer than this (metres)"
    ),
    click.option(
        "--max-depth", "max_depth_m", type=PositiveFloat(), default=None, help="drop depth farther than this (m)"
    ),
    click.option(
        "--max-sigma",
        default=None,
        metavar="M|P%",
        help="keep points whose depth standard deviation is at most M metres (0.5) or P percent of the depth (5%)",
    ),
)
_NAMES = (
    "preset",
    "enhance",
    "upscale",
    "matcher",
    "params",
    "fovea_px",
    "fovea_matcher",
    "postprocess",
    "check_rectification",
    "max_megapixels",
    "min_depth_m",
    "max_depth_m",
    "max_sigma",
)


def settings_from_options(values: dict):
    """The parsed option values (popped from ``values``) as one validated `PipelineSettings`."""
    from hawkstereo.presets import DEFAULT_PRESET
    from hawkstereo.settings import PipelineSettings

    given = {name: values.pop(name) for name in _NAMES}
    params = parse_params(given.pop("params"))
    return PipelineSettings(
        **{**given, "preset": given["preset"] or DEFAULT_PRESET, "matcher_params": params},
    )


def pipeline_options(command):
    """Add the pipeline options to a command, which receives them as one ``settings`` argument."""

    @functools.wraps(command)
    def with_settings(*args, **values):
        return command(*args, settings=settings_from_options(values), **values)

    for option in reversed(PIPELINE_OPTIONS):
        with_settings = option(with_settings)
    return with_settings


def _parsed_option(name: str, metavar: str, parse, help: str):
    """A text option turned into its value by ``parse`` when the command line is read (bad text: exit 2)."""
    return click.option(name, default=None, metavar=metavar, callback=lambda ctx, p, v: parse(v), help=help)


def _parse_outputs(value):
    from hawkstereo.settings import parse_outputs

    return parse_outputs(value)


frames_option = _parsed_option(
    "--frames", "START:STOP[:STEP]", parse_frames, "only these frames (a Python slice, e.g. 0:100:2, or one index)"
)
outputs_option = _parsed_option(
    "--outputs",
    "KINDS",
    _parse_outputs,
    "what to write, a comma list of disparity (PFM), depth (16-bit PNG + NPY), uncertainty (NPY), cloud "
    "(PLY), png (colour previews) [all]",
)


progress_option = click.option("--no-progress", is_flag=True, help="no progress bar (for logs and scripts)")


def scheduler_options(command):
    """``--scheduler`` and ``--workers``: where the frames' depth is computed (cluster.py; batch and map)."""
    from hawkstereo.cluster import SCHEDULERS

    workers = count_option("--workers", None, "worker processes for --scheduler processes [cores]")
    return click.option("--scheduler", default="local", show_default=True, help=SCHEDULERS)(workers(command))


def cache_option(help: str):
    """``--cache``: where renders, textures and meshes are kept between runs (.hawkstereo_cache)."""
    from pathlib import Path

    kind = click.Path(file_okay=False, path_type=Path)
    return click.option(
        "--cache", "cache_dir", type=kind, default=Path(".hawkstereo_cache"), show_default=True, help=help
    )


def folder_option(name: str, dest: str, help: str, required: bool = False):
    """A folder to write (a file there is refused by click)."""
    from pathlib import Path

    kind = click.Path(file_okay=False, path_type=Path)
    return click.option(name, dest, type=kind, required=required, default=None, help=help)


def count_option(name: str, default: int | None, help: str):
    """A whole number >= 1 (a count: frames, bounces, workers), its default shown in --help."""
    return click.option(name, type=click.IntRange(min=1), default=default, show_default=default is not None, help=help)


def positive_option(name: str, dest: str, default: float, help: str):
    """A finite number > 0 with a default shown in --help."""
    return click.option(name, dest, type=PositiveFloat(), default=default, show_default=True, help=help)
