"""Everything `hawkstereo map` writes for one map, and the numbers in map.json."""

from __future__ import annotations

import math
import resource
from pathlib import Path

import numpy as np

from hawkstereo.imageio import write_json
from hawkstereo.mapping import evaluate
from hawkstereo.mapping.build import MapResult
from hawkstereo.mapping.export import render_views, write_las, write_open3d_cloud, write_rerun, write_trajectory
from hawkstereo.sequences.base import StereoSequence


def process_memory_mb(field: str) -> float | None:
    """A memory figure of this process from Linux's /proc/self/status (``VmHWM`` peak, ``VmRSS`` now), MB;
    None where there is no such file."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(f"{field}:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def peak_memory_mb() -> float:
    """Peak resident memory of this process so far. Linux's VmHWM, not ru_maxrss: a child's
    ru_maxrss includes the memory of the parent it was forked from (a benchmark's 2 GB)."""
    peak = process_memory_mb("VmHWM")
    return peak if peak is not None else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def map_warnings(result: MapResult) -> list[dict]:
    """The pipeline's warnings of every frame (named by frame), and why a map is empty when it is: a
    map of 0 points used to say nothing (issue 20, class 3)."""
    from hawkstereo.warnlog import frame_warnings

    found = result.stats.get("rectification_warnings", []) + result.stats.get("pose_warnings", [])
    found += frame_warnings(result.frames, key="frame")
    if len(result.xyz):
        return found
    frames = result.frames
    gate = result.stats.get("config", {}).get("map", {}).get("gate", {})
    if all(f["density"] == 0 for f in frames):
        reason = "no frame got a disparity (the frames' warnings say why)"
    elif all(f["points"] == 0 for f in frames):
        reason = (
            f"every point was dropped by the depth-precision gate: --max-relative-sigma "
            f"{gate.get('max_relative_sigma', '?')} at --sigma-d {gate.get('sigma_d_px', '?')} px keeps depths up to "
            f"{frames[0]['max_range_m']:.3g} m for this rig (or --max-depth); raise --max-relative-sigma"
        )
    else:
        reason = (
            f"no voxel was seen by --min-frames {result.stats.get('min_frames')} frames, or every one was an "
            "outlier; lower --min-frames or check the poses"
        )
    return found + [{"check": "empty-map", "message": f"the map has 0 points: {reason}"}]


def map_summary(
    seq: StereoSequence, result: MapResult, *, trunks: bool = False, truth_xyz=None, common_range_m: float | None = None
) -> tuple[dict, list]:
    """map.json's content; also the trunks found (when asked)."""
    used = [f["frame"] for f in result.frames]
    poses = result.poses[used]
    c = seq.calib
    width = c.width or 0
    nominal = math.degrees(2 * math.atan((width / 2) / c.fx)) if width else float("nan")
    centre = poses[0, :3, 3]
    up = evaluate.world_up(seq, result.pose_source)  # the world of the poses used (ICP alone: camera 0's)
    summary = {
        "sequence": seq.describe(),
        "pose_source": result.pose_source,
        "frames_used": len(used),
        "frames_skipped": result.skipped,
        "points_in_map": int(len(result.xyz)),
        "points_per_frame": {
            "median": float(np.median([f["points"] for f in result.frames])),
            "per_frame": [f["points"] for f in result.frames],
        },
        "hfov_deg": {
            "frame_nominal": nominal,
            "frame_measured": evaluate.horizontal_fov_deg(result.first_cloud_world, centre, up=up),
            "map_measured": evaluate.horizontal_fov_deg(result.xyz, centre, up=up),
        },
        "timings_s": {
            "total": result.stats["time_s"],
            "pipeline_per_frame_median": float(np.median([f["pipeline_s"] for f in result.frames])),
            "fuse_per_frame_median": float(np.median([f["fuse_s"] for f in result.frames])),
        },
        "peak_memory_mb": peak_memory_mb(),
        **{k: v for k, v in result.stats.items() if k != "time_s"},
        "frames": result.frames,
    }
    summary["hfov_deg"]["gain"] = summary["hfov_deg"]["map_measured"] - summary["hfov_deg"]["frame_measured"]
    summary["warnings"] = map_warnings(result)
    if len(result.xyz):  # how far the map reaches from the path (floaters show here)
        from scipy.spatial import cKDTree

        reach, _ = cKDTree(poses[:, :3, 3]).query(result.xyz)
        summary["distance_to_path_m"] = {
            "median": float(np.median(reach)),
            "max": float(reach.max()),
            "points_beyond_10m": int((reach > 10).sum()),
        }
    if seq.truth_poses is not None and not result.pose_source == "gt":
        summary["pose_error"] = evaluate.pose_errors(seq.times_ns[used], seq.truth_poses[used], poses)
    if truth_xyz is not None and len(result.xyz):
        summary["surface_distance"] = evaluate.surface_distance(result.xyz, truth_xyz)
        if common_range_m:  # methods with a longer reach add far, noisier points: compare on a common range too
            near = evaluate.within_range(result.xyz, poses[:, :3, 3], common_range_m)
            summary["surface_distance_common"] = {
                "range_m": common_range_m,
                **evaluate.surface_distance(result.xyz[near], truth_xyz),
            }
    found = []
    if trunks:
        found, summary["trunks"] = find_and_score_trunks(seq, result, centre, truth_xyz)
        summary["rows"] = rows_and_score(seq, result, found, truth_xyz)
    return summary, found


def find_and_score_trunks(seq, result: MapResult, centre, truth_xyz):
    """Trunks over the ground of each neighbourhood (`occupancy.LocalGround`), scored against truth if any. A
    detection that fails costs only the trunks: the map is written and ``error`` says why."""
    from hawkstereo.errors import HawkStereoError
    from hawkstereo.mapping.occupancy import LocalGround
    from hawkstereo.mapping.trunks import detect_trunks, score_trunks

    used = [f["frame"] for f in result.frames]
    try:
        ground = LocalGround(result.xyz)
        found = detect_trunks(
            result.xyz,
            viewpoints=result.poses[used, :3, 3],
            local_ground=ground,
            frames=result.n_frames,
            weights=result.weight,
        )
    except HawkStereoError as exc:
        return [], {"found": 0, "error": f"trunk detection failed, the map is written without trunks: {exc}"}
    info = {"found": len(found), "ground": "per 1 m tile (the ground layer's densest height, capped by the 3x3 median)"}
    if seq.trunks_path is not None:
        truth, _, visible = _truth_trunks(seq, truth_xyz)
        path = result.poses[used, :2, 3]
        origin = (float(centre[0]), float(centre[1]))
        info["score"] = score_trunks(found, truth, origin_xy=origin, visible=visible, path_xy=path)
    return found, info


def _truth_trunks(seq, truth_xyz):
    """The sequence's true trunks: the records, their (x, y, z_base, radius) table, and which the truth depth saw."""
    from hawkstereo.mapping.trunks import read_trunks_csv

    truth = read_trunks_csv(seq.trunks_path)
    table = np.column_stack([truth.x, truth.y, truth.z_base, truth.radius]) if hasattr(truth, "x") else truth
    return truth, table, evaluate.trunks_seen(table, truth_xyz) if truth_xyz is not None else None


def rows_and_score(seq, result: MapResult, found, truth_xyz) -> dict:
    """map.json's ``rows`` (`rows.py`), scored against the rows of the true trunks if any."""
    from hawkstereo.mapping.rows import analyse, rows_summary, score_rows

    result.rows = layout, trees = analyse(found, result.xyz)  # kept for write_map_outputs' rows.csv/trees.json
    info = rows_summary(layout, trees)
    if seq.trunks_path is not None:
        _, table, visible = _truth_trunks(seq, truth_xyz)
        info["score"] = score_rows(layout, table[:, :2], visible)
    return info


def write_map_outputs(
    out: Path, seq: StereoSequence, result: MapResult, summary: dict, found, *, rerun_path: Path | None = None
) -> list[str]:
    """map.ply, map.pcd, map.las, trajectory.csv, trunks.csv, PNG views (and .rrd) into ``out``."""

    from hawkstereo.mapping import geo

    files = []
    origin, summary["georeference"] = geo.georeference(seq)  # GNSS: map.las in UTM, trunks.geojson
    if len(result.xyz):
        write_open3d_cloud(out / "map.ply", result.xyz, result.intensity)
        write_open3d_cloud(out / "map.pcd", result.xyz, result.intensity)
        las_xyz, crs = geo.las_frame(origin, result.xyz)
        write_las(out / "map.las", las_xyz, result.intensity, result.n_frames, crs=crs)
        files += ["map.ply", "map.pcd", "map.las"]
    used = [f["frame"] for f in result.frames]
    icp = {}
    if any("icp" in f for f in result.frames):
        icp = {
            "icp_accepted": [int(f.get("icp", {}).get("accepted", False)) for f in result.frames],
            "icp_fitness": [f"{f.get('icp', {}).get('fitness', float('nan')):.3f}" for f in result.frames],
        }
    write_trajectory(out / "trajectory.csv", seq.times_ns[used], result.poses[used], {"frame": used, **icp})
    files.append("trajectory.csv")
    if "trunks" in summary:  # asked for: written even when none were found (the header alone)
        from hawkstereo.mapping.trunks import write_trunks_csv

        write_trunks_csv(out / "trunks.csv", found)
        files.append("trunks.csv")
        if origin is not None:
            geo.write_geojson(out / "trunks.geojson", origin, found)
            files.append("trunks.geojson")
    if "rows" in summary:  # beside trunks.csv, headers even when empty (rows.py)
        from hawkstereo.mapping.rows import write_rows

        write_rows(out, found, *result.rows)  # map_summary's analysis
        files += ["rows.csv", "trees.json"]
    files += render_views(out, result.xyz, result.poses[used, :3, 3], found, seq.name)
    from hawkstereo.mapping.occupancy import occupancy_outputs

    written, summary["occupancy"], grid = occupancy_outputs(out, seq, result)
    files += written
    from hawkstereo.mapping.ros_export import write_ros2_bag

    bag = write_ros2_bag(
        out / "map_ros2", seq.times_ns[used], result.poses[used], seq.T_body_camera, result.xyz, result.intensity, grid
    )
    files.append(str(bag.relative_to(out)))
    if result.tsdf is not None:
        summary["mesh_triangles"] = result.tsdf.write(out / "map_mesh.ply")
        files += ["map_mesh.ply"] if summary["mesh_triangles"] else []
    if rerun_path is not None:
        write_rerun(rerun_path, result.xyz, result.intensity, result.poses[used, :3, 3], result.frames)
    summary["files"] = files + ["map.json"]
    write_json(out / "map.json", summary, indent=1)
    return summary["files"]
