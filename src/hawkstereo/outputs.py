"""Files a user looks at or feeds to other tools: PFM, PNG previews, 16-bit depth, PLY."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from hawkstereo.geometry import point_cloud, write_ply
from hawkstereo.imageio import write_image, write_npy, write_pfm


def colourise(values: np.ndarray, vmax: float | None = None, colormap: int = cv2.COLORMAP_TURBO) -> np.ndarray:
    """RGB preview of a float map; NaN is black. ``vmax`` defaults to the 99th percentile."""
    finite = np.isfinite(values)
    if vmax is None:
        vmax = float(np.percentile(values[finite], 99)) if finite.any() else 1.0
    scaled = np.clip(np.nan_to_num(values, nan=0.0) / max(vmax, 1e-6), 0, 1)
    bgr = cv2.applyColorMap((scaled * 255).astype(np.uint8), colormap)
    bgr[~finite] = 0
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def error_map(pred: np.ndarray, gt: np.ndarray, max_error_px: float = 4.0) -> np.ndarray:
    """RGB map of |pred - gt|: blue (0) to red (>= max_error_px); no GT black; invalid white."""
    err = np.abs(pred - gt)
    rgb = colourise(np.where(np.isfinite(gt), np.nan_to_num(err, nan=max_error_px), np.nan), max_error_px,
                    cv2.COLORMAP_JET)
    rgb[np.isfinite(gt) & ~np.isfinite(pred)] = 255
    return rgb


def depth_mm_uint16(depth_m: np.ndarray) -> np.ndarray:
    """Depth as 16-bit millimetres, 0 = invalid or beyond 65.535 m."""
    mm = np.nan_to_num(depth_m * 1000.0, nan=0.0)
    mm[(mm < 0) | (mm > 65535)] = 0
    return np.round(mm).astype(np.uint16)


def write_depth_outputs(out_dir: str | Path, result, image: np.ndarray, max_depth_m: float | None = None) -> dict:
    """disparity.pfm + disparity.png, depth_mm.png + depth.npy, cloud.ply; returns what was written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    disp = result.disparity.values
    write_pfm(out / "disparity.pfm", np.where(np.isfinite(disp), disp, np.inf).astype(np.float32))
    write_image(out / "disparity.png", colourise(disp))
    write_image(out / "depth_mm.png", depth_mm_uint16(result.depth_m))
    write_npy(out / "depth.npy", result.depth_m)
    cloud = point_cloud(result.disparity, result.calib, image, max_depth_m)
    write_ply(out / "cloud.ply", cloud)
    return {"points": len(cloud), "density": result.disparity.density,
            "files": ["disparity.pfm", "disparity.png", "depth_mm.png", "depth.npy", "cloud.ply"]}
