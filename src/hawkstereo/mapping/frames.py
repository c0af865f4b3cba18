"""A recording's frames into the map's engines: each frame matched and gated (in a worker thread one frame ahead,
or on a Dask cluster), posed, refined against the map near it where the poses ask for ICP, and fused into the
voxel map, the free space, the 2D rays and the TSDF, in frame order.

`fuse_frames` is the one loop `build.build_map` runs over the whole recording and `tiles.fuse_tile` over one
tile; `matched_frames` is where the frames' depth is computed.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from hawkstereo.calib import StereoCalibration
from hawkstereo.errors import HawkStereoError
from hawkstereo.mapping.clouds import CloudGate, frame_cloud
from hawkstereo.mapping.freespace import carve, cloud_images
from hawkstereo.mapping.fusion import VoxelMap
from hawkstereo.mapping.mesh import TsdfMesh
from hawkstereo.mapping.occupancy import FreeRays
from hawkstereo.mapping.poses import refine_icp
from hawkstereo.sequences.base import StereoSequence
from hawkstereo.transforms import invert, transform_points


def _chain_prior(k: int, used: np.ndarray, prior: np.ndarray | None, last: int | None, before: int | None):
    """Prior for frame k: the source's relative motion applied to the last refined pose."""
    if last is None:
        return prior[k] if prior is not None else np.eye(4)
    if prior is not None:
        return used[last] @ invert(prior[last]) @ prior[k]
    if before is None:
        return used[last]
    return used[last] @ invert(used[before]) @ used[last]  # constant velocity


def _map_target(vmap: VoxelMap, frame_world: np.ndarray):
    """The map near the frame's points (the voxels of their blocks and the blocks beside them, a hash
    lookup: never the whole map), thinned to 2 voxels, with normals, as an Open3D cloud for ICP and the
    consistency residual."""
    import open3d as o3d

    xyz, _, _ = vmap.blocks_near(frame_world)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz)).voxel_down_sample(2 * vmap.voxel_m)
    if len(pcd.points) >= 50:
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=6 * vmap.voxel_m, max_nn=20))
    return pcd


def point_to_plane_residual(points_world: np.ndarray, target_pcd, max_distance_m: float) -> dict:
    """Median and 90th percentile |n . (p - q)| of points to their nearest map point q (within reach)."""
    from scipy.spatial import cKDTree

    if len(target_pcd.points) < 50 or not target_pcd.has_normals() or len(points_world) == 0:
        return {"median_m": float("nan"), "p90_m": float("nan"), "overlap": 0.0}
    tgt = np.asarray(target_pcd.points)
    normals = np.asarray(target_pcd.normals)
    dist, idx = cKDTree(tgt).query(points_world, distance_upper_bound=max_distance_m)
    ok = np.isfinite(dist)
    if not ok.any():
        return {"median_m": float("nan"), "p90_m": float("nan"), "overlap": 0.0}
    r = np.abs(np.einsum("ij,ij->i", points_world[ok] - tgt[idx[ok]], normals[idx[ok]]))
    return {"median_m": float(np.median(r)), "p90_m": float(np.percentile(r, 90)), "overlap": float(ok.mean())}


def match_frame(seq: StereoSequence, k: int, config, gate: CloudGate):
    """Read and match frame k (runs in a worker thread)."""
    from hawkstereo.pipeline import run_pipeline

    start = time.perf_counter()
    left, right = seq.read(k)
    # the rectification was checked once for the recording (`build_map`), not per frame
    result = run_pipeline(left, right, seq.calib, **config.pipeline.pipeline_kwargs(check_rectification=False))
    eta = result.disparity_fine.eta
    sigma = result.depth_sigma_m  # the gates that use it: use_pixel_sigma, max_sigma, drop_unbounded
    cloud = frame_cloud(result.depth_m, result.calib, left, gate, eta, sigma_m=sigma)
    info = {"pipeline_s": time.perf_counter() - start, "density": result.disparity.density, "shape": left.shape[:2]}
    return cloud, {**info, "warnings": result.warnings}  # map.json carries them per frame (issue 20)


def _align(vmap, cloud, pose, row: dict, config, use_icp: bool, has_prior: bool):
    """The frame's consistency with the map and its ICP refinement (into ``row``); (pose, '' or why the frame
    has no pose: ICP refused and no other source gives one, so fusing it would smear the map)."""
    world = transform_points(pose, cloud.xyz).astype(np.float64)
    target = _map_target(vmap, world)
    if config.consistency:
        row["consistency"] = point_to_plane_residual(world, target, 4 * config.voxel_m)
    if not use_icp:
        return pose, ""
    icp = refine_icp(cloud.xyz, target, pose, voxel_m=config.voxel_m, keep_rotation=has_prior)
    row["icp"] = {
        "accepted": icp.accepted,
        "fitness": icp.fitness,
        "inlier_rmse_m": icp.inlier_rmse_m,
        "reason": icp.reason,
    }
    if not icp.accepted and not has_prior:
        return pose, f"no pose: ICP refused ({icp.reason}) and the sequence has no other pose source"
    return icp.pose, ""


