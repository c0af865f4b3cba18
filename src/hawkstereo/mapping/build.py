"""From a recording to a map: frames -> pipeline -> gated clouds -> poses -> voxel fusion.

`build_map(sequence, config)` is the functional core behind `hawkstereo map`; it reads one frame
at a time (the next frame's matching runs in a worker thread while this one is fused: OpenCV and
onnxruntime release the GIL) and keeps only the voxel map and per-frame statistics. A frame that
fails (unreadable, no pose, a matcher error) is reported in the result and skipped.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field

import numpy as np

from hawkstereo.errors import HawkStereoError
from hawkstereo.mapping.clouds import CloudGate, frame_cloud
from hawkstereo.mapping.freespace import carve
from hawkstereo.mapping.fusion import VoxelMap, remove_outliers
from hawkstereo.mapping.mesh import TsdfMesh
from hawkstereo.mapping.occupancy import FreeRays
from hawkstereo.mapping.poses import POSE_SOURCES, imu_attitude, refine_icp
from hawkstereo.presets import DEFAULT_PRESET
from hawkstereo.sequences.base import StereoSequence
from hawkstereo.transforms import invert, transform_points


@dataclass(frozen=True)
class MapConfig:
    preset: str | None = DEFAULT_PRESET  # fills the stage settings left None (docs/presets.md)
    enhance: str | None = None
    upscale: str | None = None
    matcher: str | None = None
    matcher_params: dict = field(default_factory=dict)
    fovea_px: float | None = None
    fovea_matcher: str | None = None
    poses: str = "auto"  # auto | gt | imu | icp | gt+icp | imu+icp
    gate: CloudGate = CloudGate()
    voxel_m: float = 0.05
    min_frames: int = 2  # a voxel enters the map when this many frames saw it
    outlier_neighbours: int = 20
    outlier_std_ratio: float = 2.0
    frames: tuple | None = None  # (start, stop, step) over the sequence's frames
    consistency: bool = False  # point-to-plane residual of each frame against the map before it
    carve_range_m: float = 8.0  # free space: rays carve the map's voxels up to this range (0 = off; freespace.py)
    occupancy_cell_m: float = 0.1  # cells of the 2D occupancy grid (map.pgm; occupancy.py)
    mesh: bool = True  # a TSDF of the frames' depth, meshed into map_mesh.ply (mesh.py)

    def pipeline_kwargs(self) -> dict:
        return {
            "preset": self.preset,
            "enhance": self.enhance,
            "upscale": self.upscale,
            "matcher": self.matcher,
            "matcher_params": dict(self.matcher_params),
            "fovea_px": self.fovea_px,
            "fovea_matcher": self.fovea_matcher,
        }


@dataclass
class MapResult:
    xyz: np.ndarray  # Mx3 float64, world frame
    intensity: np.ndarray  # M, 0-255
    n_frames: np.ndarray  # M, frames that saw each voxel
    poses: np.ndarray  # Nx4x4 world-from-camera used for each frame (NaN where skipped)
    pose_source: str
    frames: list[dict]  # per-frame statistics
    skipped: list[dict]  # frames that could not be used, and why
    stats: dict
    first_cloud_world: np.ndarray | None = None  # one frame's gated cloud, for the FOV comparison
    free_rays: object = None  # occupancy.FreeRays: the 2D cells the frames' rays crossed
    tsdf: object = None  # mesh.TsdfMesh, when config.mesh


def resolve_pose_source(seq: StereoSequence, requested: str) -> str:
    if requested not in POSE_SOURCES + ("gt+icp",):
        raise HawkStereoError(f"--poses '{requested}' is unknown; use one of {', '.join(POSE_SOURCES + ('gt+icp',))}")
    has_truth, has_imu = seq.truth_poses is not None, seq.imu is not None
    if requested == "auto":
        return "gt" if has_truth else "imu" if has_imu else "icp"
    if requested == "icp":
        return "imu+icp" if has_imu else "gt+icp" if has_truth else "icp"
    if requested.startswith("gt") and not has_truth:
        raise HawkStereoError(
            f"{seq.root}: --poses {requested} needs poses (poses.csv, INS or ground truth); "
            "this sequence has none: use --poses imu or icp"
        )
    if requested.startswith("imu") and not has_imu:
        raise HawkStereoError(f"{seq.root}: --poses {requested} needs IMU samples; this sequence has none")
    return requested


def prior_poses(seq: StereoSequence, source: str) -> tuple[np.ndarray | None, list[str]]:
    """Poses before any ICP: the truth, the IMU attitude (anchored at the first true pose if any), or none."""
    if source.startswith("gt"):
        return seq.truth_poses, [f"poses from {seq.truth_source}"]
    if source.startswith("imu"):
        anchor = None
        if seq.truth_poses is not None:
            covered = np.flatnonzero(np.isfinite(seq.truth_poses).all(axis=(1, 2)))
            anchor = (int(covered[0]), seq.truth_poses[covered[0]]) if len(covered) else None
        att = imu_attitude(seq, anchor=anchor)
        where = (
            f"anchored at the true pose of frame {anchor[0]}" if anchor else "levelled by gravity, yaw 0 at the origin"
        )
        return att.poses, [f"IMU attitude ({att.note}; {where}; position held)"]
    return None, ["ICP odometry against the map, constant-velocity prior"]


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


def _process(seq: StereoSequence, k: int, config: MapConfig):
    """Read and match frame k (runs in a worker thread)."""
    from hawkstereo.pipeline import run_pipeline

    start = time.perf_counter()
    left, right = seq.read(k)
    result = run_pipeline(left, right, seq.calib, **config.pipeline_kwargs())
    eta = result.disparity_fine.eta
    sigma = result.depth_sigma_m if config.gate.use_pixel_sigma else None
    cloud = frame_cloud(result.depth_m, result.calib, left, config.gate, eta, sigma_m=sigma)
    info = {"pipeline_s": time.perf_counter() - start, "density": result.disparity.density, "shape": left.shape[:2]}
    return cloud, info


def build_map(seq: StereoSequence, config: MapConfig = MapConfig(), progress=None) -> MapResult:
    """Fuse the sequence's frames into one voxel map. ``progress(k)`` is called after each frame."""
    t0 = time.perf_counter()
    source = resolve_pose_source(seq, config.poses)
    prior, notes = prior_poses(seq, source)
    use_icp = source.endswith("icp")
    indices = list(range(len(seq)))
    if config.frames:
        indices = indices[slice(*config.frames)]
    if not indices:
        raise HawkStereoError(f"{seq.root}: no frames selected")
    vmap = VoxelMap(config.voxel_m)
    rays = FreeRays(config.occupancy_cell_m)
    tsdf = TsdfMesh(config.voxel_m) if config.mesh else None
    used = np.full((len(seq), 4, 4), np.nan)
    frames, skipped = [], []
    last = before = None
    first_cloud = None
    with ThreadPoolExecutor(max_workers=1) as pool:
        pending = {}

        def submit(pos):
            if pos < len(indices) and pos not in pending:
                pending[pos] = pool.submit(_process, seq, indices[pos], config)

        submit(0)
        for pos, k in enumerate(indices):
            submit(pos + 1)  # the next frame matches while this one is fused
            try:
                cloud, info = pending.pop(pos).result()
            except Exception as exc:  # noqa: BLE001 - one bad frame (unreadable, a matcher error) must not lose the map
                reason = str(exc) if isinstance(exc, HawkStereoError) else f"{type(exc).__name__}: {exc}"
                skipped.append({"frame": k, "file": str(seq.left_paths[k]), "reason": reason})
                _tick(progress)
                continue
            start = time.perf_counter()
            calib = _sized(seq.calib, info.pop("shape"))  # free space and the mesh draw the frame's image
            pose = _chain_prior(k, used, prior, last, before) if use_icp else prior[k]
            if not np.isfinite(pose).all():
                skipped.append({"frame": k, "file": str(seq.left_paths[k]), "reason": f"no {source} pose at this time"})
                _tick(progress)
                continue
            row = {
                "frame": k,
                "t_ns": int(seq.times_ns[k]),
                "points": len(cloud),
                "max_range_m": cloud.max_range_m,
                **info,
            }
            if (use_icp or config.consistency) and len(vmap):
                world = transform_points(pose, cloud.xyz).astype(np.float64)
                target = _map_target(vmap, world)
                if config.consistency:
                    row["consistency"] = point_to_plane_residual(world, target, 4 * config.voxel_m)
                if use_icp:
                    icp = refine_icp(cloud.xyz, target, pose, voxel_m=config.voxel_m, keep_rotation=prior is not None)
                    pose = icp.pose
                    row["icp"] = {
                        "accepted": icp.accepted,
                        "fitness": icp.fitness,
                        "inlier_rmse_m": icp.inlier_rmse_m,
                        "reason": icp.reason,
                    }
            world = transform_points(pose, cloud.xyz)
            vmap.integrate(world, cloud.intensity, cloud.sigma_m, pose[:3, 3])
            if config.carve_range_m > 0:
                row["carved"] = carve(vmap, pose, cloud.xyz, cloud.sigma_m, calib, config.carve_range_m)
            rays.add(pose[:3, 3], world)
            if tsdf is not None:
                tsdf.integrate(cloud.xyz, cloud.intensity, pose, calib)
            if first_cloud is None:
                first_cloud = world
            used[k] = pose
            before, last = last, k
            row["fuse_s"] = time.perf_counter() - start
            frames.append(row)
            _tick(progress)
    if not frames:
        raise HawkStereoError(f"{seq.root}: no frame could be used ({skipped[0]['reason'] if skipped else 'none'})")
    min_frames = min(config.min_frames, len(frames))
    xyz, intensity, seen = vmap.points(min_frames)
    keep = remove_outliers(xyz, config.outlier_neighbours, config.outlier_std_ratio)
    stats = {
        "voxels_total": len(vmap),
        "voxels_consistent": int(len(xyz)),
        "voxels_carved": vmap.carved(),
        "points": int(keep.sum()),
        "min_frames": min_frames,
        "map_bytes": vmap.nbytes,
        "notes": seq.notes + notes,
        "config": {**asdict(config), "poses": source},
        "time_s": time.perf_counter() - t0,
    }
    return MapResult(
        xyz[keep], intensity[keep], seen[keep], used, source, frames, skipped, stats, first_cloud, rays, tsdf
    )


def _sized(calib, shape):
    """The calibration with the frame's size, where the recording's calibration does not give it (Karlsruhe)."""
    if calib.width and calib.height:
        return calib
    from dataclasses import replace

    return replace(calib, width=int(shape[1]), height=int(shape[0]))


def _tick(progress):
    if progress is not None:
        progress()
