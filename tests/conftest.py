"""Shared fixtures: the bundled Motorcycle pair (always there) and the shared data folder (may not be)."""

import os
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


@pytest.fixture()
def motorcycle_dir(tmp_path, motorcycle):
    """The bundled Motorcycle pair on disk as a Middlebury folder: im0/im1.png, calib.txt (vmax 70 px), GT PFM."""
    from hawkstereo.calib import write_middlebury_calib
    from hawkstereo.imageio import write_image, write_pfm

    folder = tmp_path / "Motorcycle"
    write_image(folder / "im0.png", motorcycle.left)
    write_image(folder / "im1.png", motorcycle.right)
    write_pfm(folder / "disp0GT.pfm", np.where(np.isfinite(motorcycle.gt), motorcycle.gt, np.inf))
    write_middlebury_calib(motorcycle.calib, folder / "calib.txt")
    return folder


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


# ---------------------------------------------------------------- fuzzing (test_fuzz_readers, test_fuzz_issue20)
# CI runs a fixed, derandomised set; HAWKSTEREO_FUZZ_EXAMPLES=2000 hunts longer with fresh random cases.
_HUNT = os.environ.get("HAWKSTEREO_FUZZ_EXAMPLES")


def fuzz_settings():
    from hypothesis import HealthCheck, settings

    return settings(
        max_examples=int(_HUNT or 40),
        deadline=None,
        derandomize=not _HUNT,
        suppress_health_check=[HealthCheck.too_slow],
    )


def json_values(max_leaves: int = 20, max_list: int = 4):
    """Any JSON value a careless or hostile file may hold where an object or a matrix belongs."""
    from hypothesis import strategies as st

    return st.recursive(
        st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
        lambda inner: st.lists(inner, max_size=max_list) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
        max_leaves=max_leaves,
    )
