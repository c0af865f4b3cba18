"""Per-pixel depth uncertainty in metres and a confidence in [0, 1].

Depth precision follows from disparity precision (method.md section 2): with ``D = d + doffs``,
``Z = f B / D`` and a disparity standard deviation ``sigma_d`` gives ``sigma_Z = Z^2 sigma_d / (f B)``.

``sigma_d`` per pixel comes from two things that can be measured on every frame:

- **where the pixel's value came from** (its *source*): the native match of a classic matcher
  (``sgbm-3way``), the deep fovea's x2 match (``sgbm-3way@x2``, ``bm@x2``), or a learned matcher (``hitnet``);
- **the local roughness** of the disparity map: the standard deviation of the valid disparities in
  the 5x5 window around the pixel (native px). Matches on smooth surfaces are precise; at
  depth edges, in occlusions and on wrong matches the map is rough.

For each source the roughness axis is cut into fixed bins, and for each bin the table holds
``sigma_d`` = half the 95th percentile of the depth-equivalent disparity error
``e = |D - D_gt| D / D_gt`` (so ``|Z - Z_gt| <= 2 sigma_Z`` exactly when ``e <= 2 sigma_d``), and the
confidence = the fraction of pixels whose disparity is within 1 native px of the truth. The table is
measured on the ground-truth pairs of ``../shared/data`` by ``hawkstereo bench presets``
(each pair weighted equally, leave-one-out coverage reported in docs/presets.md) and shipped as
``uncertainty_table.json`` beside this module, so no data is needed at run time.
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from hawkstereo.calib import StereoCalibration

TABLE_FILE = Path(__file__).with_name("uncertainty_table.json")
ROUGHNESS_WINDOW = 5  # native px
# Bin edges of the roughness (native px); fixed in advance, not fitted.
ROUGHNESS_EDGES = (0.0, 0.05, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0, 1.5, 2.5, 4.0, np.inf)
COVERAGE_QUANTILE = 0.95  # 2 sigma covers this fraction of the calibration pixels
GOOD_PX = 1.0  # confidence = P(|disparity error| <= this) in the pixel's bin


def roughness(disparity: np.ndarray, window: int = ROUGHNESS_WINDOW) -> np.ndarray:
    """Std of the valid disparities in a ``window`` x ``window`` neighbourhood (NaN where the pixel is invalid)."""
    d = np.asarray(disparity, np.float32)
    valid = np.isfinite(d)
    v = valid.astype(np.float32)
    x = np.where(valid, d, 0.0).astype(np.float32)
    k = (window, window)
    n = cv2.boxFilter(v, -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)
    s = cv2.boxFilter(x, -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)
    s2 = cv2.boxFilter(x * x, -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = s / n
        var = np.maximum(s2 / n - mean * mean, 0.0)
    out = np.sqrt(var).astype(np.float32)
    out[~valid] = np.nan
    return out


def bin_index(rough: np.ndarray) -> np.ndarray:
    """The roughness bin of each pixel: how many inner edges are at most its value (NaN: bin 0). One
    comparison per edge, a third of a searchsorted over the image (the same answer: float32 comparisons)."""
    rough = np.asarray(rough, np.float32)
    bins = np.zeros(rough.shape, np.int16)
    with np.errstate(invalid="ignore"):
        for edge in np.asarray(ROUGHNESS_EDGES[1:-1], np.float32):
            bins += rough >= edge
    return bins


def depth_error_px(disparity: np.ndarray, gt: np.ndarray, doffs: float = 0.0) -> np.ndarray:
    """``|D - D_gt| D / D_gt``: the disparity error that, to first order at the predicted depth, gives
    the true depth error ``|Z - Z_gt| = Z^2 e / (f B)`` exactly."""
    D, G = disparity + doffs, gt + doffs
    with np.errstate(invalid="ignore", divide="ignore"):
        e = np.abs(D - G) * D / G
    e[~(np.isfinite(e) & (G > 0) & (D > 0))] = np.nan
    return e


def weighted_quantile(values: np.ndarray, weights: np.ndarray, q: float) -> float:
    order = np.argsort(values)
    v, w = values[order], weights[order]
    c = np.cumsum(w)
    return float(v[min(np.searchsorted(c, q * c[-1]), len(v) - 1)])


def fit_table(samples: list[dict]) -> dict:
    """``samples``: one dict per pair {source: (bins int array, e array, abs error array)} -> table.

    Every pair gets the same total weight in each source (a big image does not outvote a small
    one). ``sigma_d`` is made non-decreasing in roughness; a bin with under 50 pixels takes its
    lower neighbour's values."""
    n_bins = len(ROUGHNESS_EDGES) - 1
    table = {}
    for source in sorted({s for pair in samples for s in pair}):
        parts = [pair[source] for pair in samples if source in pair and len(pair[source][1])]
        if not parts:
            continue
        bins = np.concatenate([p[0] for p in parts])
        e = np.concatenate([p[1] for p in parts])
        err = np.concatenate([p[2] for p in parts])
        w = np.concatenate([np.full(len(p[1]), 1.0 / len(p[1])) for p in parts])
        sigma, good, count = [], [], []
        for b in range(n_bins):
            m = bins == b
            if m.sum() >= 50:
                sigma.append(0.5 * weighted_quantile(e[m], w[m], COVERAGE_QUANTILE))
                good.append(float(np.sum(w[m] * (err[m] <= GOOD_PX)) / np.sum(w[m])))
            else:
                sigma.append(sigma[-1] if sigma else float("nan"))
                good.append(good[-1] if good else float("nan"))
            count.append(int(m.sum()))
        first = next((s for s in sigma if np.isfinite(s)), 1.0)
        sigma = [first if not np.isfinite(s) else s for s in sigma]
        firstg = next((g for g in good if np.isfinite(g)), 0.5)
        good = [firstg if not np.isfinite(g) else g for g in good]
        sigma = list(np.maximum.accumulate(np.maximum(sigma, 0.01)))
        table[source] = {
            "sigma_d_px": [round(float(s), 4) for s in sigma],
            "p_within_1px": [round(float(g), 4) for g in good],
            "pixels": count,
        }
    return {
        "roughness_edges_px": [float(x) for x in ROUGHNESS_EDGES[:-1]] + ["inf"],
        "window_px": ROUGHNESS_WINDOW,
        "coverage_quantile": COVERAGE_QUANTILE,
        "sources": table,
    }


