"""Evaluation sets: each loader returns `GTPair`s (grey pair, GT disparity, calibration, mask).

Two entry points: `load_dataset_dir` for any folder in the Middlebury 2014 / ETH3D layout
(``im0.png``, ``im1.png``, ``calib.txt``, ``disp0.pfm`` or ``disp0GT.pfm``, optional
``mask0nocc.png``), and `gt_pairs` for every ground-truth pair in the shared data folder
(whose sets use several other layouts and GT encodings).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hawkstereo.calib import StereoCalibration
from hawkstereo.calib_formats import load_calibration
from hawkstereo.errors import HawkStereoError
from hawkstereo.imageio import natural_key, read_disparity, read_grey, to_grey


@dataclass
class GTPair:
    name: str
    left: np.ndarray  # uint8 grey
    right: np.ndarray
    gt: np.ndarray  # float32 disparity px, NaN unknown
    calib: StereoCalibration | None = None
    mask: np.ndarray | None = None  # bool, True = non-occluded
    left_rgb: np.ndarray | None = None


GT_NAMES = ("disp0GT.pfm", "disp0.pfm")


def is_dataset_dir(path: Path) -> bool:
    path = Path(path)
    return (path / "im0.png").is_file() and (path / "im1.png").is_file()


def _read_mask(path: Path) -> np.ndarray:
    mask = read_grey(path)
    return mask == 255  # Middlebury: 255 non-occluded, 128 occluded, 0 unknown


def load_dataset_dir(path: str | Path, require_gt: bool = True) -> GTPair:
    """One pair in the Middlebury 2014 / ETH3D layout."""
    path = Path(path)
    if not path.is_dir():
        raise HawkStereoError(f"dataset folder not found: {path}")
    if not is_dataset_dir(path):
        raise HawkStereoError(f"{path} is not a dataset folder: it needs im0.png and im1.png")
    gt_file = next((path / n for n in GT_NAMES if (path / n).is_file()), None)
    if gt_file is None and require_gt:
        raise HawkStereoError(f"{path} has no ground truth ({' or '.join(GT_NAMES)})")
    calib_file = path / "calib.txt"
    calib = load_calibration(calib_file) if calib_file.is_file() else None
    mask_file = path / "mask0nocc.png"
    left = read_grey(path / "im0.png")
    gt = read_disparity(gt_file) if gt_file else np.full(left.shape, np.nan, np.float32)
    return GTPair(
        name=path.name,
        left=left,
        right=read_grey(path / "im1.png"),
        gt=gt,
        calib=calib,
        mask=_read_mask(mask_file) if mask_file.is_file() else None,
    )


def dataset_dirs(root: str | Path) -> list[Path]:
    """The dataset folder itself, or its sub-folders that are dataset folders, sorted."""
    root = Path(root)
    if is_dataset_dir(root):
        return [root]
    if not root.is_dir():
        raise HawkStereoError(f"dataset folder not found: {root}")
    found = sorted((p for p in root.iterdir() if is_dataset_dir(p)), key=lambda p: natural_key(p.name))
    return found


# ---------------------------------------------------------------- bundled and shared sets

# scikit-image's docstring gives the calibration valid for its down-sampled Motorcycle pair.
MOTORCYCLE_SKIMAGE_CALIB = StereoCalibration(
    fx=994.978,
    fy=994.978,
    cx=311.193,
    cy=254.877,
    baseline_m=0.193001,
    doffs=31.086,
    width=741,
    height=500,
    max_disparity=70.0,
)


def motorcycle_skimage() -> GTPair:
    """Middlebury 2014 Motorcycle as shipped inside scikit-image (no download)."""
    from skimage import data

    left, right, disp = data.stereo_motorcycle()
    gt = np.asarray(disp, dtype=np.float32).copy()
    gt[~np.isfinite(gt)] = np.nan
    return GTPair("Motorcycle-skimage", to_grey(left), to_grey(right), gt, MOTORCYCLE_SKIMAGE_CALIB, left_rgb=left)


def motorcycle_640x400():
    """The bundled Motorcycle pair resampled to an OAK-D's 640x400 (grey left, right, calibration): the
    frame every timing benchmark quotes. sx != sy is fine: fx and fy are kept apart."""
    import cv2

    pair = motorcycle_skimage()
    left, right = (cv2.resize(v, (640, 400), interpolation=cv2.INTER_AREA) for v in (pair.left, pair.right))
    calib = pair.calib.resampled(640 / pair.left.shape[1], 400 / pair.left.shape[0])
    return left, right, calib


def _png_pair(name, left, right, gt, scale, mask=None) -> GTPair:
    return GTPair(
        name,
        read_grey(left),
        read_grey(right),
        read_disparity(gt, png_scale=scale),
        mask=_read_mask(mask) if mask else None,
    )


def gt_pairs(data_root: str | Path, include_changed: bool = True) -> list[GTPair]:
    """Every ground-truth pair in the shared data folder (missing sets are skipped)."""
    root = Path(data_root)
    if not root.is_dir():
        raise HawkStereoError(f"shared data folder not found: {root}; pass the path of ../shared/data")
    pairs = [motorcycle_skimage()]
    b2t = root / "middlebury_2b-t"
    if (b2t / "Adirondack_gt.png").is_file():
        pairs.append(
            _png_pair(
                "Adirondack",
                b2t / "Adirondack_left.png",
                b2t / "Adirondack_right.png",
                b2t / "Adirondack_gt.png",
                1,
                b2t / "Adirondack_mask.png",
            )
        )
        if include_changed and (b2t / "AdirondackE_right.png").is_file():
            pairs.append(
                _png_pair(
                    "AdirondackE",
                    b2t / "Adirondack_left.png",
                    b2t / "AdirondackE_right.png",
                    b2t / "Adirondack_gt.png",
                    1,
                    b2t / "Adirondack_mask.png",
                )
            )
    # middlebury_2b-t's Cones is the 2003 Cones pair again (identical scores): loaded once, below.
    m2003 = root / "middlebury2003_teddy_cones"
    for scene in ("teddy", "cones"):
        if (m2003 / f"{scene}_disp_02.png").is_file():
            pairs.append(
                _png_pair(
                    f"{scene.capitalize()}-2003",
                    m2003 / f"{scene}_image_02.png",
                    m2003 / f"{scene}_image_06.png",
                    m2003 / f"{scene}_disp_02.png",
                    4,
                )
            )
    eth3d = root / "eth3d_two_view"
    if eth3d.is_dir():
        for folder in dataset_dirs(eth3d):
            pair = load_dataset_dir(folder)
            pair.name = f"ETH3D-{folder.name}"
            pairs.append(pair)
    return pairs


def synthetic_orchard_pairs(root: str | Path, resolution: str = "400p") -> list[GTPair]:
    """Every pair of the `hawkstereo synth orchard` datasets under ``root`` (any depth), at ``resolution``.

    Named ``<layout and pose>/<lighting>`` (``orchard_orderly_s0_000/dusk``), so the lightings of one pose,
    which share their geometry, can be held out together. A folder without such pairs gives an empty list.
    """
    pairs = []
    for gt in sorted(Path(root).glob(f"**/{resolution}/*/disp0GT.pfm")):
        pair = load_dataset_dir(gt.parent)
        scene, lighting, index = gt.parent.name.rsplit("_", 2)
        pair.name = f"{scene}_{index}/{lighting}"
        pairs.append(pair)
    return pairs
