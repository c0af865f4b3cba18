"""From a recording to a map: frames -> pipeline -> gated clouds -> poses -> voxel fusion.

`build_map(sequence, config)` is the functional core behind `hawkstereo map`; it reads one frame
at a time (the next frame's matching runs in a worker thread while this one is fused: OpenCV and
onnxruntime release the GIL) and keeps only the voxel map and per-frame statistics. A frame that
fails (unreadable, no pose, a matcher error) is reported in the result and skipped.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, replace

import numpy as np

from hawkstereo.errors import HawkStereoError
from hawkstereo.mapping.clouds import CloudGate, frame_cloud
from hawkstereo.mapping.freespace import carve
from hawkstereo.mapping.fusion import VoxelMap, remove_outliers
from hawkstereo.mapping.mesh import TsdfMesh
from hawkstereo.mapping.occupancy import FreeRays
from hawkstereo.mapping.poses import POSE_SOURCES, imu_attitude, refine_icp
from hawkstereo.sequences.base import StereoSequence
from hawkstereo.settings import PipelineSettings, run_record
from hawkstereo.transforms import invert, transform_points


@dataclass(frozen=True)
class MapConfig:
    pipeline: PipelineSettings = PipelineSettings()  # what each frame goes through (its depth limits gate the clouds)
    poses: str = "auto"  # auto | gt | imu | icp | gt+icp | imu+icp
    gate: CloudGate = CloudGate()
    voxel_m: float = 0.05
    min_frames: int = 2  # a voxel enters the map when this many frames saw it
    outlier_neighbours: int = 20
    outlier_std_ratio: float = 2.0
    frames: slice | None = None  # which of the sequence's frames (`options.parse_frames`)
    consistency: bool = False  # point-to-plane residual of each frame against the map before it
    carve_range_m: float = 8.0  # free space: rays carve the map's voxels up to this range (0 = off; freespace.py)
    occupancy_cell_m: float = 0.1  # cells of the 2D occupancy grid (map.pgm; occupancy.py)
    mesh: bool = True  # a TSDF of the frames' depth, meshed into map_mesh.ply (mesh.py)
    # where the frames' depth is computed (cluster.py): this process, Dask worker processes, or a Dask cluster;
    # the fusion stays here, in frame order, so the map is the same wherever the depth came from
    scheduler: str = "local"
    workers: int | None = None  # worker processes for scheduler "processes" [cores]

    def cloud_gate(self) -> CloudGate:
        """The gate with the pipeline settings' depth limits (--min-depth, --max-depth, --max-sigma) on it."""
        p = self.pipeline
        return replace(
            self.gate,
            min_depth_m=p.min_depth_m if p.min_depth_m is not None else self.gate.min_depth_m,
            max_depth_m=p.max_depth_m if p.max_depth_m is not None else self.gate.max_depth_m,
            max_sigma=p.sigma_limit if p.sigma_limit is not None else self.gate.max_sigma,
        )

    def record(self, seq: StereoSequence, pose_source: str) -> dict:
        """map.json's ``config``: the run record every command writes, and the map's own settings."""
        frames = None if self.frames is None else [self.frames.start, self.frames.stop, self.frames.step]
        own = {k: v for k, v in asdict(self).items() if k not in ("pipeline", "frames", "gate")}
        return {
            **run_record(self.pipeline, seq.calib),
            "map": {**own, "poses": pose_source, "frames": frames, "gate": asdict(self.cloud_gate())},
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
    rows: tuple | None = None  # rows.analyse of the trunks found (layout, trees), once, by report.map_summary


def resolve_pose_source(seq: StereoSequence, requested: str) -> str:
    if requested not in POSE_SOURCES:
        raise HawkStereoError(f"--poses '{requested}' is unknown; use one of {', '.join(POSE_SOURCES)}")
    has_truth, has_imu = seq.truth_poses is not None, seq.imu is not None
    if requested == "auto":  # the cameras' own odometry where there is no truth, with the IMU when it covers the frames
        from hawkstereo.mapping.inertial import imu_problem

        return "gt" if has_truth else "vio" if not imu_problem(seq) else "vo"
    if requested == "icp":
        return "imu+icp" if has_imu else "gt+icp" if has_truth else "icp"
    if requested.startswith("gt") and not has_truth:
        raise HawkStereoError(
            f"{seq.root}: --poses {requested} needs poses (poses.csv, INS or ground truth); "
            "this sequence has none: use --poses imu or icp"
        )
    if requested == "vio" and not has_imu:
        raise HawkStereoError(
            f"{seq.imu_refused}: use --poses vo"
            if seq.imu_refused
            else f"{seq.root}: --poses vio needs IMU samples; this sequence has none: use --poses vo"
        )
    if requested.startswith("imu") and not has_imu:
        raise HawkStereoError(
            seq.imu_refused or f"{seq.root}: --poses {requested} needs IMU samples; this sequence has none"
        )
    return requested


def prior_poses(seq: StereoSequence, source: str, indices=None) -> tuple[np.ndarray | None, list[str], dict | None]:
    """Poses before any ICP: the truth, the IMU attitude or the visual odometry over ``indices`` (anchored at
    the first true pose if any), or none; and the odometry's report (None for the other sources)."""
    if source.startswith("gt"):
        return seq.truth_poses, [f"poses from {seq.truth_source}"], None
    anchor = None
    if seq.truth_poses is not None:
        covered = np.flatnonzero(np.isfinite(seq.truth_poses).all(axis=(1, 2)))
        anchor = (int(covered[0]), seq.truth_poses[covered[0]]) if len(covered) else None
    if source in ("vo", "vio"):
        from hawkstereo.mapping.odometry import estimate_trajectory

        vo = estimate_trajectory(seq, indices, imu=seq.imu is not None, vio=source == "vio", anchor=anchor)
        what = "visual-inertial" if source == "vio" else "visual"
        return vo.poses, [f"stereo {what} odometry ({vo.report['world']})", *vo.report["warnings"]], vo.report
    if source.startswith("imu"):
        att = imu_attitude(seq, anchor=anchor)
        where = (
            f"anchored at the true pose of frame {anchor[0]}" if anchor else "levelled by gravity, yaw 0 at the origin"
        )
        return att.poses, [f"IMU attitude ({att.note}; {where}; position held)"], None
    return None, ["ICP odometry against the map, constant-velocity prior"], None


def choose_poses(seq: StereoSequence, requested: str, source: str, indices) -> tuple:
    """`prior_poses` with what ``--poses auto`` falls back to, each fallback said in a warning: ``vo`` where the
    IMU cannot serve ``vio`` (why: `inertial.imu_problem`), the IMU's attitude (position held) where the frames
    have too little texture to track; one line (exit 2) when nothing works. Returns (source, prior, notes,
    odometry report, warnings)."""
    from hawkstereo.mapping.odometry import NoTexture

    warnings = []
    if requested == "auto" and source == "vo" and (seq.imu is not None or seq.imu_refused):
        from hawkstereo.mapping.inertial import imu_problem

        warnings.append(f"--poses auto: vio not used ({imu_problem(seq, indices)}); poses from vo")
    try:
        prior, notes, odometry = prior_poses(seq, source, indices)
    except NoTexture as exc:
        if requested != "auto":
            raise
        try:
            prior, notes, odometry = prior_poses(seq, "imu", indices)
        except HawkStereoError as imu_exc:
            raise HawkStereoError(
                f"{seq.root}: no pose source works: too little texture to track ({exc.detail}) and the IMU cannot "
                f"stand in ({imu_exc}); give poses.csv or record with more texture"
            ) from None
        source = "imu"
        warnings.append(
            f"--poses auto: {exc.detail}, too little texture to track: poses from the IMU attitude (position held), "
            "so the map smears wherever the rig moved"
        )
    return source, prior, notes, odometry, warnings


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


def _process(seq: StereoSequence, k: int, config: MapConfig, gate: CloudGate):
    """Read and match frame k (runs in a worker thread)."""
    from hawkstereo.pipeline import run_pipeline

    start = time.perf_counter()
    left, right = seq.read(k)
    # the rectification was checked once for the recording (`build_map`), not per frame
    result = run_pipeline(left, right, seq.calib, **config.pipeline.pipeline_kwargs(check_rectification=False))
    eta = result.disparity_fine.eta
    sigma = result.depth_sigma_m if gate.use_pixel_sigma or gate.max_sigma else None
    cloud = frame_cloud(result.depth_m, result.calib, left, gate, eta, sigma_m=sigma)
    info = {"pipeline_s": time.perf_counter() - start, "density": result.disparity.density, "shape": left.shape[:2]}
    return cloud, {**info, "warnings": result.warnings}  # map.json carries them per frame (issue 20)


def _align(vmap, cloud, pose, row: dict, config: MapConfig, use_icp: bool, has_prior: bool):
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


def build_map(seq: StereoSequence, config: MapConfig = MapConfig(), progress=None) -> MapResult:
    """Fuse the sequence's frames into one voxel map. ``progress()`` is called after each frame."""
    t0 = time.perf_counter()
    source = resolve_pose_source(seq, config.poses)
    indices = list(range(len(seq)))[config.frames or slice(None)]
    if not indices:
        raise HawkStereoError(f"{seq.root}: no frames selected (the sequence has {len(seq)})")
    rectification = []  # the once-per-recording check's warnings (a frame it could not judge)
    if config.pipeline.check_rectification:  # one calibration for every frame: check it once
        rectification = seq.check_rectified(indices[0])
    source, prior, notes, odometry, pose_warnings = choose_poses(seq, config.poses, source, indices)
    use_icp = source.endswith("icp")
    gate = config.cloud_gate()
    vmap = VoxelMap(config.voxel_m)
    rays = FreeRays(config.occupancy_cell_m)
    tsdf = TsdfMesh(config.voxel_m) if config.mesh else None
    used = np.full((len(seq), 4, 4), np.nan)
    frames, skipped = [], []
    last = before = None
    first_cloud = None
    with _matched_frames(seq, indices, config, gate) as matched:
        where = matched.how
        for k, outcome in zip(indices, matched):
            try:
                cloud, info = outcome.result()
            except Exception as exc:  # noqa: BLE001 - one bad frame (unreadable, a matcher error) must not lose the map
                reason = str(exc) if isinstance(exc, HawkStereoError) else f"{type(exc).__name__}: {exc}"
                skipped.append({"frame": k, "file": str(seq.left_paths[k]), "reason": reason})
                _tick(progress)
                continue
            start = time.perf_counter()
            shape = info.pop("shape")  # free space and the mesh draw the frame's image: it needs a size (Karlsruhe)
            calib = seq.calib if seq.calib.size else seq.calib.with_image_size(shape[1], shape[0])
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
                pose, refused = _align(vmap, cloud, pose, row, config, use_icp, has_prior=prior is not None)
                if refused:
                    skipped.append({"frame": k, "file": str(seq.left_paths[k]), "reason": refused})
                    _tick(progress)
                    continue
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
        "config": config.record(seq, source),
        "rectification_warnings": rectification,
        "pose_warnings": [{"check": "poses", "message": m} for m in pose_warnings],
        "time_s": time.perf_counter() - t0,
        "depth_computed": where,  # this process, or which Dask cluster
    }
    if odometry is not None:
        stats["odometry"] = odometry
    return MapResult(
        xyz[keep], intensity[keep], seen[keep], used, source, frames, skipped, stats, first_cloud, rays, tsdf
    )


