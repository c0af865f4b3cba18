"""``hawkstereo calibrate``: a stereo rig from chessboard pairs, all by OpenCV.

Corners (findChessboardCorners + cornerSubPix) -> calibrateCamera per view -> stereoCalibrate with
the intrinsics fixed (the per-view fits are better conditioned than a joint one on few pairs) ->
stereoRectify. The YAML it writes is what `rectify.load_opencv_stereo_yaml` (raw images, --rectify)
and `calib.load_calibration` (rectified images, via P1/P2) read.
"""

from __future__ import annotations

import glob
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import click
import cv2
import numpy as np

from hawkstereo.errors import HawkStereoError

SUBPIX = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)


def parse_board(text: str) -> tuple[int, int]:
    cols, sep, rows = str(text).lower().partition("x")
    if not (sep and cols.isdigit() and rows.isdigit() and int(cols) >= 2 and int(rows) >= 2):
        raise HawkStereoError(f"--board '{text}': expected inner corners as COLSxROWS, e.g. 9x6")
    return int(cols), int(rows)


def _images(pattern: str) -> list[Path]:
    from hawkstereo.imageio import natural_key

    paths = sorted(glob.glob(os.path.expanduser(pattern)), key=natural_key)
    if not paths:
        raise HawkStereoError(f"no image matches '{pattern}'; quote the glob so the shell does not expand it")
    return [Path(p) for p in paths]


def find_corners(image: np.ndarray, board: tuple[int, int]) -> np.ndarray | None:
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(image, board, flags=flags)
    if not found:
        return None
    return cv2.cornerSubPix(image, corners, (11, 11), (-1, -1), SUBPIX)


@dataclass
class StereoRig:
    K1: np.ndarray
    D1: np.ndarray
    K2: np.ndarray
    D2: np.ndarray
    R: np.ndarray
    T: np.ndarray
    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    Q: np.ndarray
    size: tuple[int, int]
    rms_left: float
    rms_right: float
    rms_stereo: float
    vertical_error_px: float  # median |dy| of matching corners after rectification
    pairs_used: list[str]
    pairs_skipped: list[str]

    def report(self) -> dict:
        return {"rms_stereo_px": self.rms_stereo, "rms_left_px": self.rms_left, "rms_right_px": self.rms_right,
                "vertical_error_px": self.vertical_error_px, "baseline_m": float(np.linalg.norm(self.T)),
                "pairs_used": len(self.pairs_used), "pairs_skipped": self.pairs_skipped}


def calibrate_stereo(left_paths, right_paths, board=(9, 6), square_m=0.025) -> StereoRig:
    from hawkstereo.imageio import read_grey

    if len(left_paths) != len(right_paths):
        raise HawkStereoError(f"{len(left_paths)} left and {len(right_paths)} right images; the globs must "
                              "list the pairs in the same order")
    if not square_m > 0:
        raise HawkStereoError(f"--square must be a positive length in metres, got {square_m}")
    grid = np.zeros((board[0] * board[1], 3), np.float32)
    grid[:, :2] = np.mgrid[0: board[0], 0: board[1]].T.reshape(-1, 2) * square_m
    objects, lefts, rights, used, skipped, size = [], [], [], [], [], None
    for lp, rp in zip(left_paths, right_paths):
        left, right = read_grey(lp), read_grey(rp)
        if left.shape != right.shape or (size and size != left.shape[::-1]):
            raise HawkStereoError(f"{lp} and {rp}: every image must have one size ({left.shape} vs {right.shape})")
        size = left.shape[::-1]
        cl, cr = find_corners(left, board), find_corners(right, board)
        if cl is None or cr is None:
            skipped.append(f"{lp.name}/{rp.name}: board not found in the {'left' if cl is None else 'right'} view")
            continue
        objects.append(grid)
        lefts.append(cl)
        rights.append(cr)
        used.append(f"{lp.name}/{rp.name}")
    if len(used) < 3:
        raise HawkStereoError(f"the {board[0]}x{board[1]} board was found in both views of {len(used)} pairs; "
                              "at least 3 are needed (is --board the count of INNER corners?)")
    rms1, K1, D1, *_ = cv2.calibrateCamera(objects, lefts, size, None, None)
    rms2, K2, D2, *_ = cv2.calibrateCamera(objects, rights, size, None, None)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-6)
    rms, K1, D1, K2, D2, R, T, _E, _F = cv2.stereoCalibrate(
        objects, lefts, rights, K1, D1, K2, D2, size, criteria=criteria, flags=cv2.CALIB_FIX_INTRINSIC)
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(K1, D1, K2, D2, size, R, T, flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    dy = [cv2.undistortPoints(cl, K1, D1, R=R1, P=P1)[:, 0, 1] - cv2.undistortPoints(cr, K2, D2, R=R2, P=P2)[:, 0, 1]
          for cl, cr in zip(lefts, rights)]
    return StereoRig(K1, D1, K2, D2, R, T.ravel(), R1, R2, P1, P2, Q, tuple(size), float(rms1), float(rms2),
                     float(rms), float(np.median(np.abs(np.concatenate(dy)))), used, skipped)


def write_rig_yaml(rig: StereoRig, path: Path, board, square_m: float) -> None:
    """OpenCV FileStorage YAML, written beside ``path`` and renamed (no half-written calibration)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix or ".yaml")
    os.close(fd)
    try:
        fs = cv2.FileStorage(tmp, cv2.FILE_STORAGE_WRITE)
        fs.write("image_width", rig.size[0])
        fs.write("image_height", rig.size[1])
        for name in ("K1", "D1", "K2", "D2", "R", "T", "R1", "R2", "P1", "P2", "Q"):
            value = getattr(rig, name)
            fs.write(name, value.reshape(3, 1) if name == "T" else value)
        fs.write("rms_stereo_px", rig.rms_stereo)
        fs.write("vertical_error_px", rig.vertical_error_px)
        fs.write("board", f"{board[0]}x{board[1]} inner corners, square {square_m} m (T is in metres)")
        fs.release()
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


@click.command("calibrate")
@click.argument("left_glob")
@click.argument("right_glob")
@click.option("--board", default="9x6", show_default=True, help="inner corners COLSxROWS")
@click.option("--square", "square_m", type=float, default=0.025, show_default=True, help="square side in metres")
@click.option("--out", "out_path", type=click.Path(path_type=Path), default=Path("calib.yaml"), show_default=True)
def calibrate_command(left_glob, right_glob, board, square_m, out_path):
    """Stereo calibration from chessboard pairs ('left*.jpg' 'right*.jpg'); writes an OpenCV YAML."""
    import json

    from hawkstereo.imageio import atomic_write_text

    board = parse_board(board)
    rig = calibrate_stereo(_images(left_glob), _images(right_glob), board, square_m)
    write_rig_yaml(rig, out_path, board, square_m)
    atomic_write_text(out_path.with_suffix(".report.json"), json.dumps(rig.report(), indent=2) + "\n")
    for line in rig.pairs_skipped:
        click.echo(f"hawkstereo: skipped {line}", err=True)
    click.echo(f"{out_path}: {len(rig.pairs_used)} pairs, RMS {rig.rms_stereo:.3f} px (left {rig.rms_left:.3f}, "
               f"right {rig.rms_right:.3f}), rectified vertical error {rig.vertical_error_px:.3f} px (median |dy|), "
               f"baseline {np.linalg.norm(rig.T):.4f} m")
