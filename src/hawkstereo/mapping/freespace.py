"""Free space along each frame's rays: a map voxel that other frames see *through* is not a surface.

Per frame (after it is integrated), the map's voxels inside the frame's view (the blocks of the frustum
up to ``carve_range_m``, by default the frame's own reach, found by hash lookup: the cost is the frustum's,
not the map's) are projected into the frame's depth image of its rays: every valid textured pixel, also
those too imprecise to place a surface (`FrameCloud.ray_depth_m`: a depth known to metres still says its ray
ran free until 3 sigmas short of it); a voxel that lies in front of the depth measured at its pixel by more than
``margin`` (3 depth sigmas there, at least 2 voxels) was passed through by that frame's ray, and its
``free`` count grows. `VoxelMap.points` drops voxels that more frames saw through than saw (floaters:
wrong matches hanging in the air, moving things).

A wrong match *behind* a surface (beyond a wall, from a hovering camera) is passed by no ray; it is
contradicted instead when a frame taken from where the voxel was seen (its mean viewpoint within
``same_view_m``, 2 voxels) measures a surface in front of it at its own pixel: no camera there could have
seen it. Under parallax (the camera moved) such a voxel is not judged: the others may see past the edge.
`occluded` judges it on the finished map instead (``map --drop-occluded``): kept only if some camera that has it
in view has no confirmed surface in front of it.
"""

from __future__ import annotations

import numpy as np

from hawkstereo.calib import StereoCalibration
from hawkstereo.mapping.fusion import BLOCK, VoxelMap
from hawkstereo.transforms import transform_points, world_to_camera


def depth_images(xyz_camera: np.ndarray, values: list[np.ndarray], calib: StereoCalibration) -> list[np.ndarray]:
    """Images (H x W, NaN elsewhere) of per-point ``values`` at the pixels the camera-frame points project to:
    the inverse of `geometry.backproject` for a frame's gated cloud (pixel centres, exact)."""
    images = [np.full(calib.height * calib.width, np.nan, np.float32) for _ in values]
    if len(xyz_camera):
        z = xyz_camera[:, 2]
        u = np.rint(calib.fx * xyz_camera[:, 0] / z + calib.cx).astype(np.int32)
        v = np.rint(calib.fy * xyz_camera[:, 1] / z + calib.cy).astype(np.int32)
        ok = (u >= 0) & (u < calib.width) & (v >= 0) & (v < calib.height)
        flat = v[ok] * calib.width + u[ok]
        for image, value in zip(images, values):
            image[flat] = np.asarray(value)[ok]
    return [image.reshape(calib.height, calib.width) for image in images]


def frame_images(xyz_camera: np.ndarray, sigma_m: np.ndarray, intensity: np.ndarray, calib: StereoCalibration):
    """The frame's depth, depth sigma and grey images (`depth_images`), projected once for free space and the
    TSDF together."""
    return depth_images(xyz_camera, [xyz_camera[:, 2], sigma_m, np.asarray(intensity, np.float32)], calib)


def cloud_images(cloud, calib: StereoCalibration) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """A frame's (depth, sigma) images of its free-space rays (`FrameCloud.ray_depth_m`: every valid textured
    pixel) and (depth, grey) images of its points (the TSDF's), from the pixels it came from: no projection.
    A cloud without them (or of another size) is projected (`frame_images`)."""
    shape = (calib.height, calib.width)
    if cloud.pixels is None or cloud.ray_depth_m is None or cloud.ray_depth_m.shape != shape:
        images = frame_images(cloud.xyz, cloud.sigma_m, cloud.intensity, calib)
        return images[:2], [images[0], images[2]]
    rows, cols = cloud.pixels
    depth, grey = np.full(shape, np.nan, np.float32), np.full(shape, np.nan, np.float32)
    depth[rows, cols], grey[rows, cols] = cloud.xyz[:, 2], cloud.intensity
    return [cloud.ray_depth_m, cloud.ray_sigma_m], [depth, grey]


