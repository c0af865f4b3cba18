"""The ``hawkstereo`` command line. Bad input ends in one line on stderr and exit code 2; an unexpected
internal error in one line and exit code 1, its traceback in a log file (on stderr with ``--debug``)."""

from __future__ import annotations

import importlib
import os
import sys
from pathlib import Path

import click

from hawkstereo.errors import HawkStereoError
from hawkstereo.options import (
    ENHANCE_HELP,
    MATCHER_HELP,
    PARAM_HELP,
    UPSCALE_HELP,
    PositiveFloat,
    outputs_option,
    parse_params,
    pipeline_options,
)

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


def _split(values: tuple[str, ...]) -> list[str]:
    return [v.strip() for item in values for v in item.split(",") if v.strip()]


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
@click.option(
    "--max-disparity",
    "--ndisp",
    "max_disparity",
    type=PositiveFloat(),
    default=None,
    metavar="PX",
    help="largest disparity searched (native px); default the calibration's vmax/ndisp, else the image width / 8",
)
@pipeline_options
@outputs_option
@click.option(
    "--strict",
    is_flag=True,
    help="exit 2 (writing nothing) on a warning: swapped, identical or "
    "textureless views, views that disagree, an empty result",
)
def depth(left, right, calib_path, rectify_spec, out_dir, max_disparity, settings, outputs, strict):
    """Disparity, depth and a point cloud for one rectified pair (or an unrectified one with --rectify);
    without a calibration, the disparity and its uncertainty only."""
    from hawkstereo.calib_formats import load_calibration
    from hawkstereo.imageio import read_grey, write_json
    from hawkstereo.outputs import DEPTH_FILES, depth_summary, disparity_only, output_set, write_depth_outputs
    from hawkstereo.pipeline import run_pipeline

    if calib_path is not None and rectify_spec is not None:
        raise HawkStereoError("give one of --calib (rectified pair) or --rectify (unrectified pair), not both")
    calibrated = calib_path is not None or rectify_spec is not None
    if not calibrated:
        _check_uncalibrated(settings, outputs)
    if strict:
        from hawkstereo.calib_checks import refuse_warnings

        refuse_warnings()  # an implausible calibration (units, typos) is exit 2 too
    left_img, right_img = read_grey(left), read_grey(right)
    if rectify_spec is not None:
        from hawkstereo.calib_formats import load_raw_calibration
        from hawkstereo.rectify import make_rectifier, rectify_pair

        # Everything downstream (matching, depth, the cloud's colours) works on the rectified grid.
        rectifier = make_rectifier(load_raw_calibration(rectify_spec))
        left_img, right_img = rectify_pair(rectifier, left_img, right_img)
        calib = rectifier.calib.read_from(rectify_spec, "raw, rectified here")
    elif calibrated:
        calib = load_calibration(calib_path)
    else:
        calib = _uncalibrated(left_img.shape, max_disparity)
    if calibrated and max_disparity is not None:
        from dataclasses import replace

        _check_range(max_disparity, left_img.shape[1])
        calib = replace(calib, max_disparity=max_disparity, min_disparity=None)
    result = run_pipeline(left_img, right_img, calib, settings)
    if not calibrated:
        result = disparity_only(result)
    # One output set: the files appear together (with manifest.json) or not at all.
    with output_set(out_dir, legacy_names=DEPTH_FILES) as staging:
        written = write_depth_outputs(staging, result, left_img, **settings.output_limits(), outputs=outputs)
        if strict and written["warnings"]:
            raise HawkStereoError(f"{written['warnings'][0]['message']} (--strict: nothing written)")
        summary = depth_summary(result, written, settings)
        if not calibrated:
            summary["disparity_only"] = NO_CALIBRATION
        write_json(staging / "summary.json", summary)
    _echo_warnings(summary["warnings"])
    timing = ", ".join(f"{k} {v * 1000:.0f} ms" for k, v in result.timings_s.items())
    if not calibrated:
        click.echo(f"hawkstereo: note: {NO_CALIBRATION}", err=True)
        click.echo(f"{out_dir}: disparity only, density {100 * summary['density']:.1f} % ({timing})")
        return
    median = "n/a" if summary["median_depth_m"] is None else f"{summary['median_depth_m']:.2f} m"
    points = "no" if summary["points"] is None else summary["points"]
    click.echo(
        f"{out_dir}: {points} points, density {100 * summary['density']:.1f} %, median depth {median} ({timing})"
    )


