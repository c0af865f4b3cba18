"""Hypothesis over the new readers' inputs: whatever the bytes, only HawkStereoError escapes."""

import tempfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bagtools import stereo_frames, write_bag
from conftest import fuzz_settings, json_values
from hawkstereo.calib_formats import load_calibration, load_raw_calibration, load_ros_camera_yaml
from hawkstereo.errors import HawkStereoError
from hawkstereo.sequences import open_sequence
from hawkstereo.sequences.rosbag import decode_image

FUZZ = fuzz_settings()
JSON = json_values(max_leaves=20, max_list=4)


def _only_our_error(fn, *args, **kwargs):
    try:
        return fn(*args, **kwargs)
    except HawkStereoError as exc:
        assert "\n" not in str(exc)  # one line for the CLI
        return None


def _open_and_read(path):
    seq = _only_our_error(open_sequence, path)
    if seq is not None:
        for k in range(len(seq)):
            _only_our_error(seq.read, k)


@pytest.fixture(scope="module")
def valid_bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("bags")
    frames = stereo_frames(2)
    ros1 = write_bag(root / "ok.bag", "ros1", frames, imu=False).read_bytes()
    mcap_dir = write_bag(root / "mc", "mcap", frames, imu=False)
    return {"ros1": ros1, "mcap": next(mcap_dir.glob("*.mcap")).read_bytes()}


@FUZZ
@given(data=st.binary(max_size=600), suffix=st.sampled_from([".bag", ".mcap", ".avi", ".mp4"]))
def test_random_bytes_as_a_recording(data, suffix):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"x{suffix}"
        path.write_bytes(data)
        _open_and_read(path)


@FUZZ
@given(
    cut=st.floats(0.0, 1.0),
    flips=st.lists(st.tuples(st.floats(0, 1), st.integers(0, 255)), max_size=6),
    kind=st.sampled_from(["ros1", "mcap"]),
)
def test_damaged_real_bags(valid_bags, cut, flips, kind):
    data = bytearray(valid_bags[kind])
    for where, value in flips:  # corrupt a few bytes anywhere: headers, indices, message data
        data[int(where * (len(data) - 1))] = value
    data = bytes(data[: max(1, int(cut * len(data)))]) if cut < 0.98 else bytes(data)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / ("x.bag" if kind == "ros1" else "x.mcap")
        path.write_bytes(data)
        _open_and_read(path)


@FUZZ
@given(data=st.binary(max_size=300))
def test_ros2_bag_folder_with_random_metadata(data):
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "metadata.yaml").write_bytes(data)
        _open_and_read(Path(tmp))


def _dump(changes):
    from test_calib_formats import oakd_dump

    with tempfile.TemporaryDirectory() as tmp:
        path = oakd_dump(Path(tmp), **changes)
        for spec in (path, f"{path}@400P", f"{path}@800P@CAM_B,CAM_A"):
            _only_our_error(load_raw_calibration, spec)
            _only_our_error(load_calibration, spec)


@FUZZ
@given(values=JSON)
def test_random_json_as_an_oakd_dump(values):
    _dump({"cameraData": values})


@FUZZ
@given(
    socket=st.sampled_from([0, 1, 2]),
    key=st.sampled_from(["intrinsicMatrix", "distortionCoeff", "extrinsics", "width", "height", "cameraType"]),
    value=JSON,
)
def test_one_field_of_an_oakd_camera_replaced(socket, key, value):
    from test_calib_formats import R_LR

    cams = []
    for s in (0, 1, 2):
        cam = {
            "cameraType": 0,
            "width": 1280,
            "height": 800,
            "intrinsicMatrix": [[800, 0, 640], [0, 800, 400], [0, 0, 1]],
            "distortionCoeff": [0.0] * 14,
            "extrinsics": {
                "rotationMatrix": R_LR.tolist(),
                "toCameraSocket": s + 1 if s < 2 else -1,
                "translation": {"x": -7.5, "y": 0, "z": 0},
            },
        }
        if s == socket:
            cam[key] = value
        cams.append([s, cam])
    _dump({"cameraData": cams})


@FUZZ
@given(
    text=st.text(max_size=300),
    values=st.dictionaries(
        st.sampled_from(
            [
                "image_width",
                "image_height",
                "camera_matrix",
                "distortion_model",
                "distortion_coefficients",
                "rectification_matrix",
                "projection_matrix",
            ]
        ),
        JSON,
        max_size=7,
    ),
)
def test_random_ros_camera_yaml(text, values):
    import yaml

    with tempfile.TemporaryDirectory() as tmp:
        a, b = Path(tmp) / "a.yaml", Path(tmp) / "b.yaml"
        a.write_text(text)
        _only_our_error(load_ros_camera_yaml, a)
        b.write_text(yaml.safe_dump({"camera_matrix": 1, "projection_matrix": 1, **values}))
        _only_our_error(load_ros_camera_yaml, b)
        _only_our_error(load_raw_calibration, f"{b},{b}")
        _only_our_error(load_calibration, f"{b},{b}")


@FUZZ
@given(
    encoding=st.text(max_size=10) | st.sampled_from(["mono8", "mono16", "bgr8", "rgb8", "16UC1", "rgba8"]),
    width=st.integers(-2, 9),
    height=st.integers(-2, 9),
    step=st.integers(-4, 40),
    big=st.booleans(),
    data=st.binary(max_size=200),
    compressed=st.booleans(),
    fmt=st.sampled_from(["png", "jpeg", "compressedDepth"]),
)
def test_random_image_messages(encoding, width, height, step, big, data, compressed, fmt):
    if compressed:
        msg = SimpleNamespace(format=fmt, data=np.frombuffer(data, np.uint8))
        _only_our_error(decode_image, msg, "sensor_msgs/msg/CompressedImage", "topic /x")
    else:
        msg = SimpleNamespace(
            encoding=encoding,
            width=width,
            height=height,
            step=step,
            is_bigendian=int(big),
            data=np.frombuffer(data, np.uint8),
        )
        image = _only_our_error(decode_image, msg, "sensor_msgs/msg/Image", "topic /x")
        if image is not None:
            assert image.shape[:2] == (height, width)
