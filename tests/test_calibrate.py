"""`hawkstereo calibrate` on OpenCV's chessboard stereo pairs (shared data) and its one-line failures."""

import json

import numpy as np
import pytest

from conftest import shared, textured
from hawkstereo.calib import load_calibration
from hawkstereo.cli import main
from hawkstereo.imageio import write_image
from hawkstereo.rectify import load_opencv_stereo_yaml, make_rectifier


def test_calibrate_reproduces_the_chessboard_rig(tmp_path, capsys):
    data = shared("opencv_chessboard_stereo")
    out = tmp_path / "calib.yaml"
    assert main(["calibrate", str(data / "left*.jpg"), str(data / "right*.jpg"), "--board", "9x6",
                 "--square", "0.025", "--out", str(out)]) == 0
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
    assert main(["calibrate", str(tmp_path / "none*.png"), str(tmp_path / "r*.png"), "--out",
                 str(tmp_path / "c.yaml")]) == 2
    assert "no image matches" in capsys.readouterr().err
    for k in range(3):
        write_image(tmp_path / f"l{k}.png", textured((120, 160), k))
        write_image(tmp_path / f"r{k}.png", textured((120, 160), k + 9))
    assert main(["calibrate", str(tmp_path / "l*.png"), str(tmp_path / "r*.png"), "--out", str(tmp_path / "c.yaml")]) == 2
    err = capsys.readouterr().err
    assert "board was found in both views of 0 pairs" in err and err.count("\n") == 1
    assert main(["calibrate", str(tmp_path / "l*.png"), str(tmp_path / "r*.png"), "--board", "9by6"]) == 2
    assert "COLSxROWS" in capsys.readouterr().err