class _matched_frames:
    """The frames' (cloud, info), in order, as futures: matched one frame ahead in a worker thread (OpenCV and
    onnxruntime release the GIL), or on a Dask cluster (``config.scheduler``) a few frames per worker ahead,
    so the client fuses in order while the cluster matches. A context manager: it closes what it opened."""

    def __init__(self, seq: StereoSequence, indices: list[int], config: MapConfig, gate: CloudGate):
        from hawkstereo.cluster import open_client

        self.seq, self.indices, self.config, self.gate = seq, indices, config, gate
        self.client, self.how = open_client(config.scheduler, config.workers)

    def __enter__(self):
        if self.client is None:
            self.pool = ThreadPoolExecutor(max_workers=1)
            self.submit, self.ahead = (lambda k: self.pool.submit(_process, self.seq, k, self.config, self.gate)), 1
            return self
        from hawkstereo.cluster import worker_threads
        from hawkstereo.pipeline import warm_stages

        self.client.run(warm_stages, self.config.pipeline, worker_threads(self.client, self.config.scheduler))
        # the recording (paths, small tables) travels to each worker once, not with every frame
        remote = self.client.scatter(self.seq, broadcast=True)
        self.ahead = 2 * max(1, len(self.client.scheduler_info().get("workers", {})))
        self.submit = lambda k: self.client.submit(_process, remote, k, self.config, self.gate, pure=False)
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


def _tick(progress):
    if progress is not None:
        progress()
