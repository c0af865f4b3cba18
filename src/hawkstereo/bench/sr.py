"""SR benchmark: PSNR / SSIM (Y channel, 2-px border cropped) and CPU time of x2 upscalers.

Sets:
- Set5 x2 (``sr_eval_set5``): HR = ``*_GT.bmp`` (cropped to even size), LR = OpenCV bicubic
  (``INTER_CUBIC``) downsampling of the colour HR; every method gets the grey Y channel
  (ITU-R 601, OpenCV ``YCrCb``) of the LR, and is scored against the Y of the HR. The provided
  ``*_GT_scale_2.bmp`` files are used as a second LR only if they are true half-size LR images.
- MiddEval3 Motorcycle, a real low/high pair: ``middeval3_trainingQ/Motorcycle/im0.png`` as input,
  ``middeval3_H/Motorcycle/im0.png`` as reference (both cropped to the common 2x size).

Methods: bicubic, Lanczos (OpenCV), OpenCV ``dnn_superres`` FSRCNN_x2 and ESPCN_x2 (fed the grey
image as three equal channels; their Y output is kept), the shipped pixel-loss model (``srresnet``)
and HESR (onnxruntime). Time: median over repetitions of one 640x400 grey image, same process.
Writes ``sr_bench.json``, ``sr_bench.md`` and ``sr_crops.png`` in ``--out``.

Cases (`load_sets`) -> run (`run_methods`: one `SRRow` per method and image, `time_methods`) ->
summary (`summarise`, `target_check` against `TARGET`) -> report (`markdown_table`, `_plot_crops`).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import click
import cv2
import numpy as np

from hawkstereo.bench import data_option, out_option
from hawkstereo.errors import HawkStereoError
from hawkstereo.imageio import atomic_write_text
from hawkstereo.report import environment, save_figure

SET5 = ("baby", "bird", "butterfly", "head", "woman")
BORDER = 2
SET5_CUBIC, SET5_PROVIDED, MOTORCYCLE = "Set5 (cv2 bicubic LR)", "Set5 (provided LR)", "Motorcycle Q->H"
SHOWN = ("butterfly", "Motorcycle")  # images whose crops are plotted
TABLE_IMAGES = ("butterfly", "bird")  # Set5 images with their own PSNR column


@dataclass(frozen=True)
class Target:
    """The shipped model's claim: ``method`` beats ``rival`` on mean PSNR in every set and on time."""

    method: str = "HESR"
    rival: str = "FSRCNN_x2"


TARGET = Target()


def y_channel(bgr: np.ndarray) -> np.ndarray:
    if bgr.ndim == 2:
        return bgr
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2YCrCb)[:, :, 0]


def _read_bgr(path: Path) -> np.ndarray:
    if not path.is_file():
        raise HawkStereoError(f"SR benchmark data missing: {path} (pass --data pointing at the shared data folder)")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise HawkStereoError(f"cannot read {path}")
    return img


def _crop(image: np.ndarray, border: int) -> np.ndarray:
    """``image`` without ``border`` px on each side (border 0: the whole image)."""
    h, w = image.shape[:2]
    return image[border : h - border, border : w - border]


def psnr(pred: np.ndarray, ref: np.ndarray, border: int = BORDER) -> float:
    """PSNR (dB, peak 255) after cropping ``border`` px; inf for identical images."""
    from skimage.metrics import peak_signal_noise_ratio

    with np.errstate(divide="ignore"):  # identical images: mse 0 gives inf, as it should
        return float(peak_signal_noise_ratio(_crop(ref, border), _crop(pred, border), data_range=255.0))


def ssim(pred: np.ndarray, ref: np.ndarray, border: int = BORDER) -> float:
    from skimage.metrics import structural_similarity

    a = _crop(pred, border).astype(np.float64)
    b = _crop(ref, border).astype(np.float64)
    return float(
        structural_similarity(a, b, data_range=255.0, gaussian_weights=True, sigma=1.5, use_sample_covariance=False)
    )


# ---------------------------------------------------------------- methods


def _dnn_method(model_path: Path, algo: str):
    if not model_path.is_file():
        raise HawkStereoError(f"SR benchmark data missing: {model_path}")
    if not hasattr(cv2, "dnn_superres"):
        raise HawkStereoError("cv2.dnn_superres missing: install opencv-contrib-python-headless 4.x")
    sr = cv2.dnn_superres.DnnSuperResImpl_create()
    sr.readModel(str(model_path))
    sr.setModel(algo, 2)

    def run(grey: np.ndarray) -> np.ndarray:
        out = sr.upsample(cv2.merge([grey, grey, grey]))
        return y_channel(out)

    return run


