"""The ``hawkstereo`` command line. Bad input ends in one line on stderr and exit code 2; an unexpected
internal error in one line and exit code 1, its traceback in a log file (on stderr with ``--debug``)."""

from __future__ import annotations

import importlib
import json
import math
import os
import sys
from pathlib import Path

import click

from hawkstereo.errors import HawkStereoError

DEFAULT_DATA = "../shared/data"


class LazyGroup(click.Group):
    """A group whose sub-commands live in other modules, imported only when used."""

    def __init__(self, *args, lazy: dict[str, str] | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.lazy = lazy or {}

    def list_commands(self, ctx):
        return sorted(set(super().list_commands(ctx)) | set(self.lazy))

    def get_command(self, ctx, name):
        if name in self.lazy:
            module_name, _, attr = self.lazy[name].partition(":")
            try:
                return getattr(importlib.import_module(module_name), attr)
            except (ImportError, AttributeError) as exc:
                message = f"'{name}' is unavailable: {exc}; install the matching extra (see README)"

                @click.command(name, help=f"(unavailable: {exc})", context_settings={"ignore_unknown_options": True})
                @click.argument("args", nargs=-1, type=click.UNPROCESSED)
                def unavailable(args):
                    raise HawkStereoError(message)

                return unavailable
        return super().get_command(ctx, name)


_DEBUG = {"on": False}


def _set_debug(ctx, param, value):
    if value:
        _DEBUG["on"] = True
    return value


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


@click.group(
    cls=LazyGroup,
    context_settings={"help_option_names": ["-h", "--help"]},
    lazy={
        "map": "hawkstereo.mapping.cli:map_command",
        "calibrate": "hawkstereo.calibrate:calibrate_command",
        "batch": "hawkstereo.batch:batch_command",
    },
)
@click.version_option(package_name="hawkstereo")
@click.option(
    "--debug",
    is_flag=True,
    expose_value=False,
    is_eager=True,
    callback=_set_debug,
    help="print the traceback of an unexpected error (also: HAWKSTEREO_DEBUG=1)",
)
def cli():
    """Longer-range, lighting-robust stereo depth and point clouds (the hawk-eye method)."""


def _parse_params(items: tuple[str, ...]) -> dict:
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


PARAM_OPTION = click.option(
    "--param",
    "params",
    multiple=True,
    metavar="NAME=VALUE",
    help="matcher parameter in native-grid pixels (see `hawkstereo params`), or lr_check=PX for a learned "
    "matcher; repeatable",
)


def _split(values: tuple[str, ...]) -> list[str]:
    return [v.strip() for item in values for v in item.split(",") if v.strip()]


STAGE_OPTIONS = [
    click.option(
        "--enhance", default="none", show_default=True, help="none | he | clahe | retinex | hehdr-paper | hehdr"
    ),
    click.option(
        "--upscale",
        default="none",
        show_default=True,
        help="none | bicubic | lanczos | hesr | srresnet | onnx:PATH (x2 grey model)",
    ),
    click.option(
        "--matcher",
        default="sgbm",
        show_default=True,
        help="bm | sgbm | sgbm-3way | sgbm-hh | sgbm-hh4 | hitnet | onnx:PATH",
    ),
    PARAM_OPTION,
    click.option(
        "--fovea",
        "fovea_px",
        type=float,
        default=None,
        metavar="PX",
        help="with --upscale: match the fine grid only where native disparity <= PX (far field)",
    ),
]


def stage_options(fn):
    for option in reversed(STAGE_OPTIONS):
        fn = option(fn)
    return fn


def _preset_stage_options(fn):
    """The stage options of `depth`: unset (None) unless given, so --preset (default hawk) fills the rest."""
    from hawkstereo.presets import DEFAULT_PRESET, PRESETS

    options = [
        click.option(
            "--preset",
            default=None,
            metavar="|".join(PRESETS),
            help=f"named stage settings chosen by measurement (docs/presets.md); default {DEFAULT_PRESET}; "
            "stage options given explicitly override it",
        ),
        click.option("--enhance", default=None, help="none | he | clahe | retinex | hehdr-paper | hehdr [preset]"),
        click.option(
            "--upscale",
            default=None,
            help="none | bicubic | lanczos | hesr | srresnet | onnx:PATH (x2 grey model) [preset]",
        ),
        click.option(
            "--matcher",
            default=None,
            help="bm | sgbm | sgbm-3way | sgbm-hh | sgbm-hh4 | hitnet | hitnet-tiled | onnx:PATH [preset]",
        ),
        PARAM_OPTION,
        click.option(
            "--fovea",
            "fovea_px",
            type=float,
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
    ]
    for option in reversed(options):
        fn = option(fn)
    return fn


@cli.command()
@click.argument("left", type=click.Path(path_type=Path))
@click.argument("right", type=click.Path(path_type=Path))
@click.option(
    "--calib",
    "calib_path",
    type=click.Path(path_type=Path),
    help="calib.txt (Middlebury/ETH3D, KITTI, Karlsruhe) or DepthAI JSON",
)
@click.option(
    "--rectify",
    "rectify_spec",
    metavar="CALIB",
    default=None,
    help="unrectified pair: rectify first with this calibration (OpenCV stereo YAML/XML, a EuRoC mav0 "
    "folder, or LEFT.yaml,RIGHT.yaml Kalibr files); --calib is then optional",
)
@click.option("--out", "out_dir", required=True, type=click.Path(path_type=Path), help="output folder")
@_preset_stage_options
@click.option(
    "--max-depth",
    type=PositiveFloat(),
    default=None,
    help="depth farther than this (metres) is invalid in every output",
)
@click.option(
    "--min-depth", type=PositiveFloat(), default=None, help="depth nearer than this (metres) is invalid in every output"
)
@click.option(
    "--max-sigma",
    default=None,
    metavar="M|P%",
    help="cloud: keep points whose depth standard deviation is at most M metres (0.5) or P %% of the "
    "depth (5%%); uncertainty_m.npy holds it for every pixel",
)
@click.option(
    "--check-rectified/--no-check-rectified",
    default=True,
    show_default=True,
    help="refuse pairs whose features are vertically offset",
)
@click.option(
    "--max-megapixels",
    type=PositiveFloat(),
    default=40.0,
    show_default=True,
    help="refuse pairs with more pixels per view than this (after --upscale); see docs/reliability.md",
)
@click.option(
    "--strict",
    is_flag=True,
    help="exit 2 (writing nothing) on a warning: swapped, identical or "
    "textureless views, views that disagree, an empty result",
)
@click.option(
    "--postprocess",
    default="none",
    show_default=True,
    metavar="none|wls|median|fill",
    help="disparity post-processing: WLS filter (classic matchers), 5x5 median on valid pixels, or "
    "row-wise hole filling; off by default, measured in docs/postprocess.md",
)
def depth(
    left,
    right,
    calib_path,
    rectify_spec,
    out_dir,
    preset,
    enhance,
    upscale,
    matcher,
    params,
    fovea_px,
    fovea_matcher,
    max_depth,
    min_depth,
    max_sigma,
    check_rectified,
    max_megapixels,
    strict,
    postprocess,
):
    """Disparity, depth and a point cloud for one rectified pair (or an unrectified one with --rectify)."""
    from hawkstereo.calib import load_calibration
    from hawkstereo.evaluation import finite_median
    from hawkstereo.imageio import atomic_write_text, read_grey
    from hawkstereo.outputs import DEPTH_FILES, output_set, write_depth_outputs
    from hawkstereo.pipeline import run_pipeline
    from hawkstereo.presets import DEFAULT_PRESET, resolve

    resolve(preset or DEFAULT_PRESET)  # an unknown preset: one line before any file is read
    from hawkstereo.postprocess import check_name

    check_name(postprocess)
    sigma_limit = None
    if max_sigma is not None:
        from hawkstereo.uncertainty import parse_max_sigma

        sigma_limit = parse_max_sigma(max_sigma)
    if min_depth is not None and max_depth is not None and min_depth >= max_depth:
        raise HawkStereoError(f"--min-depth {min_depth:g} must be below --max-depth {max_depth:g}")
    if calib_path is not None and rectify_spec is not None:
        raise HawkStereoError("give one of --calib (rectified pair) or --rectify (unrectified pair), not both")
    if calib_path is None and rectify_spec is None:
        raise HawkStereoError("no calibration: give --calib for a rectified pair or --rectify for a raw one")
    left_img, right_img = read_grey(left), read_grey(right)
    if rectify_spec is not None:
        from hawkstereo.rectify import load_raw_calibration, make_rectifier, rectify_pair

        # Everything downstream (matching, depth, the cloud's colours) works on the rectified grid.
        rectifier = make_rectifier(load_raw_calibration(rectify_spec))
        left_img, right_img = rectify_pair(rectifier, left_img, right_img)
        calib = rectifier.calib
    else:
        calib = load_calibration(calib_path)
    result = run_pipeline(
        left_img,
        right_img,
        calib,
        preset=preset or DEFAULT_PRESET,
        enhance=enhance,
        upscale=upscale,
        matcher=matcher,
        matcher_params=_parse_params(params),
        check_rectification=check_rectified,
        fovea_px=fovea_px,
        fovea_matcher=fovea_matcher,
        max_megapixels=max_megapixels,
        postprocess=postprocess,
    )
    # One output set: the files appear together (with manifest.json) or not at all.
    with output_set(out_dir, legacy_names=DEPTH_FILES) as staging:
        summary = write_depth_outputs(staging, result, left_img, max_depth, min_depth, sigma_limit)
        if strict and summary["warnings"]:
            raise HawkStereoError(f"{summary['warnings'][0]['message']} (--strict: nothing written)")
        summary.update(
            config=result.config,
            timings_s=result.timings_s,
            calib=result.calib.to_dict(),
            median_depth_m=finite_median(result.depth_m),
        )
        atomic_write_text(staging / "summary.json", json.dumps(summary, indent=2) + "\n")
    _echo_warnings(summary["warnings"])
    timing = ", ".join(f"{k} {v * 1000:.0f} ms" for k, v in result.timings_s.items())
    median = "n/a" if summary["median_depth_m"] is None else f"{summary['median_depth_m']:.2f} m"
    click.echo(
        f"{out_dir}: {summary['points']} points, density {100 * summary['density']:.1f} %, "
        f"median depth {median} ({timing})"
    )


def _echo_warnings(warnings) -> None:
    for w in warnings:
        click.echo(f"hawkstereo: warning: {w['message']}", err=True)


def _evaluate(
    pairs,
    config_list,
    out_dir: Path,
    far_threshold: float,
    params: dict,
    images: bool,
    stem: str = "eval",
    errors: list[str] | None = None,
) -> tuple[list[dict], str]:
    """`evaluation.run_evaluation` with a progress bar; each skipped pair or config as one line on stderr."""
    from rich.progress import Progress

    from hawkstereo.evaluation import run_evaluation

    with Progress(transient=True) as progress:
        task = progress.add_task("evaluating", total=len(pairs) * len(config_list))
        run = run_evaluation(
            pairs,
            config_list,
            out_dir,
            far_threshold,
            params,
            images,
            stem=stem,
            errors=errors,
            progress=lambda: progress.advance(task),
        )
    for e in run.errors:
        click.echo(f"hawkstereo: skipped: {e}", err=True)
    return run.rows, run.markdown


@cli.command("eval")
@click.argument("dataset", type=click.Path(path_type=Path))
@click.option("--enhance", multiple=True, default=["none"], show_default=True, help="comma list or repeated")
@click.option("--upscale", multiple=True, default=["none"], show_default=True, help="comma list or repeated")
@click.option("--matcher", multiple=True, default=["sgbm"], show_default=True, help="comma list or repeated")
@click.option("--param", "params", multiple=True, metavar="NAME=VALUE", help="matcher parameter (native px)")
@click.option(
    "--fovea",
    multiple=True,
    default=["none"],
    show_default=True,
    help="deep-fovea thresholds in native px (comma list; 'none' = full-frame), used with --upscale",
)
@click.option(
    "--preset", "presets", multiple=True, default=[], help="also evaluate these presets (comma list: fast,hawk,best)"
)
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=Path("out/eval"), show_default=True)
@click.option(
    "--far-threshold",
    type=PositiveFloat(),
    default=10.0,
    show_default=True,
    help="far field = pixels whose GT disparity is at most this (native px)",
)
@click.option("--images/--no-images", default=True, show_default=True, help="write disparity and error PNGs")
def eval_command(dataset, enhance, upscale, matcher, params, fovea, presets, out_dir, far_threshold, images):
    """bad-N / EPE / density / far-field table (the far field also at common coverage and with invalid counted)
    for a dataset folder, a folder of them, or the shared data root."""
    from hawkstereo.evaluation import configs, load_pairs
    from hawkstereo.outputs import output_set

    config_list = configs(_split(enhance), _split(upscale), _split(matcher), _split(fovea), _split(presets))
    pairs, errors = load_pairs(dataset)
    if not config_list:
        raise HawkStereoError("no configuration to evaluate: a --fovea needs an --upscale other than none")
    with output_set(out_dir, legacy_names=("eval.json", "eval.md", "images")) as staging:
        rows, md = _evaluate(pairs, config_list, staging, far_threshold, _parse_params(params), images, errors=errors)
    click.echo(md)
    click.echo(f"wrote {out_dir / 'eval.json'} and {out_dir / 'eval.md'}")
    if not rows:
        raise HawkStereoError("no pair could be evaluated")


@cli.command()
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=Path("out/demo"), show_default=True)
def demo(out_dir):
    """Run on scikit-image's bundled Middlebury Motorcycle pair; write every output and a comparison."""
    from hawkstereo.datasets import motorcycle_skimage
    from hawkstereo.evaluation import config_available, configs
    from hawkstereo.outputs import output_set, write_depth_outputs
    from hawkstereo.pipeline import run_pipeline

    pair = motorcycle_skimage()
    result = run_pipeline(pair.left, pair.right, pair.calib, matcher="sgbm")
    config_list = configs(["none", "he"], ["none"], ["sgbm"]) + configs(["none"], ["bicubic"], ["sgbm"], ["none", "10"])
    config_list += [
        c for c in configs(["hehdr"], ["none"], ["sgbm"]) + configs(["none"], ["hesr"], ["sgbm"]) if config_available(c)
    ]
    config_list += configs([], [], [], presets=["fast", "hawk"])  # what `depth` and `map` run by default
    with output_set(out_dir, legacy_names=("sgbm", "demo.json", "demo.md", "images")) as staging:
        summary = write_depth_outputs(staging / "sgbm", result, pair.left_rgb)
        rows, md = _evaluate([pair], config_list, staging, 10.0, {}, True, stem="demo")
    click.echo(f"{out_dir / 'sgbm'}: {summary['points']} points, density {100 * summary['density']:.1f} %")
    click.echo(md)
    click.echo(f"wrote {out_dir}")


