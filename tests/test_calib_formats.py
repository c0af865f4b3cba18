"""OAK-D device dumps and ROS CameraInfo YAML, written by hand here (no device, no depthai)."""

import json

import cv2
import numpy as np
import pytest

from hawkstereo.calib_formats import (
    load_calibration,
    load_oakd_calibration,
    load_raw_calibration,
    load_ros_camera_yaml,
    scale_intrinsics,
)
from hawkstereo.errors import HawkStereoError
from hawkstereo.rectify import make_rectifier

R_LR = cv2.Rodrigues(np.array([0.002, 0.01, -0.003]))[0]  # right-from-left rotation of the test rig
T_LR_CM = [-7.5, 0.05, 0.02]


def oakd_dump(tmp_path, **changes):
    """A dump shaped like depthai's eepromToJsonFile: left -> right -> rgb -> end."""

    def cam(fx, cx, cy, w, h, to, R, t):
        return {
            "cameraType": 0,
            "width": w,
            "height": h,
            "specHfovDeg": 71.9,
            "intrinsicMatrix": [[fx, 0, cx], [0, fx, cy], [0, 0, 1]],
            "distortionCoeff": [-4.1, 13.6, 0.0003, -0.0002, -14.1, -4.1, 13.5, -13.9] + [0.0] * 6,
            "extrinsics": {
                "rotationMatrix": np.asarray(R).tolist(),
                "toCameraSocket": to,
                "translation": dict(zip("xyz", t)),
                "specTranslation": dict(zip("xyz", t)),
            },
        }

    values = {
        "batchName": "",
        "boardName": "OAK-D",
        "cameraData": [
            [0, cam(1500.0, 960.0, 540.0, 1920, 1080, -1, np.eye(3), [0, 0, 0])],
            [1, cam(800.0, 640.0, 400.0, 1280, 800, 2, R_LR, T_LR_CM)],
            [2, cam(802.0, 645.0, 398.0, 1280, 800, 0, np.eye(3), [3.75, 0, 0])],
        ],
        "stereoRectificationData": {
            "leftCameraSocket": 1,
            "rightCameraSocket": 2,
            "rectifiedRotationLeft": np.eye(3).tolist(),
            "rectifiedRotationRight": np.eye(3).tolist(),
        },
    }
    values.update(changes)
    path = tmp_path / "calib_dump.json"
    path.write_text(json.dumps(values))
    return path


def test_oakd_dump_gives_the_rig_and_400p_intrinsics(tmp_path):
    path = oakd_dump(tmp_path)
    raw = load_oakd_calibration(path)
    assert raw.size == (1280, 800)
    np.testing.assert_allclose(raw.R, R_LR, atol=1e-12)
    np.testing.assert_allclose(raw.T, np.array(T_LR_CM) / 100, atol=1e-12)  # cm -> m
    raw400 = load_raw_calibration(f"{path}@400P")  # the spec string a CLI option takes
    assert raw400.size == (640, 400)
    np.testing.assert_allclose(raw400.K_left[0], [400.0, 0, 320.0])
    # rectifying works and gives the metric baseline
    assert make_rectifier(raw400).calib.baseline_m == pytest.approx(np.linalg.norm(T_LR_CM) / 100, rel=1e-6)
    # the rectified streams of the device: the right camera's intrinsics, doffs 0
    rect = load_calibration(f"{path}@400P")
    assert (rect.fx, rect.cx, rect.width, rect.doffs) == (401.0, 322.5, 640, 0.0)
    # sockets chained through the rgb camera: right -> rgb is composed with left -> right
    rgb_left = load_oakd_calibration(path, left="CAM_B", right="rgb")
    np.testing.assert_allclose(rgb_left.T, (np.array(T_LR_CM) + R_LR.T @ np.zeros(3)) / 100 + [0.0375, 0, 0], atol=1e-9)


