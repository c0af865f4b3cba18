"""One frame's cloud for the map: the pipeline's depth, gated by precision and texture, in metres.

Depth precision falls with the square of range (method.md section 2): a disparity error sigma_d
gives ``sigma_Z = Z^2 sigma_d / (f B)``. Fusing points whose depth is known only to tens of
percent smears the map, so each frame keeps points whose relative precision
``sigma_Z / Z = Z sigma_d / (f B)`` is at most ``max_relative_sigma``: a maximum range of
``max_relative_sigma * f B / sigma_d``. ``sigma_d_px`` = 0.25 px at the native grid is
conservative for SGBM: the ranging benchmark's repeat STD at 21 m corresponds to 0.13 px
(noon) to 0.30 px (dusk). Matching on the x2 grid (`--upscale`, the deep fovea) halves it.

With ``use_pixel_sigma`` the pipeline's own per-pixel depth sigma (`PipelineResult.depth_sigma_m`,
calibrated on the GT pairs: docs/presets.md) is the confidence gate too (a pixel stays only if its
sigma is within ``max_relative_sigma`` of its depth) and the fusion weight (1 / sigma^2). It is off
by default: that sigma is a 95 %-coverage bound that includes gross matching errors on indoor
pairs; on a synthetic orchard frame its sigma_d is 1.2 px at 3 m and 2.7 px at 5 m, so the 5 % rule
kept 26 % of the valid pixels and none beyond 4 m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hawkstereo.calib import StereoCalibration
from hawkstereo.checks import local_std
from hawkstereo.geometry import backproject
from hawkstereo.uncertainty import sigma_gate


@dataclass(frozen=True)
class CloudGate:
    sigma_d_px: float = 0.25  # disparity precision at the native grid
    max_relative_sigma: float = 0.05  # keep points whose depth is known to this fraction
    min_depth_m: float = 0.2
    max_depth_m: float | None = None  # a user's cap on top of the precision limit
    min_texture: float = 2.0  # grey-level std over 7x7: below it a match is a guess (sky, glare, black)
    use_pixel_sigma: bool = False  # gate and weight by the pipeline's per-pixel sigma (see above)
    max_sigma: tuple[float, bool] | None = None  # --max-sigma (value, relative) on the pipeline's per-pixel sigma
    # a pixel whose own depth sigma (the pipeline's, where it gives one) is at least its depth: its disparity
    # is within one sigma of zero, so the depth could be anything from about half to infinity: no surface
    drop_unbounded: bool = True
    # free space from every valid textured depth (`FrameCloud.ray_depth_m`); off: from the points' rays only
    imprecise_rays: bool = True
    # no surface within this many px of a depth edge on its near side: a matching window that straddles the edge
    # gives the background pixels beside a foreground the foreground's disparity (foreground fattening: 2-3 px a
    # side on the rendered trunks for SGBM's 5 px window, docs/map.md), which widens thin things and drags their
    # fitted centres; an invalid pixel counts as far (beside a foreground it is mostly the occluded background)
    edge_px: int = 2


@dataclass(frozen=True)
class FrameCloud:
    xyz: np.ndarray  # Nx3 float32, camera frame (x right, y down, z forward), metres
    intensity: np.ndarray  # N uint8, the left view's grey value
    sigma_m: np.ndarray  # N float32, depth standard deviation
    max_range_m: float
    # H x W float32: the depth of every valid textured pixel, however imprecise (NaN elsewhere), and its sigma
    # by the same rule as ``sigma_m``: free space (`freespace.carve`) draws its rays from these. A depth too
    # imprecise to place a surface still says that its ray ran free for most of that far.
    ray_depth_m: np.ndarray | None = None
    ray_sigma_m: np.ndarray | None = None
    pixels: tuple[np.ndarray, np.ndarray] | None = None  # (rows, cols) of the points

    def __len__(self) -> int:
        return len(self.xyz)


def max_range_m(calib: StereoCalibration, gate: CloudGate, eta: float = 1.0) -> float:
    limit = gate.max_relative_sigma * calib.fx * calib.baseline_m / (gate.sigma_d_px / eta)
    return min(limit, gate.max_depth_m) if gate.max_depth_m else limit


def near_side_of_edge(depth_m: np.ndarray, calib: StereoCalibration, edge_px: int) -> np.ndarray:
    """Pixels within ``edge_px`` of a pixel at least 1 px of disparity (and 10 %) farther, or invalid."""
    if edge_px <= 0:
        return np.zeros(depth_m.shape, bool)
    import cv2

    with np.errstate(divide="ignore", invalid="ignore"):
        disparity = calib.fx * calib.baseline_m / depth_m
    disparity = np.where(np.isfinite(disparity), disparity, 0.0).astype(np.float32)
    farthest = cv2.erode(disparity, np.ones((2 * edge_px + 1,) * 2, np.uint8))  # the least disparity around
    return disparity - farthest > np.maximum(1.0, 0.1 * disparity)


def frame_cloud(
    depth_m: np.ndarray,
    calib: StereoCalibration,
    left: np.ndarray,
    gate: CloudGate = CloudGate(),
    eta: float = 1.0,
    sigma_m: np.ndarray | None = None,
) -> FrameCloud:
    """Back-project the gated pixels of a native-grid depth map; ``eta`` = the matching grid's scale;
    ``sigma_m``: the pipeline's per-pixel depth sigma, when it has one."""
    limit = max_range_m(calib, gate, eta)
    z = depth_m
    valid = np.isfinite(z) & (z >= gate.min_depth_m)
    if gate.min_texture > 0:
        valid &= local_std(left, 7) >= gate.min_texture
    keep = valid & (z <= limit) & ~near_side_of_edge(z, calib, gate.edge_px)
    if sigma_m is not None and gate.use_pixel_sigma:
        keep &= sigma_gate(z, sigma_m, gate.max_relative_sigma, relative=True)
    if sigma_m is not None and gate.max_sigma is not None:
        keep &= sigma_gate(z, sigma_m, *gate.max_sigma)
    if sigma_m is not None and gate.drop_unbounded:
        with np.errstate(invalid="ignore"):
            keep &= ~(sigma_m >= z)  # NaN sigma: no verdict
    rows, cols = np.nonzero(keep)
    zs = z[rows, cols].astype(np.float64)
    xyz = backproject(rows, cols, zs, calib)
    nominal = (gate.sigma_d_px / eta) / (calib.fx * calib.baseline_m)  # sigma_Z = Z^2 sigma_d / (f B)
    if sigma_m is not None and gate.use_pixel_sigma:
        sigma = sigma_m[rows, cols].astype(np.float64)
        ray_sigma = sigma_m
    else:
        sigma = zs * zs * nominal
        ray_sigma = z * z * nominal
    if gate.imprecise_rays:
        rays = [np.where(valid, z, np.nan).astype(np.float32), np.where(valid, ray_sigma, np.nan).astype(np.float32)]
    else:  # the rays of the points only (`freespace.cloud_images` projects them)
        rays = [None, None]
    return FrameCloud(
        xyz.astype(np.float32),
        left[rows, cols].astype(np.uint8),
        sigma.astype(np.float32),
        limit,
        *rays,
        (rows.astype(np.int32), cols.astype(np.int32)),  # to the client from a Dask worker: half the bytes
    )
