"""Procedural textures (numpy only), written as PNG bitmaps for Mitsuba's ``bitmap`` texture.

Every texture is tileable (noise is shaped in the Fourier domain, so it wraps around) and
seeded. Sizes and feature scales are chosen so that, at the distances of the ranging
experiment (6-21 m) and the OAK-D's 441 px focal length at 640x400, the texture gives stereo
matching real but not trivial work: a few pixels of structure at 6 m that blurs into low
contrast at 21 m, as bark, foliage and grass do.

Colours are sRGB uint8 (Mitsuba linearises 8-bit PNGs on load).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np

from hawkstereo.imageio import to_uint8, write_image


def fractal_noise(
    rng: np.random.Generator,
    shape: tuple[int, int],
    beta: float = 2.0,
    stretch: tuple[float, float] = (1.0, 1.0),
    low_cut: float = 1.0,
) -> np.ndarray:
    """Tileable 1/f^beta noise, zero mean, unit standard deviation.

    ``stretch`` = (sy, sx) makes features longer along an axis (bark furrows: sy > 1).
    Frequencies below ``low_cut`` cycles per tile are removed.
    """
    h, w = shape
    fy = np.fft.fftfreq(h)[:, None] * h * stretch[0]
    fx = np.fft.rfftfreq(w)[None, :] * w * stretch[1]
    f = np.sqrt(fx * fx + fy * fy)
    amp = np.where(f >= low_cut, 1.0 / np.maximum(f, 1e-6) ** (beta / 2.0), 0.0)
    spectrum = (rng.standard_normal(amp.shape) + 1j * rng.standard_normal(amp.shape)) * amp
    noise = np.fft.irfft2(spectrum, s=(h, w))
    noise -= noise.mean()
    std = noise.std()
    return (noise / std if std > 0 else noise).astype(np.float32)


def _colourise(value: np.ndarray, dark: tuple, light: tuple) -> np.ndarray:
    v = np.clip(value, 0.0, 1.0)[..., None]
    return np.asarray(dark, np.float32) * (1 - v) + np.asarray(light, np.float32) * v


def bark(rng: np.random.Generator, size: tuple[int, int] = (512, 256)) -> np.ndarray:
    """Bark: vertical furrows (noise stretched along the trunk) with darker cracks and lichen.

    The tile is wrapped once around a trunk (u = angle) and repeats every ~0.8 m along it.
    """
    h, w = size
    furrows = fractal_noise(rng, (h, w), beta=2.2, stretch=(6.0, 1.0))
    fine = fractal_noise(rng, (h, w), beta=1.4)
    cracks = np.abs(fractal_noise(rng, (h, w), beta=2.6, stretch=(4.0, 1.0)))
    value = 0.5 + 0.16 * furrows + 0.08 * fine
    value -= 0.35 * np.exp(-((cracks / 0.15) ** 2))
    rgb = _colourise(value, (0.14, 0.11, 0.08), (0.62, 0.54, 0.44))
    lichen = fractal_noise(rng, (h, w), beta=3.0) > 1.3
    rgb[lichen] = rgb[lichen] * 0.5 + np.array([0.35, 0.38, 0.28], np.float32) * 0.5
    return to_uint8(rgb)


def leaves(rng: np.random.Generator, size: int = 512, n_leaves: int = 2600) -> np.ndarray:
    """Foliage: many overlapping elliptic leaves of varied green over dark gaps between them."""
    img = np.zeros((size, size, 3), np.float32)
    base = fractal_noise(rng, (size, size), beta=2.5)
    img[:] = np.array([0.03, 0.06, 0.02], np.float32)
    img *= (1.0 + 0.4 * np.clip(base, -2, 2))[..., None]
    canvas = (img * 255).astype(np.uint8)
    for _ in range(n_leaves):
        cx, cy = rng.integers(0, size, 2)
        length = int(rng.uniform(6, 16))
        width = max(2, int(length * rng.uniform(0.3, 0.5)))
        angle = float(rng.uniform(0, 180))
        shade = rng.uniform(0.45, 1.0)
        green = np.array([0.26 + 0.14 * rng.random(), 0.48 + 0.20 * rng.random(), 0.12 + 0.08 * rng.random()])
        colour = tuple(int(c) for c in np.clip(green * shade * 255, 0, 255)[::-1])  # BGR for cv2 drawing
        for dx in (-size, 0, size):  # draw wrapped copies so the tile stays seamless
            for dy in (-size, 0, size):
                if -length <= cx + dx < size + length and -length <= cy + dy < size + length:
                    cv2.ellipse(
                        canvas,
                        (int(cx + dx), int(cy + dy)),
                        (length, width),
                        angle,
                        0,
                        360,
                        colour,
                        -1,
                        lineType=cv2.LINE_AA,
                    )
    rgb = canvas[..., ::-1].astype(np.float32) / 255.0
    speckle = fractal_noise(rng, (size, size), beta=0.8)
    rgb *= np.clip(1.0 + 0.12 * speckle, 0.5, 1.5)[..., None]
    return to_uint8(rgb)


def ground(rng: np.random.Generator, size: int = 1024) -> np.ndarray:
    """Grass and soil: tufts of grass blades over brown soil, mixed by a low-frequency mask.

    One tile covers 4 m x 4 m of ground (4 mm per texel).
    """
    soil = 0.45 + 0.12 * fractal_noise(rng, (size, size), beta=2.0) + 0.08 * fractal_noise(rng, (size, size), beta=1.0)
    soil_rgb = _colourise(soil, (0.18, 0.13, 0.09), (0.55, 0.45, 0.33))
    pebbles = fractal_noise(rng, (size, size), beta=1.2) > 2.2
    soil_rgb[pebbles] = np.array([0.55, 0.52, 0.47], np.float32)
    grass = np.zeros((size, size), np.float32)
    canvas = np.zeros((size, size), np.uint8)
    for _ in range(9000):
        x, y = rng.integers(0, size, 2)
        length = rng.uniform(6, 20)
        angle = rng.uniform(0, np.pi)
        x2, y2 = int(x + length * np.cos(angle)), int(y + length * np.sin(angle))
        cv2.line(canvas, (int(x), int(y)), (x2, y2), int(rng.integers(90, 255)), 1, lineType=cv2.LINE_AA)
    grass = canvas.astype(np.float32) / 255.0
    grass_rgb = _colourise(0.3 + 0.7 * grass, (0.08, 0.16, 0.05), (0.45, 0.62, 0.22))
    mask = fractal_noise(rng, (size, size), beta=3.0, low_cut=2.0)
    cover = np.clip((mask + 0.3) * 1.5, 0.0, 1.0) * np.clip(grass * 2.0 + 0.3, 0.0, 1.0)
    rgb = soil_rgb * (1 - cover[..., None]) + grass_rgb * cover[..., None]
    return to_uint8(rgb)


def board(rng: np.random.Generator, size: int = 512) -> np.ndarray:
    """The ranging target: a weathered board with painted blotches, band-limited.

    Blotches are 3-12 cm on a 1.2 m board, i.e. 1-4 px at 21 m and 640x400: the texture a
    real surveying target or a rough board gives, not a high-contrast calibration chart. The
    tile is low-passed (Gaussian, sigma = 1 cm) so that a 1280x800 pixel at 21 m (2.4 cm) holds
    little sub-pixel detail: with few samples per pixel, unfiltered fine detail would alias
    into render noise that differs between the two views (Mitsuba's bitmap has no mip-maps).
    """
    grain = fractal_noise(rng, (size, size), beta=2.0, stretch=(1.0, 8.0))
    blobs = fractal_noise(rng, (size, size), beta=2.6, low_cut=3.0)
    value = 0.55 + 0.06 * grain + 0.18 * np.tanh(blobs * 1.5)
    rgb = _colourise(value, (0.15, 0.12, 0.09), (0.85, 0.78, 0.66))
    paint = fractal_noise(rng, (size, size), beta=2.8, low_cut=3.0) > 0.9
    rgb[paint] *= 0.35
    sigma = 0.01 / 1.2 * size  # 1 cm in texels
    pad = int(4 * sigma) + 1  # wrap-pad so the tile stays seamless
    padded = np.pad(rgb, ((pad, pad), (pad, pad), (0, 0)), mode="wrap")
    rgb = cv2.GaussianBlur(padded, (0, 0), sigmaX=sigma)[pad:-pad, pad:-pad]
    return to_uint8(rgb)


def sky(elevation_profile: tuple, size: tuple[int, int] = (64, 128)) -> np.ndarray:
    """Lat-long environment map, float32 RGB (linear), rows from zenith (top) to nadir.

    ``elevation_profile`` = (zenith_rgb, horizon_rgb, ground_rgb); the sky blends from
    horizon to zenith with sin(elevation)^0.5 and the lower half is the ground colour
    (hidden by the ground plane anyway). No sun disk: the sun is a separate emitter.
    """
    zenith, horizon, under = (np.asarray(c, np.float32) for c in elevation_profile)
    h, w = size
    theta = (np.arange(h) + 0.5) / h * np.pi  # 0 = zenith
    elev = np.pi / 2 - theta
    t = np.clip(np.sin(np.clip(elev, 0, None)), 0, 1) ** 0.5
    rows = horizon[None] * (1 - t[:, None]) + zenith[None] * t[:, None]
    rows[elev < 0] = under
    return np.repeat(rows[:, None, :], w, axis=1).astype(np.float32)


# ---------------------------------------------------------------- cache on disk


TEXTURE_KINDS = {"bark": bark, "leaves": leaves, "ground": ground, "board": board}


def texture_file(kind: str, seed: int, cache_dir: Path) -> Path:
    """Path of a texture PNG, generated once per (kind, seed, code version) and cached."""
    key = hashlib.sha1(f"{kind}:{seed}:v3".encode()).hexdigest()[:10]
    path = Path(cache_dir) / "textures" / f"{kind}_{seed}_{key}.png"
    if not path.is_file():
        rng = np.random.default_rng([seed, sum(map(ord, kind))])
        write_image(path, TEXTURE_KINDS[kind](rng))
    return path
