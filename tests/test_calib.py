import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import shared
from hawkstereo.calib import (
    StereoCalibration,
    load_depthai_json,
    load_karlsruhe_calib,
    load_kitti_calib,
    load_middlebury_calib,
    write_middlebury_calib,
)
from hawkstereo.calib_formats import load_calibration
from hawkstereo.errors import HawkStereoError

OAKD = StereoCalibration(fx=441.25, fy=441.25, cx=319.5, cy=199.5, baseline_m=0.075, doffs=0.0, width=640, height=400)
MIDDLEBURY = StereoCalibration(
    fx=1038.0, fy=1038.0, cx=322.0, cy=243.4, baseline_m=0.176, doffs=53.27, width=718, height=496
)


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(-3, 3),
    y=st.floats(-2, 2),
    z=st.floats(0.5, 40),
    eta=st.sampled_from([1.0, 2.0]),
    calib=st.sampled_from([OAKD, MIDDLEBURY]),
)
def test_project_then_triangulate_recovers_point(x, y, z, eta, calib):
    c = calib.scaled(eta)
    point = np.array([[x, y, z]])
    left, right = c.project(point)
    np.testing.assert_allclose(c.triangulate(left, right), point, rtol=1e-9, atol=1e-9)
    # and the disparity at the scaled grid is eta times the native one
    native_left, native_right = calib.project(point)
    d_native = native_left[0, 0] - native_right[0, 0]
    assert left[0, 0] - right[0, 0] == pytest.approx(eta * d_native, rel=1e-9)


def test_scaled_follows_pixel_centre_convention():
    c = OAKD.scaled(2)
    assert c.fx == 882.5 and c.fy == 882.5
    assert c.cx == 2 * (319.5 + 0.5) - 0.5 and c.cy == 2 * (199.5 + 0.5) - 0.5
    assert (c.width, c.height) == (1280, 800) and c.baseline_m == 0.075
    assert MIDDLEBURY.scaled(2).doffs == pytest.approx(2 * 53.27)


def test_method_md_numbers_for_oakd_at_21m():
    d400 = OAKD.disparity_from_depth(np.array([21.0]))[0]
    d800 = OAKD.scaled(2).disparity_from_depth(np.array([21.0]))[0]
    assert d400 == pytest.approx(1.576, abs=1e-3) and d800 == pytest.approx(3.152, abs=1e-3)


def test_depth_from_disparity_uses_doffs_and_marks_invalid():
    d = np.array([[10.0, np.nan, -60.0]], np.float32)
    z = MIDDLEBURY.depth_from_disparity(d)
    assert z[0, 0] == pytest.approx(1038.0 * 0.176 / (10 + 53.27), rel=1e-6)
    assert np.isnan(z[0, 1]) and np.isnan(z[0, 2])


def test_q_matrix_agrees_with_depth_from_disparity():
    disp = np.full((4, 5), 20.0, np.float32)
    points = cv2.reprojectImageTo3D(disp, MIDDLEBURY.Q)
    np.testing.assert_allclose(points[..., 2], MIDDLEBURY.depth_from_disparity(disp), rtol=1e-5)
    x = (np.arange(5) - MIDDLEBURY.cx) * points[0, :, 2] / MIDDLEBURY.fx
    np.testing.assert_allclose(points[0, :, 0], x, rtol=1e-5)


def test_middlebury_round_trip(tmp_path):
    calib = MIDDLEBURY
    write_middlebury_calib(calib, tmp_path / "calib.txt")
    loaded = load_calibration(tmp_path / "calib.txt")
    for field in ("fx", "fy", "cx", "cy", "baseline_m", "doffs"):
        assert getattr(loaded, field) == pytest.approx(getattr(calib, field), rel=1e-6)
    assert loaded.size == (718, 496)


def test_kitti_and_karlsruhe_formats(tmp_path):
    p0 = "7.188560e+02 0 6.071928e+02 0 0 7.188560e+02 1.852157e+02 0 0 0 1 0"
    p1 = "7.188560e+02 0 6.071928e+02 -3.861448e+02 0 7.188560e+02 1.852157e+02 0 0 0 1 0"
    (tmp_path / "kitti.txt").write_text(f"P0: {p0}\nP1: {p1}\n")
    k = load_calibration(tmp_path / "kitti.txt")
    assert k.baseline_m == pytest.approx(386.1448 / 718.856) and k.doffs == 0
    assert load_kitti_calib(tmp_path / "kitti.txt").fx == pytest.approx(718.856)
    (tmp_path / "ka.txt").write_text(f"P1_roi: {p0}\nP2_roi: {p1}\n")
    assert load_karlsruhe_calib(tmp_path / "ka.txt").baseline_m == pytest.approx(0.53717, rel=1e-4)


def test_missing_field_is_a_clear_error(tmp_path):
    (tmp_path / "calib.txt").write_text("cam0=[1000 0 300; 0 1000 200; 0 0 1]\nwidth=640\n")
    with pytest.raises(HawkStereoError, match="baseline"):
        load_middlebury_calib(tmp_path / "calib.txt")
    (tmp_path / "bad.json").write_text('{"fx": 400}')
    with pytest.raises(HawkStereoError, match="cx0"):
        load_depthai_json(tmp_path / "bad.json")
    with pytest.raises(HawkStereoError, match="not found"):
        load_calibration(tmp_path / "absent.txt")
    with pytest.raises(HawkStereoError, match="positive"):
        StereoCalibration(fx=0, fy=1, cx=0, cy=0, baseline_m=0.1)


def test_real_calibration_files():
    adk = load_calibration(shared("middeval3_trainingQ", "Adirondack", "calib.txt"))
    assert adk.baseline_m == pytest.approx(0.176252) and adk.doffs == pytest.approx(53.271)
    assert adk.max_disparity == 65
    oak = load_calibration(shared("oakd_stereodemo", "stereodemo_calibration.json"))
    assert oak.baseline_m == 0.075 and oak.size == (640, 480)
    ka = load_calibration(shared("karlsruhe_2010_03_09_drive_0023", "calib.txt"))
    assert ka.fx == pytest.approx(645.2401) and ka.baseline_m == pytest.approx(368.2632 / 645.2401)
    eth = load_calibration(shared("eth3d_two_view", "playground", "calib.txt"))
    assert eth.max_disparity is None  # ETH3D's ndisp = width is no range
