"""From a recording to a map: frames -> pipeline -> gated clouds -> poses -> voxel fusion.

`build_map(sequence, config)` is the functional core behind `hawkstereo map`: it chooses the poses (truth, the
IMU, the cameras' odometry), runs the frames into the engines (`frames.fuse_frames`, in one run or in tiles:
`tiles.py`) and keeps only the voxel map and per-frame statistics. A frame that fails (unreadable, no pose, a
matcher error) is reported in the result and skipped.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace

import numpy as np

from hawkstereo.errors import HawkStereoError
from hawkstereo.mapping.clouds import CloudGate
from hawkstereo.mapping.frames import fuse_frames, matched_frames
from hawkstereo.mapping.fusion import remove_outliers
from hawkstereo.mapping.poses import POSE_SOURCES, imu_attitude
from hawkstereo.sequences.base import StereoSequence
from hawkstereo.settings import PipelineSettings, run_record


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
    # free space: rays carve the map's voxels up to this range; None = each frame's own reach (its precision
    # limit: a voxel beyond it is one the frame could not have measured), 0 = off (freespace.py)
    carve_range_m: float | None = None
    occupancy_cell_m: float = 0.1  # cells of the 2D occupancy grid (map.pgm; occupancy.py)
    mesh: bool = True  # a TSDF of the frames' depth, meshed into map_mesh.ply (mesh.py)
    # where the frames' depth is computed (cluster.py): this process, Dask worker processes, or a Dask cluster;
    # the fusion stays here, in frame order, so the map is the same wherever the depth came from
    scheduler: str = "local"
    workers: int | None = None  # worker processes for scheduler "processes" [cores]
    # tiles: runs of this many frames, each fused on its own (on a worker where there is a cluster) and merged by
    # summing the engines' accumulators (tiles.py); None = one run, fused in frame order here
    tile_frames: int | None = None
    # drop the points that every camera with them in view sees behind a confirmed surface (`freespace.occluded`):
    # wrong matches beyond a wall that no ray passes through (EuRoC's floaters, docs/map_nav.md); on the orchard
    # passes it removed 0.03-0.12 % of the points, as many on the surface as off it (docs/map.md)
    drop_occluded: bool = True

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
    weight: np.ndarray | None = None  # M, each voxel's inverse variance (1/m^2: `VoxelMap.points`)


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
    gate = config.cloud_gate()
    if config.tile_frames:
        from hawkstereo.mapping.tiles import fuse_tiles

        fused, where = fuse_tiles(seq, indices, config, gate, source, prior, progress)
    else:
        with matched_frames(seq, indices, config, gate) as matched:
            fused, where = fuse_frames(seq, indices, matched, config, source, prior, progress), matched.how
    vmap, frames, skipped = fused.vmap, fused.frames, fused.skipped
    if not frames:
        raise HawkStereoError(f"{seq.root}: no frame could be used ({skipped[0]['reason'] if skipped else 'none'})")
    min_frames = min(config.min_frames, len(frames))
    xyz, intensity, seen, weight = vmap.points(min_frames, weights=True)
    hidden = np.zeros(len(xyz), bool)
    if config.drop_occluded:
        from hawkstereo.mapping.freespace import occluded

        hidden = occluded(xyz, seen, fused.used[[f["frame"] for f in frames]], fused.calib, config.voxel_m)
        xyz, intensity, seen, weight = xyz[~hidden], intensity[~hidden], seen[~hidden], weight[~hidden]
    keep = remove_outliers(xyz, config.outlier_neighbours, config.outlier_std_ratio)
    stats = {
        "voxels_total": len(vmap),
        "voxels_consistent": int(len(xyz)),
        "voxels_carved": vmap.carved(),
        "voxels_occluded": int(hidden.sum()),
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
    if fused.tiles is not None:
        stats["tiles"] = fused.tiles
    return MapResult(
        xyz[keep],
        intensity[keep],
        seen[keep],
        fused.used,
        source,
        frames,
        skipped,
        stats,
        fused.first_cloud,
        fused.rays,
        fused.tsdf,
        weight=weight[keep],
    )
