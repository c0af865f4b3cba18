"""Classical enhancers from OpenCV: the baselines HEHDR must beat."""

from __future__ import annotations

import cv2
import numpy as np

from hawkstereo.enhance import per_view


def identity(left: np.ndarray, right: np.ndarray):
    return left.copy(), right.copy()


def _equalise(image: np.ndarray) -> np.ndarray:
    return cv2.equalizeHist(image)


def _clahe(image: np.ndarray, clip_limit: float = 2.0, tiles: int = 8) -> np.ndarray:
    return cv2.createCLAHE(clipLimit=clip_limit, tileGridSize=(tiles, tiles)).apply(image)


histogram_equalisation = per_view(_equalise)
clahe = per_view(_clahe)
