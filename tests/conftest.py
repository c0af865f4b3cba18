"""Shared fixtures: the bundled Motorcycle pair (always there) and the shared data folder (may not be)."""

from pathlib import Path

import numpy as np
import pytest

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def shared(*parts: str) -> Path:
    """A path inside ../shared/data, skipping the test with a reason when it is absent."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"needs shared data {path} (not present on this machine)")
    return path


@pytest.fixture(scope="session")
def motorcycle():
    from hawkstereo.datasets import motorcycle_skimage

    return motorcycle_skimage()


def textured(shape=(120, 200), seed=0) -> np.ndarray:
    """Random texture, smoothed so sub-pixel interpolation has something to work with."""
    import cv2

    rng = np.random.default_rng(seed)
    noise = rng.random(shape).astype(np.float32)
    smooth = cv2.GaussianBlur(noise, (0, 0), 1.0)
    smooth = (smooth - smooth.min()) / (smooth.max() - smooth.min())
    return (smooth * 255).astype(np.uint8)


def shifted_pair(disparity: int, shape=(120, 240), seed=0):
    """A pair with an exact constant disparity d: left(x) = right(x - d)."""
    wide = textured((shape[0], shape[1] + disparity), seed)
    left = wide[:, : shape[1]].copy()
    right = wide[:, disparity:].copy()
    return left, right


MEASURED_MARGIN = 0.10  # a headline score may move 10 % either way before its test fails (then re-measure it)


def measured(value: float, rel: float = MEASURED_MARGIN):
    """``pytest.approx`` around a measured number: ``assert bad3 == measured(11.25)``."""
    return pytest.approx(value, rel=rel)