@dataclass
class Fused:
    """What the frames' fusion holds: the engines (voxel map, 2D rays, TSDF) and what it says of each frame."""

    vmap: VoxelMap
    rays: FreeRays
    tsdf: TsdfMesh | None
    used: np.ndarray  # Nx4x4 pose of each frame fused (NaN elsewhere)
    frames: list[dict]
    skipped: list[dict]
    first_cloud: np.ndarray | None
    tiles: list[dict] | None = None  # a tiled run's tiles (tiles.py)
    calib: StereoCalibration | None = None  # the recording's, with the frames' image size (from the first fused)

    @classmethod
    def empty(cls, seq: StereoSequence, config, tiles: list[dict] | None = None) -> Fused:
        """New engines for ``config``'s voxel and cell sizes; no frame fused yet."""
        tsdf = TsdfMesh(config.voxel_m) if config.mesh else None
        used = np.full((len(seq), 4, 4), np.nan)
        return cls(VoxelMap(config.voxel_m), FreeRays(config.occupancy_cell_m), tsdf, used, [], [], None, tiles)


def fuse_frames(seq: StereoSequence, indices, matched, config, source: str, prior, progress=None) -> Fused:
    """Fuse the frames ``indices`` (their (cloud, info) futures from ``matched``, in order) into new engines,
    each frame at its ``prior`` pose, refined against the map so far when ``source`` ends in icp."""
    use_icp = source.endswith("icp")
    fused = Fused.empty(seq, config)
    vmap, used, frames, skipped = fused.vmap, fused.used, fused.frames, fused.skipped
    last = before = None
    for k, outcome in zip(indices, matched):
        try:
            cloud, info = outcome.result()
        except Exception as exc:  # noqa: BLE001 - one bad frame (unreadable, a matcher error) must not lose the map
            reason = str(exc) if isinstance(exc, HawkStereoError) else f"{type(exc).__name__}: {exc}"
            skipped.append({"frame": k, "file": str(seq.left_paths[k]), "reason": reason})
            tick(progress)
            continue
        start = time.perf_counter()
        shape = info.pop("shape")  # free space and the mesh draw the frame's image: it needs a size (Karlsruhe)
        calib = seq.calib if seq.calib.size else seq.calib.with_image_size(shape[1], shape[0])
        if fused.calib is None:
            fused.calib = calib
        pose = _chain_prior(k, used, prior, last, before) if use_icp else prior[k]
        if not np.isfinite(pose).all():
            skipped.append({"frame": k, "file": str(seq.left_paths[k]), "reason": f"no {source} pose at this time"})
            tick(progress)
            continue
        row = {
            "frame": k,
            "t_ns": int(seq.times_ns[k]),
            "points": len(cloud),
            "max_range_m": cloud.max_range_m,
            **info,
        }
        if (use_icp or config.consistency) and len(vmap):
            pose, refused = _align(vmap, cloud, pose, row, config, use_icp, has_prior=prior is not None)
            if refused:
                skipped.append({"frame": k, "file": str(seq.left_paths[k]), "reason": refused})
                tick(progress)
                continue
        world = transform_points(pose, cloud.xyz)
        vmap.integrate(world, cloud.intensity, cloud.sigma_m, pose[:3, 3])
        ray_images, point_images = cloud_images(cloud, calib)  # from the frame's pixels: no projection
        reach = cloud.max_range_m if config.carve_range_m is None else config.carve_range_m
        if reach > 0:
            row["carved"] = carve(vmap, pose, cloud.xyz, cloud.sigma_m, calib, reach, images=ray_images)
        fused.rays.add(pose[:3, 3], world)
        if fused.tsdf is not None:
            fused.tsdf.integrate(cloud.xyz, cloud.intensity, pose, calib, images=point_images)
        if fused.first_cloud is None:
            fused.first_cloud = world
        used[k] = pose
        before, last = last, k
        row["fuse_s"] = time.perf_counter() - start
        frames.append(row)
        tick(progress)
    return fused


class matched_frames:
    """The frames' (cloud, info), in order, as futures: matched one frame ahead in a worker thread (OpenCV and
    onnxruntime release the GIL), or on a Dask cluster (``config.scheduler``) a few frames per worker ahead,
    so the client fuses in order while the cluster matches. A context manager: it closes what it opened."""

    def __init__(self, seq: StereoSequence, indices: list[int], config, gate: CloudGate):
        from hawkstereo.cluster import open_client

        self.seq, self.indices, self.config, self.gate = seq, indices, config, gate
        self.client, self.how = open_client(config.scheduler, config.workers)

    def __enter__(self):
        if self.client is None:
            self.pool = ThreadPoolExecutor(max_workers=1)
            self.submit, self.ahead = (lambda k: self.pool.submit(match_frame, self.seq, k, self.config, self.gate)), 1
            return self
        from hawkstereo.cluster import worker_threads
        from hawkstereo.pipeline import warm_stages

        self.client.run(warm_stages, self.config.pipeline, worker_threads(self.client, self.config.scheduler))
        # the recording (paths, small tables) travels to each worker once, not with every frame
        remote = self.client.scatter(self.seq, broadcast=True)
        self.ahead = 2 * max(1, len(self.client.scheduler_info().get("workers", {})))
        self.submit = lambda k: self.client.submit(match_frame, remote, k, self.config, self.gate, pure=False)
        return self

    def __iter__(self):
        pending = {}
        for pos in range(len(self.indices)):
            for ahead in range(pos, min(pos + self.ahead + 1, len(self.indices))):
                if ahead not in pending:
                    pending[ahead] = self.submit(self.indices[ahead])
            yield pending.pop(pos)

    def __exit__(self, *exc):
        from hawkstereo.cluster import close_client

        if self.client is None:
            self.pool.shutdown(cancel_futures=True)
        close_client(self.client, self.config.scheduler)


def tick(progress):
    if progress is not None:
        progress()