def _onnx_method(path: Path):
    from hawkstereo.sr.infer import _session, run_views

    sess = _session(str(Path(path).resolve()))
    return lambda grey: run_views(sess, [grey])[0]


def build_methods(
    data: Path, hesr: Path | None = None, srresnet: Path | None = None, extra: dict[str, Path] | None = None
) -> dict:
    from hawkstereo.sr.infer import HESR_ONNX, SRRESNET_ONNX

    models = data / "sr_models" / "opencv_dnn_superres"
    methods = {
        "bicubic": lambda g: cv2.resize(g, (2 * g.shape[1], 2 * g.shape[0]), interpolation=cv2.INTER_CUBIC),
        "lanczos": lambda g: cv2.resize(g, (2 * g.shape[1], 2 * g.shape[0]), interpolation=cv2.INTER_LANCZOS4),
        "FSRCNN_x2": _dnn_method(models / "FSRCNN_x2.pb", "fsrcnn"),
        "ESPCN_x2": _dnn_method(models / "ESPCN_x2.pb", "espcn"),
        "SR (pixel loss)": _onnx_method(srresnet or SRRESNET_ONNX),
        "HESR": _onnx_method(hesr or HESR_ONNX),
    }
    for name, path in (extra or {}).items():
        methods[name] = _onnx_method(path)
    return methods


# ---------------------------------------------------------------- sets


