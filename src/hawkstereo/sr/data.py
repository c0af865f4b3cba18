"""Training images and x2 low/high-resolution crop batches (numpy + OpenCV; torch only for 'aa').

Images reserved for evaluation are refused wherever they are found: MiddEval3 Motorcycle,
MotorcycleE, Playtable, PlaytableP (any folder of these names), Set5 (``sr_eval_set5``), the
half-resolution MiddEval3 set (``middeval3_H``) and scikit-image's bundled Middlebury Motorcycle
(``motorcycle_*``).

Degradations (``--degrade``): ``aa`` antialiased bicubic (torch ``interpolate(antialias=True)``,
like MATLAB ``imresize``; MiddEval3 Q matches its H images at 45.9 dB under this model),
``cubic`` OpenCV ``INTER_CUBIC`` (no antialiasing; how the Set5 benchmark LR is made),
``area`` OpenCV ``INTER_AREA``, or ``mix`` (aa 45 %, cubic 45 %, area 10 %).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from hawkstereo.errors import HawkStereoError
from hawkstereo.imageio import read_grey

RESERVED_DIRS = {"motorcycle", "motorcyclee", "playtable", "playtablep", "sr_eval_set5", "middeval3_h"}
RESERVED_FILE_PREFIXES = ("motorcycle",)
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm"}
# scikit-image bundled natural / texture images usable for training (no Middlebury Motorcycle)
SKIMAGE_FILES = (
    "astronaut.png",
    "brick.png",
    "camera.png",
    "chelsea.png",
    "coffee.png",
    "coins.png",
    "grass.png",
    "gravel.png",
    "horse.png",
    "moon.png",
    "page.png",
    "rocket.jpg",
    "text.png",
    "clock_motion.png",
    "hubble_deep_field.jpg",
    "retina.jpg",
    "color.png",
)
MIN_SIDE = 128


def is_reserved(path: Path) -> bool:
    parts = {p.lower() for p in Path(path).parts[:-1]}
    if parts & RESERVED_DIRS:
        return True
    return Path(path).name.lower().startswith(RESERVED_FILE_PREFIXES)


def find_images(root: Path) -> list[Path]:
    root = Path(root)
    if not root.exists():
        raise HawkStereoError(f"training image folder not found: {root}")
    if root.is_file():
        files = [root]
    else:
        files = sorted(p for p in root.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
    return [p for p in files if not is_reserved(p)]


def skimage_images() -> list[Path]:
    import skimage.data

    base = Path(skimage.data.data_dir)
    return [base / n for n in SKIMAGE_FILES if (base / n).is_file()]


@dataclass
class ImageSet:
    """Grey uint8 images grouped by source folder; sampling is uniform over groups, then images."""

    groups: dict[str, list[np.ndarray]] = field(default_factory=dict)
    paths: dict[str, list[str]] = field(default_factory=dict)

    def add(self, group: str, path: Path) -> None:
        img = read_grey(path)
        if min(img.shape) < MIN_SIDE:
            return
        self.groups.setdefault(group, []).append(img)
        self.paths.setdefault(group, []).append(str(path))

    @property
    def count(self) -> int:
        return sum(len(v) for v in self.groups.values())

    def summary(self) -> dict:
        return {g: len(v) for g, v in self.groups.items()}


def load_images(dirs: list[str | Path], use_skimage: bool = False) -> ImageSet:
    images = ImageSet()
    for d in dirs:
        for p in find_images(Path(d)):
            images.add(Path(d).name or str(d), p)
    if use_skimage:
        for p in skimage_images():
            images.add("skimage", p)
    if images.count == 0:
        raise HawkStereoError(f"no usable training images (>= {MIN_SIDE} px, not reserved) in {list(map(str, dirs))}")
    return images


def downsample(hr: np.ndarray, mode: str) -> np.ndarray:
    """x2 downsampling of a float32 image in [0,1] (H, W even)."""
    h, w = hr.shape
    size = (w // 2, h // 2)
    if mode == "cubic":
        return cv2.resize(hr, size, interpolation=cv2.INTER_CUBIC)
    if mode == "area":
        return cv2.resize(hr, size, interpolation=cv2.INTER_AREA)
    if mode == "aa":
        import torch
        import torch.nn.functional as F

        t = torch.from_numpy(np.ascontiguousarray(hr))[None, None]
        return F.interpolate(t, size=(h // 2, w // 2), mode="bicubic", antialias=True, align_corners=False)[
            0, 0
        ].numpy()
    raise HawkStereoError(f"unknown degradation {mode!r}: use aa, cubic, area or mix")


MIX = (("aa", 0.45), ("cubic", 0.45), ("area", 0.10))


class CropSampler:
    """Deterministic batches: batch ``step`` depends only on (seed, step), so resume is exact."""

    def __init__(
        self,
        images: ImageSet,
        crop: int = 96,
        degrade: str = "mix",
        seed: int = 0,
        pairs: list[tuple[np.ndarray, np.ndarray]] | None = None,
        pair_fraction: float = 0.0,
    ):
        if crop % 2:
            raise HawkStereoError(f"crop size must be even, got {crop}")
        self.groups = [v for _, v in sorted(images.groups.items())]
        self.crop = crop
        self.degrade = degrade
        self.seed = seed
        self.pairs = pairs or []
        self.pair_fraction = pair_fraction if self.pairs else 0.0
        self.margin = 8

    def _mode(self, rng: np.random.Generator) -> str:
        if self.degrade != "mix":
            return self.degrade
        r = rng.random()
        acc = 0.0
        for name, p in MIX:
            acc += p
            if r < acc:
                return name
        return MIX[-1][0]

    @staticmethod
    def _augment(rng, *arrays):
        k = int(rng.integers(4))
        flip = bool(rng.integers(2))
        out = []
        for a in arrays:
            a = np.rot90(a, k)
            if flip:
                a = a[:, ::-1]
            out.append(np.ascontiguousarray(a))
        return out

    def sample(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        c, m = self.crop, self.margin
        if self.pair_fraction and rng.random() < self.pair_fraction:
            lr_img, hr_img = self.pairs[int(rng.integers(len(self.pairs)))]
            lc = c // 2
            y = int(rng.integers(0, lr_img.shape[0] - lc + 1))
            x = int(rng.integers(0, lr_img.shape[1] - lc + 1))
            lr = lr_img[y : y + lc, x : x + lc].astype(np.float32) / 255.0
            hr = hr_img[2 * y : 2 * y + c, 2 * x : 2 * x + c].astype(np.float32) / 255.0
            lr, hr = self._augment(rng, lr, hr)
            return lr, hr
        group = self.groups[int(rng.integers(len(self.groups)))]
        img = group[int(rng.integers(len(group)))]
        big = c + 2 * m
        y = int(rng.integers(0, img.shape[0] - big + 1))
        x = int(rng.integers(0, img.shape[1] - big + 1))
        hr_big = img[y : y + big, x : x + big].astype(np.float32) / 255.0
        (hr_big,) = self._augment(rng, hr_big)
        lr_big = downsample(hr_big, self._mode(rng))
        lr = np.clip(lr_big[m // 2 : m // 2 + c // 2, m // 2 : m // 2 + c // 2], 0.0, 1.0)
        hr = hr_big[m : m + c, m : m + c]
        return np.ascontiguousarray(lr), np.ascontiguousarray(hr)

    def batch(self, step: int, size: int) -> tuple[np.ndarray, np.ndarray]:
        rng = np.random.default_rng([self.seed, step])
        lrs, hrs = zip(*(self.sample(rng) for _ in range(size)))
        return np.stack(lrs)[:, None], np.stack(hrs)[:, None]


def load_pairs(specs: list[str]) -> list[tuple[np.ndarray, np.ndarray]]:
    """``LR_PATH:HR_PATH`` specs of real x2 pairs; HR is cropped to 2x the LR size."""
    pairs = []
    for spec in specs:
        if ":" not in spec:
            raise HawkStereoError(f"real pair {spec!r} must be LR_PATH:HR_PATH")
        lr_p, hr_p = spec.split(":", 1)
        if is_reserved(Path(lr_p)) or is_reserved(Path(hr_p)):
            raise HawkStereoError(f"real pair {spec!r} is reserved for evaluation")
        lr, hr = read_grey(lr_p), read_grey(hr_p)
        h, w = lr.shape
        if hr.shape[0] < 2 * h - 2 or hr.shape[1] < 2 * w - 2:
            raise HawkStereoError(f"real pair {spec!r}: HR {hr.shape} is not about 2x LR {lr.shape}")
        h, w = min(h, hr.shape[0] // 2), min(w, hr.shape[1] // 2)
        pairs.append((lr[:h, :w], hr[: 2 * h, : 2 * w]))
    return pairs