@cli.command()
def params():
    """The matcher parameters: defaults, ranges and how each scales with eta (markdown)."""
    from hawkstereo.stereo.classic import params_markdown

    click.echo(params_markdown())


cli.add_command(
    LazyGroup(
        "bench",
        help="Benchmarks that write JSON, markdown and PNG.",
        lazy={
            "lighting": "hawkstereo.bench.lighting:bench_lighting_command",
            "sr": "hawkstereo.bench.sr:bench_sr_command",
            "ranging": "hawkstereo.bench.ranging:bench_ranging_command",
            "map": "hawkstereo.bench.map:bench_map_command",
            "batch": "hawkstereo.bench.batch:bench_batch_command",
            "depth-survey": "hawkstereo.bench.depth_survey:bench_depth_survey_command",
            "pipeline": "hawkstereo.bench.pipeline:bench_pipeline_command",
            "postprocess": "hawkstereo.bench.postprocess:bench_postprocess_command",
            "presets": "hawkstereo.bench.presets:bench_presets_command",
            "odometry": "hawkstereo.bench.odometry:bench_odometry_command",
        },
    )
)
cli.add_command(
    LazyGroup(
        "sr",
        help="HESR super-resolution: training and export (needs the train extra).",
        lazy={
            "train": "hawkstereo.sr.train:sr_train_command",
            "export": "hawkstereo.sr.export:sr_export_command",
        },
    )
)
cli.add_command(
    LazyGroup(
        "synth",
        help="Synthetic orchard scenes with exact ground truth (Mitsuba 3).",
        lazy={
            "orchard": "hawkstereo.synth.cli:synth_orchard_command",
            "sequence": "hawkstereo.synth.cli:synth_sequence_command",
        },
    )
)


