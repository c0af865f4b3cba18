"""EuRoC MAV (ASL layout): ``mav0/cam0`` (left) and ``mav0/cam1`` (right), each ``data.csv`` +
``data/<t_ns>.png`` + Kalibr ``sensor.yaml`` (pinhole, radial-tangential, ``T_BS``);
``imu0/data.csv`` (200 Hz, body frame); ground truth in ``state_groundtruth*/`` or
``state_groundtruth_estimate0/``.

The frames are **not** rectified: the reader rectifies each pair as it is read (the rectify stage)
and reports poses of the *rectified* left camera. Ground-truth rows hold the left camera's pose
(``state_groundtruth_left_cam``) or the body's (the original ``state_groundtruth_estimate0``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hawkstereo.errors import HawkStereoError
from hawkstereo.sequences.base import (
    StereoSequence,
    read_imu_or_reason,
    read_numeric_csv,
    read_poses_csv,
    read_time_offset,
)


def _mav0(root: Path) -> Path:
    return root / "mav0" if (root / "mav0").is_dir() else root


def is_euroc(root: Path) -> bool:
    mav = _mav0(Path(root))
    return (mav / "cam0" / "sensor.yaml").is_file() and (mav / "cam1" / "sensor.yaml").is_file()


def _frames(cam: Path) -> tuple[np.ndarray, list[Path]]:
    table = read_numeric_csv(cam / "data.csv", 1)
    times = table[:, 0].astype(np.int64)
    return times, [cam / "data" / f"{t}.png" for t in times]


def _truth(mav: Path, times: np.ndarray, T_cam_rect: np.ndarray, T_body_cam0: np.ndarray | None):
    from hawkstereo.transforms import interpolate_poses

    for folder, frame in (("state_groundtruth_left_cam", "camera"), ("state_groundtruth_estimate0", "body")):
        files = sorted((mav / folder).glob("*.txt")) + sorted((mav / folder).glob("*.csv"))
        if not files:
            continue
        t, poses = read_poses_csv(files[0])
        if frame == "body":
            if T_body_cam0 is None:
                continue
            poses = poses @ T_body_cam0
        # 100 ms gaps at most: the ground truth runs at 20-200 Hz
        return interpolate_poses(t, poses @ T_cam_rect, times, max_gap_ns=0.1e9), f"ground truth ({folder})"
    return None, None


def read_euroc(root: Path) -> StereoSequence:
    from hawkstereo.rectify import load_kalibr_pair, make_rectifier, rectify_pair
    from hawkstereo.transforms import make_pose

    root = Path(root)
    mav = _mav0(root)
    raw = load_kalibr_pair(mav / "cam0" / "sensor.yaml", mav / "cam1" / "sensor.yaml")
    rectifier = make_rectifier(raw)
    t_left, lefts = _frames(mav / "cam0")
    t_right, rights = _frames(mav / "cam1")
    # pair by timestamp: the cameras are hardware-synchronised, so equal stamps (within 1 ms)
    j = np.clip(np.searchsorted(t_right, t_left), 0, len(t_right) - 1)
    j = np.where((j > 0) & (np.abs(t_right[j - 1] - t_left) < np.abs(t_right[j] - t_left)), j - 1, j)
    paired = np.abs(t_right[j] - t_left) <= 1_000_000
    if not paired.any():
        raise HawkStereoError(f"{mav}: no cam0 frame has a cam1 frame within 1 ms")
    t_left = t_left[paired]
    lefts = [p for p, ok in zip(lefts, paired) if ok]
    rights = [rights[k] for k in j[paired]]
    T_cam_rect = make_pose(rectifier.R_left.T, np.zeros(3))  # original-left-from-rectified-left
    T_body_rect = rectifier.T_body_rect_left
    if T_body_rect is None:
        raise HawkStereoError(f"{mav / 'cam0' / 'sensor.yaml'} has no T_BS; the camera's place on the body is needed")
    truth, source = _truth(mav, t_left, T_cam_rect, raw.T_body_left)
    imu_csv = mav / "imu0" / "data.csv"
    notes = [] if paired.all() else [f"{int((~paired).sum())} cam0 frames without a cam1 frame were left out"]
    imu, refused = read_imu_or_reason(imu_csv) if imu_csv.is_file() else (None, None)
    return StereoSequence(
        name=root.name,
        root=root,
        layout="euroc",
        calib=rectifier.calib,
        times_ns=t_left,
        left_paths=lefts,
        right_paths=rights,
        T_body_camera=T_body_rect,
        truth_poses=truth,
        truth_source=source,
        imu=imu,
        transform=lambda left, right: rectify_pair(rectifier, left, right),
        notes=notes + ([refused] if refused else []),
        imu_time_offset_ns=read_time_offset(root),  # a Kalibr camchain beside the recording, if any
        imu_refused=refused,
    )
