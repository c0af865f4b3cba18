"""``hawkstereo calibrate``: a stereo rig from chessboard or ChArUco pairs, all by OpenCV.

Corners (findChessboardCorners + cornerSubPix, or cv2.aruco.CharucoDetector for a ChArUco board) ->
calibrateCamera per view -> stereoCalibrate with the intrinsics fixed (the per-view fits are better
conditioned than a joint one on few pairs) -> stereoRectify. A ChArUco board may be partly hidden:
each view's fit uses every corner it saw, the stereo fit only the corner ids both views of a pair saw.
The YAML it writes is what `rectify.load_opencv_stereo_yaml` (raw images, --rectify)
and `calib_formats.load_calibration` (rectified images, via P1/P2) read.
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


def parse_charuco(text: str) -> tuple[int, int]:
    cols, sep, rows = str(text).lower().partition("x")
    if not (sep and cols.isdigit() and rows.isdigit() and int(cols) >= 2 and int(rows) >= 2):
        raise HawkStereoError(f"--charuco '{text}': expected the board's SQUARES as COLSxROWS, e.g. 7x5")
    return int(cols), int(rows)


def aruco_dictionary(name: str):
    key = str(name).strip().upper()
    key = key if key.startswith("DICT_") else f"DICT_{key}"
    if not hasattr(cv2, "aruco") or not isinstance(getattr(cv2.aruco, key, None), int):
        known = sorted(n for n in dir(getattr(cv2, "aruco", None)) if n.startswith("DICT_") and n.upper() == n)
        raise HawkStereoError(
            f"--dictionary '{name}': not an OpenCV ArUco dictionary; use one of "
            f"{', '.join(known) or 'DICT_5X5_100 (needs opencv-contrib-python)'}"
        )
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, key))


def make_charuco_board(squares: tuple[int, int], square_m: float, marker_m: float, dictionary: str = "DICT_5X5_100"):
    """cv2.aruco.CharucoBoard, squares (COLS, ROWS), sides in metres; one-line errors for bad values."""
    if not square_m > 0:
        raise HawkStereoError(f"--square must be a positive length in metres, got {square_m}")
    if not 0 < marker_m < square_m:
        raise HawkStereoError(
            f"--marker {marker_m}: the marker side must be positive and smaller than "
            f"--square {square_m} (both in metres)"
        )
    dic = aruco_dictionary(dictionary)
    try:
        return cv2.aruco.CharucoBoard(tuple(squares), float(square_m), float(marker_m), dic)
    except cv2.error:
        raise HawkStereoError(
            f"--dictionary {dictionary} has too few markers for a {squares[0]}x{squares[1]} "
            "ChArUco board; pick a larger one (e.g. DICT_5X5_250)"
        ) from None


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


def find_charuco(image: np.ndarray, detector, board):
    """(object points Nx1x3, image points Nx1x2, corner ids N) of the ChArUco corners seen, or None."""
    corners, ids, _marker_corners, _marker_ids = detector.detectBoard(image)
    if ids is None or len(ids) < MIN_CHARUCO_CORNERS:
        return None
    objects, points = board.matchImagePoints(corners, ids)
    return objects.astype(np.float32), points.astype(np.float32), ids.ravel().astype(int)


MIN_CHARUCO_CORNERS = 6  # per view and shared by both views of a pair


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
    size_px: tuple[int, int]  # (width, height) of the images
    rms_left_px: float  # reprojection RMS of each view's fit and of the stereo fit
    rms_right_px: float
    rms_stereo_px: float
    vertical_error_px: float  # median |dy| of matching corners after rectification
    pairs_used: list[str]
    pairs_skipped: list[str]

    def report(self) -> dict:
        return {
            "rms_stereo_px": self.rms_stereo_px,
            "rms_left_px": self.rms_left_px,
            "rms_right_px": self.rms_right_px,
            "vertical_error_px": self.vertical_error_px,
            "baseline_m": float(np.linalg.norm(self.T)),
            "pairs_used": len(self.pairs_used),
            "pairs_skipped": self.pairs_skipped,
        }


def _check_pairs(left_paths, right_paths, square_m):
    if len(left_paths) != len(right_paths):
        raise HawkStereoError(
            f"{len(left_paths)} left and {len(right_paths)} right images; the globs must "
            "list the pairs in the same order"
        )
    if not square_m > 0:
        raise HawkStereoError(f"--square must be a positive length in metres, got {square_m}")


def _read_pairs(left_paths, right_paths):
    from hawkstereo.imageio import read_grey

    size = None
    for lp, rp in zip(left_paths, right_paths):
        left, right = read_grey(lp), read_grey(rp)
        if left.shape != right.shape or (size and size != left.shape[::-1]):
            raise HawkStereoError(f"{lp} and {rp}: every image must have one size ({left.shape} vs {right.shape})")
        size = left.shape[::-1]
        yield lp, rp, left, right


def calibrate_stereo(left_paths, right_paths, board=(9, 6), square_m=0.025) -> StereoRig:
    _check_pairs(left_paths, right_paths, square_m)
    grid = np.zeros((board[0] * board[1], 3), np.float32)
    grid[:, :2] = np.mgrid[0 : board[0], 0 : board[1]].T.reshape(-1, 2) * square_m
    objects, lefts, rights, used, skipped, size = [], [], [], [], [], None
    for lp, rp, left, right in _read_pairs(left_paths, right_paths):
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
        raise HawkStereoError(
            f"the {board[0]}x{board[1]} board was found in both views of {len(used)} pairs; "
            "at least 3 are needed (is --board the count of INNER corners?)"
        )
    return _solve((objects, lefts), (objects, rights), (objects, lefts, rights), size, used, skipped)


def calibrate_stereo_charuco(
    left_paths, right_paths, squares=(7, 5), square_m=0.04, marker_m=0.03, dictionary="DICT_5X5_100"
) -> StereoRig:
    """ChArUco pairs: per-view fits on every corner each view saw, the stereo fit on the shared ids."""
    _check_pairs(left_paths, right_paths, square_m)
    board = make_charuco_board(squares, square_m, marker_m, dictionary)
    detector = cv2.aruco.CharucoDetector(board)
    mono = {"left": ([], []), "right": ([], [])}
    objects, lefts, rights, used, skipped, size = [], [], [], [], [], None
    for lp, rp, left, right in _read_pairs(left_paths, right_paths):
        size = left.shape[::-1]
        found = {"left": find_charuco(left, detector, board), "right": find_charuco(right, detector, board)}
        for side, hit in found.items():
            if hit is not None:
                mono[side][0].append(hit[0])
                mono[side][1].append(hit[1])
        name = f"{lp.name}/{rp.name}"
        missing = [side for side, hit in found.items() if hit is None]
        if missing:
            skipped.append(
                f"{name}: fewer than {MIN_CHARUCO_CORNERS} ChArUco corners in the {' and '.join(missing)} "
                f"view{'s' if len(missing) == 2 else ''}"
            )
            continue
        (ol, il, idl), (_or, ir, idr) = found["left"], found["right"]
        common, kl, kr = np.intersect1d(idl, idr, assume_unique=True, return_indices=True)
        if len(common) < MIN_CHARUCO_CORNERS:
            skipped.append(
                f"{name}: only {len(common)} ChArUco corners seen in both views (at least {MIN_CHARUCO_CORNERS} needed)"
            )
            continue
        objects.append(ol[kl])
        lefts.append(il[kl])
        rights.append(ir[kr])
        used.append(name)
    label = f"{squares[0]}x{squares[1]} ChArUco board ({dictionary})"
    for side, (objs, _) in mono.items():
        if len(objs) < 3:
            folder = (left_paths if side == "left" else right_paths)[0].parent
            raise HawkStereoError(
                f"the {label} was found in {len(objs)} {side} images in {folder}; at least 3 "
                "are needed (check --charuco SQUARES, --dictionary and --marker)"
            )
    if len(used) < 3:
        raise HawkStereoError(
            f"the {label} was found in both views of {len(used)} pairs (with at least "
            f"{MIN_CHARUCO_CORNERS} shared corners); at least 3 are needed"
        )
    return _solve(mono["left"], mono["right"], (objects, lefts, rights), size, used, skipped)


def _solve(mono_left, mono_right, stereo, size, used, skipped) -> StereoRig:
    rms1, K1, D1, *_ = cv2.calibrateCamera(*mono_left, size, None, None)
    rms2, K2, D2, *_ = cv2.calibrateCamera(*mono_right, size, None, None)
    objects, lefts, rights = stereo
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-6)
    rms, K1, D1, K2, D2, R, T, _E, _F = cv2.stereoCalibrate(
        objects, lefts, rights, K1, D1, K2, D2, size, criteria=criteria, flags=cv2.CALIB_FIX_INTRINSIC
    )
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(K1, D1, K2, D2, size, R, T, flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    dy = [
        cv2.undistortPoints(cl, K1, D1, R=R1, P=P1)[:, 0, 1] - cv2.undistortPoints(cr, K2, D2, R=R2, P=P2)[:, 0, 1]
        for cl, cr in zip(lefts, rights)
    ]
    return StereoRig(
        K1,
        D1,
        K2,
        D2,
        R,
        T.ravel(),
        R1,
        R2,
        P1,
        P2,
        Q,
        tuple(size),
        float(rms1),
        float(rms2),
        float(rms),
        float(np.median(np.abs(np.concatenate(dy)))),
        used,
        skipped,
    )


def write_rig_yaml(rig: StereoRig, path: Path, board, square_m: float, description: str | None = None) -> None:
    """OpenCV FileStorage YAML, written beside ``path`` and renamed (no half-written calibration)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix or ".yaml")
    os.close(fd)
    try:
        fs = cv2.FileStorage(tmp, cv2.FILE_STORAGE_WRITE)
        fs.write("image_width", rig.size_px[0])
        fs.write("image_height", rig.size_px[1])
        for name in ("K1", "D1", "K2", "D2", "R", "T", "R1", "R2", "P1", "P2", "Q"):
            value = getattr(rig, name)
            fs.write(name, value.reshape(3, 1) if name == "T" else value)
        fs.write("rms_stereo_px", rig.rms_stereo_px)
        fs.write("vertical_error_px", rig.vertical_error_px)
        fs.write("board", description or f"{board[0]}x{board[1]} inner corners, square {square_m} m (T is in metres)")
        fs.release()
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


