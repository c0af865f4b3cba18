"""HESR inference with onnxruntime (no torch at run time).

Upscaler contract: ``fn(left uint8 HxW, right uint8 HxW) -> (left2 uint8 2Hx2W, right2, 2.0)``;
inputs are not mutated. Both views go through the network in one batch; large images are cut
into overlapping tiles (each tile carries ``OVERLAP`` low-resolution pixels of context, more than
the generator's receptive-field radius, so the tiled result equals the untiled one), and the tiles
of both views share that batch.

An ONNX model for ``make_onnx_upscaler``: one input (N, 1, H, W) float32 grey in [0, 1] with
dynamic N, H, W, one output (N, 1, 2H, 2W) in [0, 1].
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np

from hawkstereo.errors import HawkStereoError
from hawkstereo.onnxrt import onnx_session

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
HESR_ONNX = WEIGHTS_DIR / "hesr_x2_grey.onnx"
SRRESNET_ONNX = WEIGHTS_DIR / "srresnet_x2_grey.onnx"
TILE = 1024  # largest low-resolution tile side
OVERLAP = 16  # context pixels around each tile (receptive-field radius of the default model: 12)
SCALE = 2


@functools.lru_cache(maxsize=8)
def _session(path: str):
    """The model's cached session, checked once to be a x2 grey model on dynamic sizes."""
    p = Path(path)
    sess = onnx_session(path, "SR model")
    inputs = sess.get_inputs()
    if len(inputs) != 1 or len(inputs[0].shape) != 4 or inputs[0].shape[1] not in (1, "1"):
        raise HawkStereoError(
            f"SR model {p} must take one (N, 1, H, W) grey input, has {[(i.name, i.shape) for i in inputs]}"
        )
    probe = np.zeros((1, 1, 8, 12), np.float32)
    try:
        out = sess.run(None, {inputs[0].name: probe})[0]
    except Exception as exc:  # noqa: BLE001
        first = str(exc).strip().splitlines()[0]
        raise HawkStereoError(f"SR model {p} does not run on a dynamic-size grey input: {first}") from None
    if out.shape != (1, 1, 16, 24):
        raise HawkStereoError(f"SR model {p} is not a x2 grey model: (1,1,8,12) -> {out.shape}")
    return sess


def _spans(length: int, tile: int, overlap: int) -> list[tuple[int, int, int]]:
    """(core_start, core_end, window_start) along one axis; all windows have the same size."""
    n = max(1, math.ceil(length / tile))
    core = math.ceil(length / n)
    window = min(length, core + 2 * overlap)
    spans = []
    for i in range(n):
        a, b = i * core, min(length, (i + 1) * core)
        if a >= b:
            break
        s = min(max(a - overlap, 0), length - window)
        spans.append((a, b, s))
    return spans, window


def _check(view: np.ndarray, name: str) -> None:
    if not isinstance(view, np.ndarray) or view.dtype != np.uint8 or view.ndim != 2:
        desc = getattr(view, "dtype", type(view).__name__), getattr(view, "shape", None)
        raise HawkStereoError(f"SR upscaler expects a uint8 HxW grey {name} view, got {desc}")
    if min(view.shape) < 4:
        raise HawkStereoError(f"SR upscaler: {name} view {view.shape} is too small (min 4 px)")


def run_views(sess, views: list[np.ndarray], tile: int = TILE, overlap: int = OVERLAP) -> list[np.ndarray]:
    """Upscale grey uint8 images x2 with an onnxruntime session; same-shape views share batches."""
    name = sess.get_inputs()[0].name
    results: list[np.ndarray | None] = [None] * len(views)
    by_shape: dict[tuple[int, int], list[int]] = {}
    for i, v in enumerate(views):
        by_shape.setdefault(v.shape, []).append(i)
    for (h, w), idx in by_shape.items():
        ys, wh = _spans(h, tile, overlap)
        xs, ww = _spans(w, tile, overlap)
        batch, places = [], []
        for i in idx:
            img = views[i].astype(np.float32) * (1.0 / 255.0)  # a copy: the input is untouched
            for ya, yb, ys0 in ys:
                for xa, xb, xs0 in xs:
                    batch.append(img[ys0 : ys0 + wh, xs0 : xs0 + ww])
                    places.append((i, ya, yb, ys0, xa, xb, xs0))
        out = sess.run(None, {name: np.stack(batch)[:, None]})[0][:, 0]
        for i in idx:
            results[i] = np.empty((SCALE * h, SCALE * w), np.uint8)
        for k, (i, ya, yb, ys0, xa, xb, xs0) in enumerate(places):
            part = out[k, SCALE * (ya - ys0) : SCALE * (yb - ys0), SCALE * (xa - xs0) : SCALE * (xb - xs0)]
            results[i][SCALE * ya : SCALE * yb, SCALE * xa : SCALE * xb] = np.clip(part * 255.0 + 0.5, 0, 255).astype(
                np.uint8
            )
    return results


def make_onnx_upscaler(path: str):
    """Upscaler for any x2 grey ONNX model (see module docstring); loads (and checks) it now."""
    resolved = str(Path(path).expanduser().resolve())
    sess = _session(resolved)

    def upscale(left: np.ndarray, right: np.ndarray):
        _check(left, "left")
        _check(right, "right")
        left2, right2 = run_views(sess, [left, right])
        return left2, right2, float(SCALE)

    upscale.__name__ = f"onnx_upscaler[{Path(path).name}]"
    upscale.model_path = resolved
    return upscale


def upscale_hesr(left: np.ndarray, right: np.ndarray):
    """The shipped HESR model (spectral-normalised generator, pixel + adversarial training)."""
    return make_onnx_upscaler(str(HESR_ONNX))(left, right)


def upscale_srresnet(left: np.ndarray, right: np.ndarray):
    """The shipped pixel-loss-only model (the paper's "SR" / SRResNet baseline)."""
    return make_onnx_upscaler(str(SRRESNET_ONNX))(left, right)


def upscale_image(image: np.ndarray, path: str | Path = HESR_ONNX) -> np.ndarray:
    """Single grey image x2 (benchmarks)."""
    _check(image, "input")
    return run_views(_session(str(Path(path).resolve())), [image])[0]