def _in_view(x, y, z, tx: float, ty: float, range_m: float, b: float) -> np.ndarray:
    """Which blocks, by the camera-frame coordinates of their centres (edge ``b``), reach into the view up to
    ``range_m`` (half-tangents ``tx``, ``ty``): the block's half-diagonal is the slack."""
    r = b * np.sqrt(3) / 2
    zp = np.maximum(z, 0)
    return (
        (z > -r)
        & (z < range_m + r)
        & (np.abs(x) <= tx * zp + r * np.hypot(1, tx))
        & (np.abs(y) <= ty * zp + r * np.hypot(1, ty))
    )


def frustum_blocks(
    pose: np.ndarray, calib: StereoCalibration, range_m: float, voxel_m: float, vmap: VoxelMap | None = None
) -> np.ndarray:
    """Block coordinates (int32 Nx3) of the blocks that may overlap the camera's view up to ``range_m``;
    with ``vmap``, the blocks it holds are tested instead of the frustum's box when they are fewer (a far
    reach, 74 m on Karlsruhe, spans millions of blocks a small map never fills): the cost is the smaller."""
    b = BLOCK * voxel_m
    tx, ty = (calib.width / 2) / calib.fx, (calib.height / 2) / calib.fy
    corners = np.array(
        [[0, 0, 0]] + [[sx * tx * range_m, sy * ty * range_m, range_m] for sx in (-1, 1) for sy in (-1, 1)]
    )
    world = transform_points(pose, corners)
    lo, hi = np.floor(world.min(axis=0) / b).astype(int) - 1, np.floor(world.max(axis=0) / b).astype(int) + 1
    if vmap is not None and vmap.blocks < np.prod(hi - lo + 1.0):
        among = vmap.block_coords()
        inside = np.all((among >= lo) & (among <= hi), axis=1)
        cam = world_to_camera(pose, (among[inside] + 0.5) * b)
        inside[inside] = _in_view(*cam.T, tx, ty, range_m, b)
        return np.asarray(among, np.int32)[inside]
    # the camera-frame centre of block (i, j, k) is a sum of one term per axis: three small products and
    # broadcast sums, not a transform of every block of the box
    R, t = pose[:3, :3], pose[:3, 3]
    terms = [np.outer((np.arange(lo[i], hi[i] + 1) + 0.5) * b - t[i], R[i]) for i in range(3)]  # rows of R^T
    cam = terms[0][:, None, None] + terms[1][None, :, None] + terms[2][None, None, :]
    i, j, k = np.nonzero(_in_view(cam[..., 0], cam[..., 1], cam[..., 2], tx, ty, range_m, b))
    return (np.stack([i, j, k], axis=1) + lo).astype(np.int32)


def carve(
    vmap: VoxelMap,
    pose: np.ndarray,
    xyz_camera: np.ndarray,
    sigma_m: np.ndarray,
    calib: StereoCalibration,
    carve_range_m: float = 8.0,
    sigmas: float = 3.0,
    same_view_m: float | None = None,
    images: list[np.ndarray] | None = None,
) -> int:
    """Count this frame's contradictions of the map's voxels in its view; returns how many it contradicted.
    ``images``: the frame's (depth, sigma) images of its rays (`cloud_images`); by default its points'."""
    if not vmap.blocks or not calib.width or not calib.height or (images is None and len(xyz_camera) == 0):
        return 0  # a frame with no points of its own may still have rays (every valid depth): they carve
    reach = carve_range_m  # beyond the frame's own depths too: a voxel hidden behind them is judged
    import cv2

    if images is None:
        images = depth_images(xyz_camera, [xyz_camera[:, 2], sigma_m], calib)
    depth, sigma = images[0].copy(), images[1]
    # the nearest depth of the 3x3 around each pixel: a voxel beside a silhouette is not seen through
    valid = np.isfinite(depth)
    own = depth.copy()
    depth[~valid] = np.inf
    depth = np.where(valid, cv2.erode(depth, np.ones((3, 3), np.uint8)), np.nan)
    slots, centres, views = vmap.voxels_in_blocks(frustum_blocks(pose, calib, reach, vmap.voxel_m, vmap))
    if not len(slots):
        return 0
    cam = world_to_camera(pose, centres)  # camera frame, float64
    z = cam[:, 2]
    front = z > 1e-3
    u = np.full(len(z), -1, np.int64)
    v = np.full(len(z), -1, np.int64)
    u[front] = np.rint(calib.fx * cam[front, 0] / z[front] + calib.cx)
    v[front] = np.rint(calib.fy * cam[front, 1] / z[front] + calib.cy)
    ok = front & (u >= 0) & (u < calib.width) & (v >= 0) & (v < calib.height)
    measured = np.full(len(z), np.nan, np.float32)
    margin = np.full(len(z), np.nan, np.float32)
    nearest = measured.copy()
    nearest[ok], margin[ok] = depth[v[ok], u[ok]], sigma[v[ok], u[ok]]
    measured[ok] = own[v[ok], u[ok]]
    with np.errstate(invalid="ignore"):
        gap = np.maximum(sigmas * margin, 2 * vmap.voxel_m)
        passed = z < nearest - gap
        # hidden behind what this frame measures at the voxel's own pixel, from where the voxel was seen:
        # no camera there could have seen it (a wrong match behind a wall, from a hovering camera)
        same_view = np.linalg.norm(views - pose[:3, 3], axis=1) <= (same_view_m or 2 * vmap.voxel_m)
        hidden = (z > measured + gap) & same_view
    vmap.add_free(slots[passed | hidden])
    return int((passed | hidden).sum())


