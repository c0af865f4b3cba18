"""`hawkstereo calibrate` on OpenCV's chessboard stereo pairs (shared data) and its one-line failures."""

import json

import cv2
import numpy as np
import pytest

from conftest import shared, textured
from hawkstereo.calib_formats import load_calibration
from hawkstereo.calibrate import find_charuco, make_charuco_board
from hawkstereo.cli import main
from hawkstereo.imageio import write_image
from hawkstereo.rectify import load_opencv_stereo_yaml, make_rectifier


def test_calibrate_reproduces_the_chessboard_rig(tmp_path, capsys):
    data = shared("opencv_chessboard_stereo")
    out = tmp_path / "calib.yaml"
    board = ["--board", "9x6", "--square", "0.025"]
    assert main(["calibrate", str(data / "left*.jpg"), str(data / "right*.jpg"), *board, "--out", str(out)]) == 0
    report = json.loads(out.with_suffix(".report.json").read_text())
    assert report["pairs_used"] == 13
    assert report["rms_stereo_px"] < 0.6  # OpenCV's stereo_calib sample gets about 0.45 on these pairs
    assert report["vertical_error_px"] < 0.2  # rectified rows agree
    assert "RMS" in capsys.readouterr().out
    raw = load_opencv_stereo_yaml(out)  # what --rectify reads
    assert raw.size == (640, 480) and 0.05 < np.linalg.norm(raw.T) < 0.15  # metres: 25 mm squares
    rect = load_calibration(out)  # what --calib reads for already rectified images (P1/P2)
    assert rect.baseline_m == pytest.approx(make_rectifier(raw).calib.baseline_m, rel=1e-6)


def test_calibrate_errors_are_one_line(tmp_path, capsys):
    assert (
        main(["calibrate", str(tmp_path / "none*.png"), str(tmp_path / "r*.png"), "--out", str(tmp_path / "c.yaml")])
        == 2
    )
    assert "no image matches" in capsys.readouterr().err
    for k in range(3):
        write_image(tmp_path / f"l{k}.png", textured((120, 160), k))
        write_image(tmp_path / f"r{k}.png", textured((120, 160), k + 9))
    assert (
        main(["calibrate", str(tmp_path / "l*.png"), str(tmp_path / "r*.png"), "--out", str(tmp_path / "c.yaml")]) == 2
    )
    err = capsys.readouterr().err
    assert "board was found in both views of 0 pairs" in err and err.count("\n") == 1
    assert main(["calibrate", str(tmp_path / "l*.png"), str(tmp_path / "r*.png"), "--board", "9by6"]) == 2
    assert "COLSxROWS" in capsys.readouterr().err


# --- ChArUco: a synthetic rig rendered from the board image (no shared data) ---------------------------------

CHARUCO = {"squares": (7, 5), "square": 0.04, "marker": 0.03, "dictionary": "DICT_5X5_100"}
FX, SIZE, BASELINE = 500.0, (640, 480), 0.1


def _rot(rx, ry, rz=0.0):
    import cv2

    return cv2.Rodrigues(np.radians([rx, ry, rz]).astype(np.float64))[0]


R_LR = _rot(0.5, -1.0, 0.3)  # right-from-left rotation of the synthetic rig


def _render_charuco_rig(folder, poses):
    """Warp the board into a left and a right pinhole camera (no distortion) by H = K [r1 r2 t] A, where A maps
    board-image pixels to board metres; rendered at 2x and area-averaged down so the edges are anti-aliased."""
    import cv2

    sx, sy = CHARUCO["squares"]
    board = cv2.aruco.CharucoBoard(
        (sx, sy), CHARUCO["square"], CHARUCO["marker"], cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_100)
    )
    ppm = 5000.0  # board-image pixels per metre
    width, height = round(sx * CHARUCO["square"] * ppm), round(sy * CHARUCO["square"] * ppm)
    art = board.generateImage((width, height), marginSize=0, borderBits=1)
    to_metres = np.array([[1 / ppm, 0, 0.5 / ppm], [0, 1 / ppm, 0.5 / ppm], [0, 0, 1]])  # pixel centres
    K2 = np.array([[2 * FX, 0, 2 * 319.5 + 0.5], [0, 2 * FX, 2 * 239.5 + 0.5], [0, 0, 1]])  # the 2x render
    R_lr, T_lr = R_LR, np.array([-BASELINE, 0.0, 0.0])  # x_right = R x_left + T
    centre = np.array([sx * CHARUCO["square"] / 2, sy * CHARUCO["square"] / 2, 0.0])
    for k, (rx, ry, rz, cx, cy, z) in enumerate(poses):
        R = _rot(rx, ry, rz)
        t = np.array([cx, cy, z]) - R @ centre
        for side, (Rc, tc) in {"l": (R, t), "r": (R_lr @ R, R_lr @ t + T_lr)}.items():
            H = K2 @ np.column_stack([Rc[:, 0], Rc[:, 1], tc]) @ to_metres
            big = cv2.warpPerspective(
                art,
                H,
                (2 * SIZE[0], 2 * SIZE[1]),
                flags=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=255,
            )
            cv2.imwrite(str(folder / f"{side}{k:02d}.png"), cv2.resize(big, SIZE, interpolation=cv2.INTER_AREA))


