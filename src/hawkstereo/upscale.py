"""Upscaling stage: resample both views by eta = 2 before matching.

Contract: ``fn(left, right) -> (left2, right2, eta)``. The pipeline scales the calibration
and every matcher pixel parameter by the eta returned here. The learned models (``hesr``,
``srresnet``, ``onnx:PATH``) live in `hawkstereo.sr.infer` and need only onnxruntime.
"""

from __future__ import annotations

import cv2
import numpy as np

from hawkstereo.registry import Registry

UPSCALERS = Registry(
    "upscaler",
    {
        "none": "hawkstereo.upscale:no_upscale",
        "bicubic": "hawkstereo.upscale:bicubic",
        "lanczos": "hawkstereo.upscale:lanczos",
        "hesr": "hawkstereo.sr.infer:upscale_hesr",
        "srresnet": "hawkstereo.sr.infer:upscale_srresnet",
        "onnx": "hawkstereo.sr.infer:make_onnx_upscaler",
    },
    factories={"onnx": "PATH"},
)


def no_upscale(left: np.ndarray, right: np.ndarray):
    return left, right, 1.0


def _resize_x2(image: np.ndarray, interpolation: int) -> np.ndarray:
    h, w = image.shape[:2]
    # cv2.resize uses the pixel-centre convention of calib.scaled: x' = 2 (x + 0.5) - 0.5.
    return cv2.resize(image, (2 * w, 2 * h), interpolation=interpolation)


def bicubic(left: np.ndarray, right: np.ndarray):
    return _resize_x2(left, cv2.INTER_CUBIC), _resize_x2(right, cv2.INTER_CUBIC), 2.0


def lanczos(left: np.ndarray, right: np.ndarray):
    return _resize_x2(left, cv2.INTER_LANCZOS4), _resize_x2(right, cv2.INTER_LANCZOS4), 2.0