def load_sets(data: Path) -> dict[str, list[tuple[str, np.ndarray, np.ndarray]]]:
    """set name -> [(image name, LR grey uint8, HR Y uint8)]."""
    data = Path(data)
    if not data.is_dir():
        raise HawkStereoError(f"shared data folder not found: {data} (pass --data)")
    set5, set5_provided = [], []
    for name in SET5:
        gt = _read_bgr(data / "sr_eval_set5" / f"{name}_GT.bmp")
        h, w = (gt.shape[0] // 2) * 2, (gt.shape[1] // 2) * 2
        gt = gt[:h, :w]
        lr = cv2.resize(gt, (w // 2, h // 2), interpolation=cv2.INTER_CUBIC)
        set5.append((name, y_channel(lr), y_channel(gt)))
        provided = data / "sr_eval_set5" / f"{name}_GT_scale_2.bmp"
        if provided.is_file():
            p = cv2.imread(str(provided), cv2.IMREAD_COLOR)
            if p is not None and p.shape[:2] == (h // 2, w // 2):
                set5_provided.append((name, y_channel(p), y_channel(gt)))
    q = _read_bgr(data / "middeval3_trainingQ" / "Motorcycle" / "im0.png")
    hr = _read_bgr(data / "middeval3_H" / "Motorcycle" / "im0.png")
    h = min(q.shape[0], hr.shape[0] // 2)
    w = min(q.shape[1], hr.shape[1] // 2)
    sets = {SET5_CUBIC: set5, MOTORCYCLE: [("Motorcycle", y_channel(q[:h, :w]), y_channel(hr[: 2 * h, : 2 * w]))]}
    if set5_provided:
        sets[SET5_PROVIDED] = set5_provided
    return sets


def _timing_image(sets: dict) -> np.ndarray:
    """A 640x400 crop of the Motorcycle LR view (already loaded with the sets)."""
    return np.ascontiguousarray(sets[MOTORCYCLE][0][1][:400, :640])


def time_methods(methods: dict, image: np.ndarray, reps: int) -> dict[str, float]:
    """Median seconds per call; methods run round-robin so a change of machine load hits all alike."""
    times: dict[str, list[float]] = {m: [] for m in methods}
    for fn in methods.values():
        fn(image)  # warm-up
    for _ in range(reps):
        for m, fn in methods.items():
            t0 = time.perf_counter()
            fn(image)
            times[m].append(time.perf_counter() - t0)
    return {m: float(np.median(v)) for m, v in times.items()}


# ---------------------------------------------------------------- run


@dataclass(frozen=True)
class SRRow:
    """One method on one image, scores rounded as reported (PSNR 3 decimals, SSIM 4)."""

    method: str
    set: str
    image: str
    psnr: float
    ssim: float


def score(method: str, set_name: str, image: str, pred: np.ndarray, ref: np.ndarray) -> SRRow:
    if pred.shape != ref.shape:  # a model may return a pixel more or less than 2x: compare the common part
        hh, ww = min(pred.shape[0], ref.shape[0]), min(pred.shape[1], ref.shape[1])
        pred, ref = pred[:hh, :ww], ref[:hh, :ww]
    return SRRow(method, set_name, image, round(psnr(pred, ref), 3), round(ssim(pred, ref), 4))


def run_methods(methods: dict, sets: dict) -> tuple[list[SRRow], dict[str, dict[str, np.ndarray]]]:
    """Every method on every image; and the outputs of the `SHOWN` images, for the crops figure."""
    rows, outputs = [], {}
    for mname, fn in methods.items():
        for sname, items in sets.items():
            for iname, lr, ref in items:
                pred = fn(lr)
                rows.append(score(mname, sname, iname, pred, ref))
                if iname in SHOWN and sname != SET5_PROVIDED:
                    outputs.setdefault(iname, {})[mname] = pred
    return rows, outputs


# ---------------------------------------------------------------- summary


def summarise(rows: Sequence[SRRow], times: dict[str, float]) -> dict:
    """Per method and set: the image scores and their means (PSNR 3 decimals, SSIM 4); time per 640x400 image."""
    methods: dict = {}
    for r in rows:
        sets = methods.setdefault(r.method, {"sets": {}})["sets"]
        sets.setdefault(r.set, {"images": {}})["images"][r.image] = {"psnr": r.psnr, "ssim": r.ssim}
    for rec in methods.values():
        for entry in rec["sets"].values():
            per = entry["images"].values()
            entry["mean_psnr"] = round(float(np.mean([v["psnr"] for v in per])), 3)
            entry["mean_ssim"] = round(float(np.mean([v["ssim"] for v in per])), 4)
    for mname, t in times.items():
        methods[mname]["time_640x400_s"] = round(t, 4)
    return methods


def target_check(methods: dict, target: Target = TARGET) -> dict:
    """Does ``target.method`` beat ``target.rival`` on mean PSNR in every set and on time?"""
    if target.method not in methods or target.rival not in methods:
        return {"available": False}
    mine, rival = methods[target.method], methods[target.rival]
    psnr = {
        s: {
            target.method: mine["sets"][s]["mean_psnr"],
            target.rival: rival["sets"][s]["mean_psnr"],
            "met": mine["sets"][s]["mean_psnr"] > rival["sets"][s]["mean_psnr"],
        }
        for s in mine["sets"]
    }
    time_met = mine["time_640x400_s"] < rival["time_640x400_s"]
    return {
        "available": True,
        "method": target.method,
        "rival": target.rival,
        "psnr": psnr,
        "time_met": time_met,
        "met": time_met and all(v["met"] for v in psnr.values()),
    }


def _notes(sets: dict, reps: int) -> dict:
    notes = {}
    if SET5_PROVIDED not in sets:
        notes["set5_provided_lr"] = (
            "the provided *_GT_scale_2.bmp files have the HR size (bicubic re-upsampled), "
            "not true x2 LR images, so they were not used"
        )
    notes["protocol"] = (
        "PSNR/SSIM on OpenCV YCrCb Y (ITU-R 601), 2-px border cropped; "
        "SSIM Gaussian 11x11 sigma 1.5; time = median of "
        f"{reps} round-robin runs on one 640x400 grey image (after one warm-up)"
    )
    return notes


def _environment(hesr: Path | None, srresnet: Path | None) -> dict:
    import onnxruntime

    return {
        **environment(),
        "opencv_threads": cv2.getNumThreads(),
        "onnxruntime": onnxruntime.__version__,
        "onnxruntime_threads": "default (one per physical core)",
        "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS"),
        "hesr_model": str(hesr) if hesr else "shipped",
        "srresnet_model": str(srresnet) if srresnet else "shipped",
    }


def run_benchmark(
    data: Path,
    out: Path,
    reps: int = 7,
    hesr: Path | None = None,
    srresnet: Path | None = None,
    extra: dict[str, Path] | None = None,
    plot: bool = True,
) -> dict:
    data, out = Path(data), Path(out)
    sets = load_sets(data)
    methods = build_methods(data, hesr, srresnet, extra)
    rows, outputs = run_methods(methods, sets)
    summary = summarise(rows, time_methods(methods, _timing_image(sets), reps))
    results = {
        "methods": summary,
        "notes": _notes(sets, reps),
        "target": target_check(summary),
        "rows": [asdict(r) for r in rows],
        "environment": _environment(hesr, srresnet),
    }
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "sr_bench.json", json.dumps(results, indent=2))
    atomic_write_text(out / "sr_bench.md", markdown_table(results))
    if plot:
        _plot_crops(outputs, sets, out / "sr_crops.png")
    return results


# ---------------------------------------------------------------- report


def table_columns(set_names: Sequence[str]) -> list[tuple[str, Callable[[str, dict], str]]]:
    """(header, cell from (method, its summary)): one list, so header and cells cannot drift apart."""
    columns: list[tuple[str, Callable[[str, dict], str]]] = [("method", lambda m, rec: m)]
    for s in set_names:
        columns += [
            (f"{s} PSNR", lambda m, rec, s=s: f"{rec['sets'][s]['mean_psnr']:.2f}"),
            (f"{s} SSIM", lambda m, rec, s=s: f"{rec['sets'][s]['mean_ssim']:.4f}"),
        ]
    columns += [
        (f"{i} PSNR", lambda m, rec, i=i: f"{rec['sets'][SET5_CUBIC]['images'][i]['psnr']:.2f}") for i in TABLE_IMAGES
    ]
    return columns + [("time 640x400 (s)", lambda m, rec: f"{rec['time_640x400_s']:.3f}")]


def _target_line(t: dict) -> str:
    psnr = "; ".join(f"{s} {v[t['method']]:.2f} vs {v[t['rival']]:.2f}" for s, v in t["psnr"].items())
    return (
        f"Target ({t['method']} beats {t['rival']} on mean PSNR in every set and on time): "
        f"{'met' if t['met'] else 'not met'} (PSNR {psnr}; time {'met' if t['time_met'] else 'not met'})"
    )


def markdown_table(results: dict) -> str:
    methods = results["methods"]
    columns = table_columns(list(next(iter(methods.values()))["sets"]))
    lines = ["| " + " | ".join(h for h, _ in columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(m, rec) for _, cell in columns) + " |" for m, rec in methods.items()]
    notes = "\n".join(f"- {k}: {v}" for k, v in results.get("notes", {}).items())
    target = results.get("target", {})
    tail = "\n" + _target_line(target) + "\n" if target.get("available") else ""
    return "\n".join(lines) + "\n\n" + notes + "\n" + tail


def _plot_crops(outputs: dict, sets: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    refs = {
        "butterfly": next(r for n, _, r in sets[SET5_CUBIC] if n == "butterfly"),
        "Motorcycle": sets[MOTORCYCLE][0][2],
    }
    boxes = {"butterfly": (60, 60, 120), "Motorcycle": (420, 700, 160)}  # y, x, size (HR pixels)
    rows = [r for r in SHOWN if r in outputs]
    cols = list(next(iter(outputs.values())).keys()) + ["HR reference"]
    fig, axes = plt.subplots(len(rows), len(cols), figsize=(2.2 * len(cols), 2.75 * len(rows)), squeeze=False)
    for i, r in enumerate(rows):
        y, x, s = boxes[r]
        for j, c in enumerate(cols):
            img = refs[r] if c == "HR reference" else outputs[r][c]
            ax = axes[i][j]
            ax.imshow(img[y : y + s, x : x + s], cmap="gray", vmin=0, vmax=255, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if c != "HR reference":
                ax.set_title(f"{c}\n{psnr(img, refs[r]):.2f} dB", fontsize=8)
            else:
                ax.set_title(c, fontsize=8)
            if j == 0:
                ax.set_ylabel(r, fontsize=9)
    fig.tight_layout()
    save_figure(fig, path)


@click.command("sr")
@data_option("shared data folder (relative to the current directory)")
@out_option("bench_sr")
@click.option("--reps", default=7, show_default=True, help="timing repetitions (median reported)")
@click.option("--hesr", "hesr", default=None, type=click.Path(), help="HESR ONNX model (default: shipped)")
@click.option(
    "--srresnet", "srresnet", default=None, type=click.Path(), help="pixel-loss SR ONNX model (default: shipped)"
)
@click.option("--extra", "extra", multiple=True, help="more ONNX models to compare, NAME=PATH")
def bench_sr_command(data, out, reps, hesr, srresnet, extra):
    """PSNR/SSIM and time of x2 SR on Set5 and the real MiddEval3 Motorcycle Q->H pair."""
    extras = {}
    for e in extra:
        if "=" not in e:
            raise HawkStereoError(f"--extra {e!r} must be NAME=PATH")
        k, v = e.split("=", 1)
        extras[k] = Path(v)
    results = run_benchmark(
        Path(data),
        Path(out),
        reps=reps,
        hesr=Path(hesr) if hesr else None,
        srresnet=Path(srresnet) if srresnet else None,
        extra=extras,
    )
    click.echo(markdown_table(results))
    click.echo(f"wrote {Path(out) / 'sr_bench.json'}, sr_bench.md, sr_crops.png")