# (rx, ry, rz degrees, board centre x, y, z metres in the left camera): close enough to fill the frame's corners
# (the per-view fits need them to pin down distortion); some boards run out of one view, so the stereo step
# must use only the corner ids both views saw.
POSES = [
    (0, 0, 0, 0.05, 0.0, 0.45),
    (25, 0, 5, -0.05, -0.09, 0.45),
    (-25, 0, -5, 0.15, 0.09, 0.45),
    (0, 30, 0, -0.06, 0.09, 0.45),
    (0, -30, 10, 0.16, -0.09, 0.45),
    (20, 20, 0, 0.15, -0.08, 0.5),
    (-20, -25, -10, -0.05, 0.08, 0.5),
    (15, -20, 20, 0.05, 0.0, 0.6),
]


def test_calibrate_charuco_recovers_a_synthetic_rig(tmp_path, capsys):
    _render_charuco_rig(tmp_path, POSES)
    out = tmp_path / "rig.yaml"
    board = ["--charuco", "7x5", "--square", "0.04", "--marker", "0.03", "--dictionary", "DICT_5X5_100"]
    assert main(["calibrate", str(tmp_path / "l*.png"), str(tmp_path / "r*.png"), *board, "--out", str(out)]) == 0
    assert "baseline 0.0" in capsys.readouterr().out
    report = json.loads(out.with_suffix(".report.json").read_text())
    assert report["pairs_used"] == len(POSES)
    assert report["baseline_m"] == pytest.approx(BASELINE, rel=0.02)
    assert report["rms_stereo_px"] < 1.0
    assert report["vertical_error_px"] < 0.5
    raw = load_opencv_stereo_yaml(out)
    assert raw.size == SIZE
    board = make_charuco_board(CHARUCO["squares"], CHARUCO["square"], CHARUCO["marker"], CHARUCO["dictionary"])
    detector = cv2.aruco.CharucoDetector(board)
    ids = [find_charuco(cv2.imread(str(tmp_path / f"{side}01.png"), 0), detector, board)[2] for side in "lr"]
    assert len(ids[0]) != len(ids[1])  # pair 01 runs out of the right view: only the shared ids enter the stereo fit
    for K in (raw.K_left, raw.K_right):
        assert K[0, 0] == pytest.approx(FX, rel=0.02) and K[1, 1] == pytest.approx(FX, rel=0.02)
    # the rig's small toe-in; a pitch error trades off against the per-view fits' cy (2 px ~ 0.25 deg)
    # and rectifies away
    assert np.degrees(np.linalg.norm(cv2.Rodrigues(raw.R @ R_LR.T)[0])) < 0.5


def test_calibrate_charuco_errors_are_one_line(tmp_path, capsys):
    for k in range(3):
        write_image(tmp_path / f"l{k}.png", textured((120, 160), k))
        write_image(tmp_path / f"r{k}.png", textured((120, 160), k + 9))
    args = ["calibrate", str(tmp_path / "l*.png"), str(tmp_path / "r*.png"), "--out", str(tmp_path / "c.yaml")]
    cases = [
        (["--charuco", "7x5", "--dictionary", "DICT_9X9_7"], "--dictionary 'DICT_9X9_7'"),
        (["--charuco", "7x5", "--square", "0.04", "--marker", "0.05"], "--marker 0.05"),
        (["--charuco", "7by5"], "--charuco '7by5'"),
        (["--charuco", "7x5", "--board", "9x6"], "exclude each other"),
        (["--marker", "0.02"], "add --charuco"),
        (
            ["--charuco", "7x5", "--square", "0.04", "--marker", "0.03"],
            "ChArUco board (DICT_5X5_100) was found in 0 left",
        ),
    ]
    for extra, expected in cases:
        assert main(args + extra) == 2, extra
        err = capsys.readouterr().err
        assert expected in err and err.count("\n") == 1, (extra, err)