@lru_cache(maxsize=1)
def shipped_table() -> dict:
    if not TABLE_FILE.is_file():
        return {"sources": {}}
    return json.loads(TABLE_FILE.read_text())


def _entry(table: dict, source: str) -> tuple[dict, str]:
    """The table row of ``source``; an uncalibrated source takes the most cautious calibrated row."""
    sources = table.get("sources", {})
    if source in sources:
        return sources[source], source
    if "@x2" in source and source.split("@")[0] in sources:  # no x2 calibration: the native one is cautious
        return sources[source.split("@")[0]], source.split("@")[0]
    if not sources:
        n = len(ROUGHNESS_EDGES) - 1
        return {"sigma_d_px": [1.0] * n, "p_within_1px": [0.5] * n}, "uncalibrated (1 px)"
    worst = max(sources, key=lambda s: np.median(sources[s]["sigma_d_px"]))
    return sources[worst], worst


def estimate(
    disparity: np.ndarray,
    source_map: np.ndarray,
    source_names: list[str],
    calib: StereoCalibration,
    table: dict | None = None,
    depth: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """(sigma_d px, depth sigma m, confidence, which table row each source used); native grid, NaN/0 invalid.
    ``depth``: the disparity's depth when the caller has it (`calib.depth_from_disparity`), else computed."""
    table = shipped_table() if table is None else table
    d = np.asarray(disparity, np.float32)
    valid = np.isfinite(d)
    bins = bin_index(roughness(d))
    sigma_d = np.full(d.shape, np.nan, np.float32)
    conf = np.zeros(d.shape, np.float32)
    used = {}
    for k, name in enumerate(source_names):
        m = valid & (source_map == k)
        if not m.any():
            continue
        entry, used[name] = _entry(table, name)
        sigma_d[m] = np.asarray(entry["sigma_d_px"], np.float32)[bins[m]]
        conf[m] = np.asarray(entry["p_within_1px"], np.float32)[bins[m]]
    depth = calib.depth_from_disparity(d) if depth is None else depth
    with np.errstate(invalid="ignore"):
        sigma_z = (depth * depth * sigma_d / (calib.fx * calib.baseline_m)).astype(np.float32)
    sigma_z[~np.isfinite(depth)] = np.nan
    conf[~np.isfinite(depth)] = 0.0
    return sigma_d, sigma_z, np.clip(conf, 0.0, 1.0), used


def parse_max_sigma(text) -> tuple[float, bool]:
    """``--max-sigma``: '0.5' (metres) or '5%' (relative to depth) -> (value, relative)."""
    from hawkstereo.errors import HawkStereoError

    s = str(text).strip()
    relative = s.endswith("%")
    try:
        value = float(s[:-1] if relative else s)
    except ValueError:
        value = float("nan")
    if not (np.isfinite(value) and value > 0):
        raise HawkStereoError(
            f"--max-sigma must be a positive number of metres (0.5) or a percentage of the depth (5%), got '{text}'"
        )
    return (value / 100.0 if relative else value), relative


def sigma_gate(depth_m: np.ndarray, sigma_m: np.ndarray, max_sigma: float, relative: bool) -> np.ndarray:
    """Pixels whose depth sigma is within the limit (metres, or a fraction of the depth)."""
    with np.errstate(invalid="ignore"):
        limit = max_sigma * depth_m if relative else max_sigma
        return np.isfinite(sigma_m) & (sigma_m <= limit)
