"""The ``hawkstereo`` command line. Bad input ends in one line on stderr and exit code 2."""

from __future__ import annotations

import importlib
import json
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


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]},
             lazy={"map": "hawkstereo.mapping.cli:map_command"})
@click.version_option(package_name="hawkstereo")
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


def _split(values: tuple[str, ...]) -> list[str]:
    return [v.strip() for item in values for v in item.split(",") if v.strip()]


STAGE_OPTIONS = [
    click.option("--enhance", default="none", show_default=True,
                 help="none | he | clahe | retinex | hehdr-paper | hehdr"),
    click.option("--upscale", default="none", show_default=True,
                 help="none | bicubic | lanczos | hesr | srresnet | onnx:PATH (x2 grey model)"),
    click.option("--matcher", default="sgbm", show_default=True,
                 help="bm | sgbm | sgbm-3way | sgbm-hh | sgbm-hh4 | hitnet | onnx:PATH"),
    click.option("--param", "params", multiple=True, metavar="NAME=VALUE",
                 help="matcher parameter in native-grid pixels (see `hawkstereo params`); repeatable"),
    click.option("--fovea", "fovea_px", type=float, default=None, metavar="PX",
                 help="with --upscale: match the fine grid only where native disparity <= PX (far field)"),
]


def stage_options(fn):
    for option in reversed(STAGE_OPTIONS):
        fn = option(fn)
    return fn


@cli.command()
@click.argument("left", type=click.Path(path_type=Path))
@click.argument("right", type=click.Path(path_type=Path))
@click.option("--calib", "calib_path", type=click.Path(path_type=Path),
              help="calib.txt (Middlebury/ETH3D, KITTI, Karlsruhe) or DepthAI JSON")
@click.option("--rectify", "rectify_spec", metavar="CALIB", default=None,
              help="unrectified pair: rectify first with this calibration (OpenCV stereo YAML/XML, a EuRoC mav0 "
                   "folder, or LEFT.yaml,RIGHT.yaml Kalibr files); --calib is then optional")
@click.option("--out", "out_dir", required=True, type=click.Path(path_type=Path), help="output folder")
@stage_options
@click.option("--max-depth", type=float, default=None, help="drop points farther than this (metres)")
@click.option("--check-rectified/--no-check-rectified", default=True, show_default=True,
              help="refuse pairs whose features are vertically offset")
def depth(left, right, calib_path, rectify_spec, out_dir, enhance, upscale, matcher, params, fovea_px, max_depth,
          check_rectified):
    """Disparity, depth and a point cloud for one rectified pair (or an unrectified one with --rectify)."""
    from hawkstereo.calib import load_calibration
    from hawkstereo.imageio import atomic_write_text, read_grey
    from hawkstereo.outputs import write_depth_outputs
    from hawkstereo.pipeline import run_pipeline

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
    result = run_pipeline(left_img, right_img, calib, enhance=enhance, upscale=upscale, matcher=matcher,
                          matcher_params=_parse_params(params), check_rectification=check_rectified,
                          fovea_px=fovea_px)
    summary = write_depth_outputs(out_dir, result, left_img, max_depth)
    summary.update(config=result.config, timings_s=result.timings_s, calib=result.calib.to_dict(),
                   median_depth_m=_nanmedian(result.depth_m))
    atomic_write_text(out_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
    timing = ", ".join(f"{k} {v * 1000:.0f} ms" for k, v in result.timings_s.items())
    click.echo(f"{out_dir}: {summary['points']} points, density {100 * summary['density']:.1f} %, "
               f"median depth {summary['median_depth_m']:.2f} m ({timing})")


def _nanmedian(values) -> float:
    import numpy as np

    finite = values[np.isfinite(values)]
    return float(np.median(finite)) if finite.size else float("nan")


def _load_pairs(dataset: Path):
    from hawkstereo import datasets

    if (dataset / "middlebury_2b-t").is_dir() or (dataset / "eth3d_two_view").is_dir():
        return datasets.gt_pairs(dataset), []
    pairs, errors = [], []
    dirs = datasets.dataset_dirs(dataset)
    if not dirs:
        raise HawkStereoError(f"{dataset} holds no dataset folder (im0.png, im1.png, calib.txt, disp0*.pfm)")
    for folder in dirs:
        try:
            pairs.append(datasets.load_dataset_dir(folder))
        except HawkStereoError as exc:  # a bad folder is reported, the rest still evaluated
            errors.append(str(exc))
    return pairs, errors


def run_evaluation(pairs, config_list, out_dir: Path, far_threshold: float, params: dict, images: bool,
                   stem: str = "eval", errors: list[str] | None = None) -> list[dict]:
    from rich.progress import Progress

    from hawkstereo import evaluation
    from hawkstereo.report import write_results

    errors = list(errors or [])
    with Progress(transient=True) as progress:
        task = progress.add_task("evaluating", total=len(pairs) * len(config_list))
        rows = evaluation.evaluate(pairs, config_list, far_threshold, params,
                                   out_dir / "images" if images else None,
                                   progress=lambda: progress.advance(task), on_error=errors.append)
    md = evaluation.table(rows)
    if errors:
        md += "\nSkipped:\n" + "".join(f"- {e}\n" for e in errors)
    write_results(out_dir, stem, {"far_threshold_px": far_threshold, "matcher_params": params,
                                  "rows": rows, "errors": errors}, md)
    for e in errors:
        click.echo(f"hawkstereo: skipped: {e}", err=True)
    return rows, md


@cli.command("eval")
@click.argument("dataset", type=click.Path(path_type=Path))
@click.option("--enhance", multiple=True, default=["none"], show_default=True, help="comma list or repeated")
@click.option("--upscale", multiple=True, default=["none"], show_default=True, help="comma list or repeated")
@click.option("--matcher", multiple=True, default=["sgbm"], show_default=True, help="comma list or repeated")
@click.option("--param", "params", multiple=True, metavar="NAME=VALUE", help="matcher parameter (native px)")
@click.option("--fovea", multiple=True, default=["none"], show_default=True,
              help="deep-fovea thresholds in native px (comma list; 'none' = full-frame), used with --upscale")
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=Path("out/eval"), show_default=True)
@click.option("--far-threshold", type=float, default=10.0, show_default=True,
              help="far field = pixels whose GT disparity is at most this (native px)")