@click.command("calibrate")
@click.argument("left_glob")
@click.argument("right_glob")
@click.option("--board", default="9x6", show_default=True, help="chessboard inner corners COLSxROWS")
@click.option(
    "--charuco",
    default=None,
    metavar="COLSxROWS",
    help="a ChArUco board instead, its SQUARES COLSxROWS (with --square, --marker, --dictionary)",
)
@click.option("--square", "square_m", type=float, default=0.025, show_default=True, help="square side in metres")
@click.option(
    "--marker", "marker_m", type=float, default=None, help="ChArUco marker side in metres [default: 0.75 x --square]"
)
@click.option("--dictionary", default="DICT_5X5_100", show_default=True, help="ChArUco ArUco dictionary")
@click.option("--out", "out_path", type=click.Path(path_type=Path), default=Path("calib.yaml"), show_default=True)
@click.pass_context
def calibrate_command(ctx, left_glob, right_glob, board, charuco, square_m, marker_m, dictionary, out_path):
    """Stereo calibration from chessboard or ChArUco pairs ('left*.jpg' 'right*.jpg'); writes an OpenCV YAML."""
    import json

    from hawkstereo.imageio import atomic_write_text
    from hawkstereo.outputs import check_replaceable_file

    # before the work: replace only a calibration (and report) this command wrote (issue 20)
    check_replaceable_file(out_path, b"rms_stereo_px", "--out")
    check_replaceable_file(out_path.with_suffix(".report.json"), b'"rms_stereo_px"', "the report")
    explicit = {
        name
        for name in ("board", "marker_m", "dictionary")
        if ctx.get_parameter_source(name) is not click.core.ParameterSource.DEFAULT
    }
    if charuco is None:
        if explicit & {"marker_m", "dictionary"}:
            raise HawkStereoError(
                "--marker and --dictionary describe a ChArUco board; add --charuco COLSxROWS (its squares) or drop them"
            )
        board = parse_board(board)
        rig = calibrate_stereo(_images(left_glob), _images(right_glob), board, square_m)
        description = None
    else:
        if "board" in explicit:
            raise HawkStereoError(
                "--board (chessboard inner corners) and --charuco (ChArUco squares) exclude each other; give one"
            )
        board = parse_charuco(charuco)
        marker_m = 0.75 * square_m if marker_m is None else marker_m
        make_charuco_board(board, square_m, marker_m, dictionary)  # bad values fail before any image is read
        rig = calibrate_stereo_charuco(_images(left_glob), _images(right_glob), board, square_m, marker_m, dictionary)
        description = (
            f"{board[0]}x{board[1]} ChArUco squares, square {square_m} m, marker {marker_m} m, "
            f"{dictionary} (T is in metres)"
        )
    write_rig_yaml(rig, out_path, board, square_m, description)
    atomic_write_text(out_path.with_suffix(".report.json"), json.dumps(rig.report(), indent=2) + "\n")
    for line in rig.pairs_skipped:
        click.echo(f"hawkstereo: skipped {line}", err=True)
    click.echo(
        f"{out_path}: {len(rig.pairs_used)} pairs, RMS {rig.rms_stereo_px:.3f} px (left {rig.rms_left_px:.3f}, "
        f"right {rig.rms_right_px:.3f}), rectified vertical error {rig.vertical_error_px:.3f} px (median |dy|), "
        f"baseline {np.linalg.norm(rig.T):.4f} m"
    )