def main(argv=None) -> int:
    """The CLI's one error boundary: every failure becomes one line on stderr and an exit code.

    2: bad input (`HawkStereoError`, a bad option, a file that cannot be read or written);
    1: an unexpected internal error (a bug), its traceback in a log file named on that line, or on
    stderr with ``--debug``; 130: interrupted.
    """
    _DEBUG["on"] = os.environ.get("HAWKSTEREO_DEBUG", "") not in ("", "0")
    try:
        cli.main(args=argv, prog_name="hawkstereo", standalone_mode=False)
    except HawkStereoError as exc:
        return _fail(f"error: {exc}", 2)
    except (click.exceptions.Abort, KeyboardInterrupt):
        return _fail("interrupted", 130)
    except click.ClickException as exc:
        hint = ""
        if isinstance(exc, click.UsageError) and exc.ctx is not None:
            hint = f" (see '{exc.ctx.command_path} --help')"
        return _fail(f"error: {exc.format_message()}{hint}", 2)
    except OSError as exc:
        where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
        return _fail(f"error: cannot access{where}: {exc.strerror or exc}; check the path and its permissions", 2)
    except MemoryError:
        return _fail(
            "error: out of memory; use smaller images, a smaller disparity range or a lower --max-megapixels", 1
        )
    except Exception as exc:  # noqa: BLE001 - the boundary: a bug still ends in one line
        log = _traceback_log()
        where = f"the traceback is in {log}" if log else "rerun with --debug for the traceback"
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        return _fail(
            f"internal error: {type(exc).__name__}{': ' + first if first else ''}; {where} (please report it)", 1
        )
    return 0


def _fail(message: str, code: int) -> int:
    if _DEBUG["on"]:
        import traceback

        traceback.print_exc()
    click.echo(f"hawkstereo: {' '.join(message.split())}", err=True)  # one line, whatever the message held
    return code


def _traceback_log() -> str | None:
    """Write the current exception's traceback to a fresh file in the temp folder; its path, or None."""
    import tempfile
    import traceback

    try:
        fd, path = tempfile.mkstemp(prefix="hawkstereo-error-", suffix=".log")
        with os.fdopen(fd, "w") as handle:
            handle.write(f"hawkstereo {' '.join(sys.argv[1:])}\n")
            traceback.print_exc(file=handle)
        return path
    except OSError:
        return None


if __name__ == "__main__":
    sys.exit(main())
