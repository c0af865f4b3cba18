"""The project's own sequence folder: what `hawkstereo synth sequence` writes, and the format for
users' own recordings.

    left/NAME.png, right/NAME.png   rectified grey (or colour) frames, paired by file name
    calib.txt | calib.json          any calibration `hawkstereo depth --calib` reads (rectified)
    poses.csv   (optional)          t_ns,px,py,pz,qw,qx,qy,qz: world-from-left-camera, OpenCV axes
    imu.csv     (optional)          t_ns,gx,gy,gz,ax,ay,az: body frame (x forward, y left, z up)
    times.csv   (optional)          t_ns per frame, in frame order
    sequence.json (optional)        {"T_body_camera": 4x4, "frame_times_s": [...], "timeshift_cam_imu": s,
                                     "geo_origin": {"lat_deg", "lon_deg", "alt_m", "axes": "enu"|"utm"}}
    *camchain*.yaml (optional)      a Kalibr camchain: cam0's timeshift_cam_imu (IMU time = camera time + it)
    trunks.csv, depth/NAME.npy      truth of synthetic sequences (optional)

Frame times, first found: times.csv; poses.csv when it has one row per frame; sequence.json's
``frame_times_s``; file names that are integer nanoseconds (EuRoC style, 10+ digits). Without a
``T_body_camera`` the camera looks forward, level, at the body origin.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hawkstereo.errors import HawkStereoError
from hawkstereo.fields import numbers_array, read_json, times_ns
from hawkstereo.sequences.base import (
    GeoOrigin,
    StereoSequence,
    paired_paths,
    read_imu_or_reason,
    read_numeric_csv,
    read_poses_csv,
    read_time_offset,
)

CALIB_NAMES = ("calib.txt", "calib.json", "calibration.json", "calib.yaml")


def is_folder_sequence(root: Path) -> bool:
    return (root / "left").is_dir() and (root / "right").is_dir() and _calib_path(root) is not None


def _calib_path(root: Path) -> Path | None:
    return next((root / n for n in CALIB_NAMES if (root / n).is_file()), None)


def _frame_times(root: Path, lefts: list[Path], info: dict, pose_times: np.ndarray | None) -> np.ndarray:
    n = len(lefts)
    if (root / "times.csv").is_file():
        times = read_numeric_csv(root / "times.csv", 1)[:, 0].astype(np.int64)
        if len(times) != n:
            raise HawkStereoError(f"{root / 'times.csv'} has {len(times)} rows for {n} frames; one row per frame")
        return times
    if pose_times is not None and len(pose_times) == n:
        return pose_times
    if "frame_times_s" in info:
        times = times_ns(info["frame_times_s"], f"{root / 'sequence.json'} field 'frame_times_s'", scale=1e9)
        if len(times) == n:
            return times
    stems = [p.stem for p in lefts]
    if all(s.isdigit() and len(s) >= 10 for s in stems):  # nanosecond stamps, as EuRoC names its frames
        return np.array([int(s) for s in stems], np.int64)
    if pose_times is None and not (root / "imu.csv").is_file():
        return np.arange(n, dtype=np.int64)  # no pose source needs times; frame order is enough
    raise HawkStereoError(f"{root}: cannot tell the frame times; add times.csv (t_ns per frame, in frame order)")


def read_folder_sequence(root: Path) -> StereoSequence:
    from hawkstereo.calib_formats import load_calibration
    from hawkstereo.transforms import body_from_camera, interpolate_poses

    root = Path(root)
    lefts, rights = paired_paths(root / "left", root / "right")
    calib = load_calibration(_calib_path(root))
    info = read_json(root / "sequence.json") if (root / "sequence.json").is_file() else {}
    T_bc = numbers_array(
        info.get("T_body_camera", body_from_camera()), f"{root / 'sequence.json'} field 'T_body_camera'", (4, 4)
    )
    pose_times = poses = None
    if (root / "poses.csv").is_file():
        pose_times, poses = read_poses_csv(root / "poses.csv")
    times = _frame_times(root, lefts, info, pose_times)
    truth = None
    if poses is not None:
        # poses may be sparser than frames (1 Hz GNSS): interpolate across gaps up to 1 s, not longer
        truth = (
            poses if np.array_equal(pose_times, times) else interpolate_poses(pose_times, poses, times, max_gap_ns=1e9)
        )
    imu, refused = read_imu_or_reason(root / "imu.csv") if (root / "imu.csv").is_file() else (None, None)
    depth_dir = root / "depth"
    depth_paths = [depth_dir / f"{p.stem}.npy" for p in lefts] if depth_dir.is_dir() else None
    synthetic = "trajectory" in info
    geo = _geo_origin(info["geo_origin"], root / "sequence.json") if "geo_origin" in info else None
    return StereoSequence(
        name=root.name,
        root=root,
        layout="hawkstereo folder",
        calib=calib,
        times_ns=times,
        left_paths=lefts,
        right_paths=rights,
        T_body_camera=T_bc,
        truth_poses=truth,
        truth_source=("synthetic truth" if synthetic else "poses.csv") if truth is not None else None,
        imu=imu,
        trunks_path=root / "trunks.csv" if (root / "trunks.csv").is_file() else None,
        depth_paths=depth_paths,
        notes=[refused] if refused else [],
        imu_time_offset_ns=read_time_offset(root, info),
        imu_refused=refused,
        geo_origin=geo,
    )


def _geo_origin(value, path: Path) -> GeoOrigin:
    """sequence.json's ``geo_origin``: where the poses' world frame lies (WGS84), and its axes."""
    if not isinstance(value, dict) or not {"lat_deg", "lon_deg", "alt_m"} <= set(value):
        raise HawkStereoError(f"{path} field 'geo_origin' must be an object with lat_deg, lon_deg, alt_m (and axes)")
    lat, lon, alt = numbers_array([value["lat_deg"], value["lon_deg"], value["alt_m"]], f"{path} field 'geo_origin'")
    try:
        return GeoOrigin(float(lat), float(lon), float(alt), value.get("axes", "enu"))
    except HawkStereoError as exc:
        raise HawkStereoError(f"{path}: {exc}") from None