@click.option("--images/--no-images", default=True, show_default=True, help="write disparity and error PNGs")
def eval_command(dataset, enhance, upscale, matcher, params, fovea, out_dir, far_threshold, images):
    """bad-N / EPE / density table for a dataset folder, a folder of them, or the shared data root."""
    from hawkstereo.evaluation import configs

    pairs, errors = _load_pairs(dataset)
    config_list = configs(_split(enhance), _split(upscale), _split(matcher), _split(fovea))
    rows, md = run_evaluation(pairs, config_list, out_dir, far_threshold, _parse_params(params), images,
                              errors=errors)
    click.echo(md)
    click.echo(f"wrote {out_dir / 'eval.json'} and {out_dir / 'eval.md'}")
    if not rows:
        raise HawkStereoError("no pair could be evaluated")


@cli.command()
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=Path("out/demo"), show_default=True)
def demo(out_dir):
    """Run on scikit-image's bundled Middlebury Motorcycle pair; write every output and a comparison."""
    from hawkstereo.datasets import motorcycle_skimage
    from hawkstereo.evaluation import configs
    from hawkstereo.outputs import write_depth_outputs
    from hawkstereo.pipeline import run_pipeline

    pair = motorcycle_skimage()
    result = run_pipeline(pair.left, pair.right, pair.calib, matcher="sgbm")
    summary = write_depth_outputs(out_dir / "sgbm", result, pair.left_rgb)
    click.echo(f"{out_dir / 'sgbm'}: {summary['points']} points, density {100 * summary['density']:.1f} %")
    config_list = configs(["none", "he"], ["none"], ["sgbm"]) + configs(["none"], ["bicubic"], ["sgbm"], ["none", "10"])
    config_list += [c for c in configs(["hehdr"], ["none"], ["sgbm"]) + configs(["none"], ["hesr"], ["sgbm"])
                    if _available(c)]
    rows, md = run_evaluation([pair], config_list, out_dir, 10.0, {}, True, stem="demo")
    click.echo(md)
    click.echo(f"wrote {out_dir}")


def _available(config: dict) -> bool:
    """Whether the stages a config names can be loaded here (optional models may be absent)."""
    from hawkstereo.enhance import ENHANCERS
    from hawkstereo.upscale import UPSCALERS

    try:
        ENHANCERS.get(config["enhance"])
        UPSCALERS.get(config["upscale"])
        return True
    except (HawkStereoError, ImportError, AttributeError):
        return False


@cli.command()
def params():
    """The matcher parameters: defaults, ranges and how each scales with eta (markdown)."""
    from hawkstereo.stereo.classic import params_markdown

    click.echo(params_markdown())


cli.add_command(LazyGroup("bench", help="Benchmarks that write JSON, markdown and PNG.", lazy={
    "lighting": "hawkstereo.bench.lighting:bench_lighting_command",
    "sr": "hawkstereo.bench.sr:bench_sr_command",
    "ranging": "hawkstereo.bench.ranging:bench_ranging_command",
}))
cli.add_command(LazyGroup("sr", help="HESR super-resolution: training and export (needs the train extra).", lazy={
    "train": "hawkstereo.sr.train:sr_train_command",
    "export": "hawkstereo.sr.export:sr_export_command",
}))
cli.add_command(LazyGroup("synth", help="Synthetic orchard scenes with exact ground truth (Mitsuba 3).", lazy={
    "orchard": "hawkstereo.synth.cli:synth_orchard_command",
    "sequence": "hawkstereo.synth.cli:synth_sequence_command",
}))


def main(argv=None) -> int:
    try:
        cli.main(args=argv, prog_name="hawkstereo", standalone_mode=False)
    except HawkStereoError as exc:
        click.echo(f"hawkstereo: error: {exc}", err=True)
        return 2
    except click.exceptions.Abort:
        click.echo("hawkstereo: aborted", err=True)
        return 130
    except click.ClickException as exc:
        exc.show()
        return 2
    except OSError as exc:
        click.echo(f"hawkstereo: error: {exc}", err=True)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
