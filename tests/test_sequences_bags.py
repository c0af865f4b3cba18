"""ROS 1 / ROS 2 (sqlite3, mcap) bags and side-by-side videos read back through open_sequence."""

import cv2
import numpy as np
import pytest

from bagtools import BASELINE, FX, SIZE, stereo_frames, write_bag
from conftest import shifted_pair
from hawkstereo.errors import HawkStereoError
from hawkstereo.sequences import open_sequence
from hawkstereo.sequences.rosbag import pair_by_time


@pytest.mark.parametrize("kind, name", [("ros1", "s.bag"), ("ros2", "s_db3"), ("mcap", "s_mcap")])
def test_bag_frames_pairing_calibration_imu(tmp_path, kind, name):
    frames = stereo_frames(3)
    seq = open_sequence(write_bag(tmp_path / name, kind, frames, extra_left=True))
    assert seq.layout == "rosbag" and len(seq) == 3
    assert seq.calib.fx == FX and seq.calib.baseline_m == pytest.approx(BASELINE) and seq.calib.size == SIZE
    for k, (left, right) in enumerate(frames):
        got_left, got_right = seq.read(k)
        np.testing.assert_array_equal(got_left, left)
        np.testing.assert_array_equal(got_right, right)
    # header stamps, not bag times: frame k at T0 + k * 100 ms
    assert np.all(np.diff(seq.times_ns) == 100_000_000)
    assert any("1 left and 0 right frames have no partner" in n for n in seq.notes)  # the unpaired frame
    assert seq.imu is not None and len(seq.imu) == 60 and seq.imu.accel[0, 2] == pytest.approx(9.81)
    # random access in any order (read(i) fetches just that pair)
    np.testing.assert_array_equal(seq.read(2)[0], frames[2][0])
    np.testing.assert_array_equal(seq.read(0)[1], frames[0][1])


@pytest.mark.parametrize("encoding", ["mono16", "bgr8", "rgb8"])
def test_bag_encodings(tmp_path, encoding):
    frames = stereo_frames(1)
    seq = open_sequence(write_bag(tmp_path / "e", "ros2", frames, encoding=encoding, imu=False))
    left, right = seq.read(0)
    assert left.dtype == np.uint8 and np.abs(left.astype(int) - frames[0][0]).max() <= 1


def test_compressed_images(tmp_path):
    frames = stereo_frames(2)
    seq = open_sequence(write_bag(tmp_path / "c.bag", "ros1", frames, compressed=True, imu=False))
    np.testing.assert_array_equal(seq.read(1)[1], frames[1][1])  # PNG is lossless


def test_raw_topics_are_rectified_as_read(tmp_path):
    seq = open_sequence(write_bag(tmp_path / "raw.bag", "ros1", stereo_frames(2), imu=False, raw=True))
    assert seq.transform is not None and any("rectified on reading" in n for n in seq.notes)
    assert seq.calib.baseline_m == pytest.approx(BASELINE, rel=1e-6)  # the rig the CameraInfos describe
    left, right = seq.read(1)
    assert left.shape == (SIZE[1], SIZE[0]) and left.dtype == np.uint8


def test_topics_given_and_wrong(tmp_path):
    path = write_bag(tmp_path / "t", "ros2", stereo_frames(2), imu=False, prefix="/oak")
    seq = open_sequence(path, left_topic="/oak/left/image_rect", right_topic="/oak/right/image_rect")
    assert len(seq) == 2
    with pytest.raises(HawkStereoError, match="no image topic '/nope'.*image topics: /oak/left/image_rect"):
        open_sequence(path, left_topic="/nope")


def test_unknown_encoding_names_topic_and_encoding(tmp_path):
    path = write_bag(tmp_path / "u", "ros2", stereo_frames(1), encoding="yuv422", imu=False)
    with pytest.raises(HawkStereoError, match=r"topic /stereo/left/image_rect.*encoding 'yuv422'"):
        open_sequence(path)


def test_no_camera_info_and_no_pairs(tmp_path):
    with pytest.raises(HawkStereoError, match="has no CameraInfo beside it; pass --calib"):
        open_sequence(write_bag(tmp_path / "n", "ros2", stereo_frames(1), info=False, imu=False))
    with pytest.raises(HawkStereoError, match="within 5 ms"):
        open_sequence(write_bag(tmp_path / "p", "ros2", stereo_frames(2), right_offset_ns=20_000_000, imu=False))
    # a wider tolerance pairs them
    seq = open_sequence(tmp_path / "p", tolerance_ns=30_000_000)
    assert len(seq) == 2


def test_truncated_bag_is_one_line(tmp_path):
    for kind, name in (("ros1", "x.bag"), ("mcap", "m")):
        path = write_bag(tmp_path / name, kind, stereo_frames(2), imu=False)
        data_file = path if path.is_file() else next(path.glob("*.mcap"))
        data = data_file.read_bytes()
        data_file.write_bytes(data[: len(data) // 2])
        with pytest.raises(HawkStereoError) as info:
            seq = open_sequence(path)
            for k in range(len(seq)):
                seq.read(k)
        assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_pair_by_time_claims_each_frame_once():
    left = np.array([0, 100, 200, 300])
    right = np.array([2, 98, 101, 500])
    assert pair_by_time(left, right, 5) == [(0, 0), (1, 2)]  # 100 takes 101 (1 ns) over 98 (2 ns)


def write_video(path, frames, fps=10.0):
    height, width = frames[0][0].shape
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (2 * width, height))
    assert writer.isOpened()
    for left, right in frames:
        writer.write(cv2.cvtColor(np.hstack([left, right]), cv2.COLOR_GRAY2BGR))
    writer.release()
    return path


def test_side_by_side_video(tmp_path):
    from hawkstereo.calib import StereoCalibration, write_middlebury_calib

    frames = [shifted_pair(8, shape=(96, 160), seed=k) for k in range(5)]
    path = write_video(tmp_path / "flight.avi", frames, fps=20.0)
    with pytest.raises(HawkStereoError, match="flight.avi.calib.txt"):
        open_sequence(path)
    write_middlebury_calib(
        StereoCalibration(200.0, 200.0, 80, 48, 0.1, width=160, height=96), tmp_path / "flight.avi.calib.txt"
    )
    seq = open_sequence(path)
    assert seq.layout == "video" and len(seq) == 5 and seq.times_ns[1] == 50_000_000
    for k in (0, 3, 1):  # out of order: seeks
        left, right = seq.read(k)
        assert left.shape == (96, 160)
        assert np.abs(left.astype(int) - frames[k][0]).mean() < 6  # MJPG is lossy
        assert np.abs(right.astype(int) - frames[k][1]).mean() < 6
    with pytest.raises(HawkStereoError, match="frame 5 cannot be decoded"):
        seq.read(5)
    wrong = StereoCalibration(200.0, 200.0, 80, 48, 0.1, width=320, height=96)
    with pytest.raises(HawkStereoError, match="each view is 160x96"):
        open_sequence(path, calib=wrong)