def test_720p_is_a_centre_crop():
    K = np.array([[800.0, 0, 640], [0, 800, 400], [0, 0, 1]])
    np.testing.assert_allclose(scale_intrinsics(K, (1280, 800), (1280, 720)), [[800, 0, 640], [0, 800, 360], [0, 0, 1]])


@pytest.mark.parametrize(
    "change, words",
    [
        ({"cameraData": [[1, {"width": 1280}]]}, "intrinsicMatrix"),
        ({"cameraData": "x"}, "cameraData"),
        ({"cameraData": [[7, {}]]}, "no camera on socket 1"),
    ],
)
def test_oakd_bad_dumps_name_the_file(tmp_path, change, words):
    path = oakd_dump(tmp_path, **change)
    with pytest.raises(HawkStereoError, match=words) as info:
        load_raw_calibration(path)
    assert str(path) in str(info.value)


def write_ros_yaml(path, name, K, D, R, P, size=(752, 480)):
    def mat(rows, cols, m):
        return f"  rows: {rows}\n  cols: {cols}\n  data: [{', '.join(f'{v:.12g}' for v in np.ravel(m))}]\n"

    path.write_text(
        f"image_width: {size[0]}\nimage_height: {size[1]}\ncamera_name: {name}\n"
        f"camera_matrix:\n{mat(3, 3, K)}distortion_model: plumb_bob\n"
        f"distortion_coefficients:\n{mat(1, 5, D)}rectification_matrix:\n{mat(3, 3, R)}"
        f"projection_matrix:\n{mat(3, 4, P)}"
    )
    return path


def test_ros_camera_info_pair_round_trips_the_rig(tmp_path):
    K1 = np.array([[458.0, 0, 367.0], [0, 457.0, 248.0], [0, 0, 1]])
    K2 = np.array([[457.0, 0, 380.0], [0, 456.0, 255.0], [0, 0, 1]])
    D1, D2 = np.array([-0.28, 0.07, 2e-4, 2e-5, 0]), np.array([-0.28, 0.075, -1e-4, -3e-5, 0])
    T = np.array([-0.11, 0.002, 0.001])
    r1, r2, p1, p2, *_ = cv2.stereoRectify(K1, D1, K2, D2, (752, 480), R_LR, T, flags=cv2.CALIB_ZERO_DISPARITY)
    left = write_ros_yaml(tmp_path / "left.yaml", "left", K1, D1, r1, p1)
    right = write_ros_yaml(tmp_path / "right.yaml", "right", K2, D2, r2, p2)
    raw = load_raw_calibration(f"{left},{right}")
    np.testing.assert_allclose(raw.R, R_LR, atol=1e-9)
    np.testing.assert_allclose(raw.T, T, atol=1e-9)
    np.testing.assert_allclose(raw.dist_left, D1)
    rect = load_calibration(f"{left},{right}")  # the calibration of image_rect topics
    assert rect.baseline_m == pytest.approx(np.linalg.norm(T), rel=1e-6) and rect.size == (752, 480)
    info = load_ros_camera_yaml(left)
    assert info["size"] == (752, 480) and info["P"].shape == (3, 4)


def test_ros_yaml_fisheye_and_missing_fields_are_refused(tmp_path):
    K, P = np.eye(3) * [[400], [400], [1]], np.hstack([np.eye(3), np.zeros((3, 1))])
    path = write_ros_yaml(tmp_path / "left.yaml", "l", K, np.zeros(5), np.eye(3), P)
    path.write_text(path.read_text().replace("plumb_bob", "equidistant"))
    with pytest.raises(HawkStereoError, match="equidistant"):
        load_ros_camera_yaml(path)
    path.write_text("image_width: 640\nimage_height: 480\ncamera_matrix: [1, 2]\nprojection_matrix: []\n")
    with pytest.raises(HawkStereoError, match="camera_matrix"):
        load_ros_camera_yaml(path)
