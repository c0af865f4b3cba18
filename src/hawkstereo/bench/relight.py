"""Benchmark relighting: seeded, documented lighting changes applied to one view of a stereo pair.

The lighting benchmark (``hawkstereo bench lighting``) takes every ground-truth pair in its own
lighting and again with one of these changes applied to the **right view only** (the left view
and the ground truth stay as they are, the same protocol as Middlebury's ``E``/``L`` variants,
where the right view was re-shot under another exposure or lighting). Every change works on the
8-bit display values (what an auto-exposed camera hands over), in float, and is clipped and
rounded back to uint8, so clipping and quantisation losses are real, as on a sensor.

What each change does to the view ``v`` in [0, 1]:

- ``none``: nothing;
- ``exposure0.4``: ``clip(0.4 v)``, under-exposure, two thirds of the grey levels lost to quantisation;
- ``exposure2.5``: ``clip(2.5 v)``, over-exposure, everything above 0.4 saturates;
- ``gamma0.5`` / ``gamma2.0``: ``v ** g``, a different tone curve (brightening / darkening the mid-tones);
- ``vignette``: ``v * (1 - a rho^2)``, ``rho`` = distance from a seeded centre near the image centre,
  normalised to 1 at the farthest corner, ``a`` seeded in [0.5, 0.7];
- ``gradient``: ``v * ramp``, a linear ramp from 0.35 to 1.25 along a seeded direction (sun from one side);
- ``shadows``: 3 seeded convex polygons (each 10-25 % of the image side), inside them ``v * f`` with
  ``f`` seeded in [0.3, 0.5], edges softened by a 2-px Gaussian (penumbra).

Seeding: each change draws from ``numpy.random.default_rng(seed_for(seed, change, pair))``,
``seed_for`` being a CRC32 of the three, so one pair always gets the same field and different
pairs get different ones. The cast shadows are on one view only, so they are not consistent
with the scene's geometry: they are a hard test of local illumination changes, not a physical
shadow model.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable

import cv2
import numpy as np

from hawkstereo.errors import HawkStereoError
from hawkstereo.imageio import to_uint8

DEFAULT_SEED = 2023


def seed_for(seed: int, change: str, pair: str = "") -> int:
    return zlib.crc32(f"{seed}|{change}|{pair}".encode()) & 0x7FFFFFFF


def _to_float(view: np.ndarray) -> np.ndarray:
    if view.dtype != np.uint8 or view.ndim != 2:
        raise HawkStereoError(f"lighting changes take grey uint8 HxW images, got {view.dtype} {view.shape}")
    return view.astype(np.float32) / 255.0


def exposure(view: np.ndarray, k: float, rng=None) -> np.ndarray:
    """Global exposure times ``k`` with clipping at white."""
    return to_uint8(_to_float(view) * float(k))


def gamma(view: np.ndarray, g: float, rng=None) -> np.ndarray:
    return to_uint8(_to_float(view) ** float(g))


def vignette(view: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    v = _to_float(view)
    h, w = v.shape
    cx = w * (0.5 + rng.uniform(-0.1, 0.1))
    cy = h * (0.5 + rng.uniform(-0.1, 0.1))
    a = rng.uniform(0.5, 0.7)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    rho2 = (xx - cx) ** 2 + (yy - cy) ** 2
    corners = [(0, 0), (w - 1, 0), (0, h - 1), (w - 1, h - 1)]
    rmax2 = max((x - cx) ** 2 + (y - cy) ** 2 for x, y in corners)
    return to_uint8(v * (1.0 - a * rho2 / rmax2))


def gradient(view: np.ndarray, rng: np.random.Generator, low: float = 0.35, high: float = 1.25) -> np.ndarray:
    v = _to_float(view)
    h, w = v.shape
    angle = rng.uniform(0, 2 * np.pi)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    t = (xx - w / 2) * np.cos(angle) + (yy - h / 2) * np.sin(angle)
    t = (t - t.min()) / max(float(t.max() - t.min()), 1e-6)
    return to_uint8(v * (low + (high - low) * t))


def shadows(view: np.ndarray, rng: np.random.Generator, count: int = 3) -> np.ndarray:
    v = _to_float(view)
    h, w = v.shape
    field = np.ones((h, w), np.float32)
    side = min(h, w)
    for _ in range(count):
        cx, cy = rng.uniform(0.1 * w, 0.9 * w), rng.uniform(0.1 * h, 0.9 * h)
        radius = rng.uniform(0.10, 0.25) * side
        n = int(rng.integers(4, 8))
        angles = np.sort(rng.uniform(0, 2 * np.pi, n))
        radii = radius * rng.uniform(0.6, 1.4, n)
        pts = np.stack([cx + radii * np.cos(angles), cy + radii * np.sin(angles)], axis=1)
        hull = cv2.convexHull(pts.astype(np.float32)).astype(np.int32)
        mask = np.zeros((h, w), np.uint8)
        cv2.fillConvexPoly(mask, hull, 1)
        factor = rng.uniform(0.3, 0.5)
        field[mask > 0] = np.minimum(field[mask > 0], factor)
    field = cv2.GaussianBlur(field, (0, 0), 2.0)
    return to_uint8(v * field)


CHANGES: dict[str, Callable[[np.ndarray, np.random.Generator], np.ndarray]] = {
    "none": lambda view, rng: view.copy(),
    "exposure0.4": lambda view, rng: exposure(view, 0.4),
    "exposure2.5": lambda view, rng: exposure(view, 2.5),
    "gamma0.5": lambda view, rng: gamma(view, 0.5),
    "gamma2.0": lambda view, rng: gamma(view, 2.0),
    "vignette": vignette,
    "gradient": gradient,
    "shadows": shadows,
}


def apply_change(view: np.ndarray, change: str, *, pair: str = "", seed: int = DEFAULT_SEED) -> np.ndarray:
    """Return a new uint8 image: ``view`` under lighting change ``change`` (input not mutated)."""
    if change not in CHANGES:
        raise HawkStereoError(f"unknown lighting change '{change}'; known: {', '.join(CHANGES)}")
    rng = np.random.default_rng(seed_for(seed, change, pair))
    return CHANGES[change](view, rng)