def occluded(
    xyz: np.ndarray,
    n_frames: np.ndarray,
    poses: np.ndarray,
    calib: StereoCalibration,
    cell_m: float,
    min_support: int = 3,
    margin: float = 0.25,
    margin_min_m: float = 0.3,
    block_px: int = 4,
) -> np.ndarray:
    """Map points no camera could have seen: True where every camera that has the point in its view sees a
    confirmed surface (a cell of points seen by at least ``min_support`` frames, one more than the map's rule)
    in front of it by more than ``margin`` of its depth (at least ``margin_min_m``). A wrong match behind a wall
    is seen through no ray, so carving cannot judge it; this is the other half of visibility. Points in no
    camera's view are kept.

    Per camera a z-buffer of the confirmed cells at ``block_px`` x ``block_px`` pixel blocks, each cell drawn
    over its footprint (cell size x focal / depth): the cost is the points' and cells', not the rays'. Where far
    cells leave gaps between them, the points behind are kept (the side that loses no surface)."""
    if not len(xyz) or not calib.width or not calib.height:
        return np.zeros(len(xyz), bool)
    cells = (np.unique(np.floor(xyz[n_frames >= min_support] / cell_m).astype(np.int64), axis=0) + 0.5) * cell_m
    cols, rows = -(-calib.width // block_px), -(-calib.height // block_px)
    in_view = np.zeros(len(xyz), bool)
    clear = np.zeros(len(xyz), bool)

    def project(points, pose):
        cam = world_to_camera(pose, points)
        z = cam[:, 2]
        ok = z > 1e-3
        u = np.where(ok, calib.fx * cam[:, 0] / np.where(ok, z, 1.0) + calib.cx, -1.0)
        v = np.where(ok, calib.fy * cam[:, 1] / np.where(ok, z, 1.0) + calib.cy, -1.0)
        ok &= (u >= 0) & (u < calib.width) & (v >= 0) & (v < calib.height)
        return ok, (u // block_px).astype(np.int64), (v // block_px).astype(np.int64), z

    for pose in poses:
        ok, bu, bv, z = project(cells, pose)
        zbuf = np.full(rows * cols, np.inf)
        half = np.clip(np.ceil(0.5 * calib.fx * cell_m / np.where(ok, z, 1.0) / block_px) - 1, 0, 8).astype(int)
        for r in np.unique(half[ok]):
            sel = ok & (half == r)
            for dy in range(-r, r + 1):
                for dx in range(-r, r + 1):
                    uu, vv = bu[sel] + dx, bv[sel] + dy
                    inside = (uu >= 0) & (uu < cols) & (vv >= 0) & (vv < rows)
                    np.minimum.at(zbuf, vv[inside] * cols + uu[inside], z[sel][inside])
        ok, bu, bv, z = project(xyz, pose)
        in_view |= ok
        idx = np.flatnonzero(ok & ~clear)
        front = zbuf[bv[idx] * cols + bu[idx]]
        clear[idx[z[idx] - np.maximum(margin_min_m, margin * z[idx]) <= front]] = True
    return in_view & ~clear