NO_CALIBRATION = (
    "disparity only: depth and point clouds need a calibration (give --calib for a rectified pair or "
    "--rectify for a raw one)"
)


def _check_uncalibrated(settings, outputs) -> None:
    """Without a calibration, what needs metres is refused in one line, before any file is read."""
    from hawkstereo.settings import METRIC_OUTPUTS

    asked = sorted(set(outputs or ()) & set(METRIC_OUTPUTS))
    if asked:
        raise HawkStereoError(f"--outputs {','.join(asked)} needs a calibration: give --calib or --rectify")
    for option, value in (("--min-depth", settings.min_depth_m), ("--max-depth", settings.max_depth_m)):
        if value is not None:
            raise HawkStereoError(f"{option} needs a calibration (depth is in metres): give --calib or --rectify")
    if settings.max_sigma is not None:
        raise HawkStereoError("--max-sigma needs a calibration (it gates depth): give --calib or --rectify")


def _check_range(max_disparity: float, width: int) -> None:
    if max_disparity >= width:
        raise HawkStereoError(
            f"--max-disparity {max_disparity:g} px is not below the image width {width} px: no pixel could be "
            "matched; give a smaller range"
        )


def _uncalibrated(shape, max_disparity: float | None):
    """A stand-in calibration for matching without one: only the image size and the disparity range are used
    (the matchers and checks read nothing else); its depth is never written (`outputs.disparity_only`)."""
    from hawkstereo.calib import StereoCalibration

    h, w = shape[:2]
    if max_disparity is not None:
        _check_range(max_disparity, w)
    return StereoCalibration(
        fx=1.0, fy=1.0, cx=(w - 1) / 2, cy=(h - 1) / 2, baseline_m=1.0, width=w, height=h, max_disparity=max_disparity
    )


def _echo_warnings(warnings) -> None:
    from hawkstereo.warnlog import note

    note(warnings)  # on stderr, and counted in the command's last line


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
    from hawkstereo.warnlog import frame_warnings, note

    note(frame_warnings(run.rows, key="pair"), echo="first")  # counted in the last line (issue 20)
    return run.rows, run.markdown


@cli.command("eval")
@click.argument("dataset", type=click.Path(path_type=Path))
@click.option("--enhance", multiple=True, default=["none"], show_default=True, help=f"{ENHANCE_HELP}; comma list")
@click.option("--upscale", multiple=True, default=["none"], show_default=True, help=f"{UPSCALE_HELP}; comma list")
@click.option("--matcher", multiple=True, default=["sgbm"], show_default=True, help=f"{MATCHER_HELP}; comma list")
@click.option("--param", "params", multiple=True, metavar="NAME=VALUE", help=PARAM_HELP)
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
        rows, md = _evaluate(pairs, config_list, staging, far_threshold, parse_params(params), images, errors=errors)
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
            "adaptive": "hawkstereo.bench.adaptive:bench_adaptive_command",
            "lighting": "hawkstereo.bench.lighting:bench_lighting_command",
            "sr": "hawkstereo.bench.sr:bench_sr_command",
            "ranging": "hawkstereo.bench.ranging:bench_ranging_command",
            "map": "hawkstereo.bench.map:bench_map_command",
            "ground": "hawkstereo.bench.map_ground:bench_ground_command",
            "trunks": "hawkstereo.bench.trunks:bench_trunks_command",
            "batch": "hawkstereo.bench.batch:bench_batch_command",
            "cost": "hawkstereo.bench.cost:bench_cost_command",
            "fovea-tiles": "hawkstereo.bench.fovea_tiles:bench_fovea_tiles_command",
            "depth-survey": "hawkstereo.bench.depth_survey:bench_depth_survey_command",
            "pipeline": "hawkstereo.bench.pipeline:bench_pipeline_command",
            "postprocess": "hawkstereo.bench.postprocess:bench_postprocess_command",
            "presets": "hawkstereo.bench.presets:bench_presets_command",
            "odometry": "hawkstereo.bench.odometry:bench_odometry_command",
            "verify": "hawkstereo.bench.verify:bench_verify_command",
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
    from hawkstereo import warnlog

    try:
        with warnlog.capture() as found:  # each warning once on stderr, their count by kind last
            cli.main(args=argv, prog_name="hawkstereo", standalone_mode=False)
        if warnlog.count_line(found):
            click.echo(f"hawkstereo: {warnlog.count_line(found)}", err=True)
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
