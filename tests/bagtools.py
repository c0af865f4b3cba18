"""Small real bags written with rosbags' own writers, shared by the bag, batch and fuzz tests."""

from pathlib import Path

import cv2
import numpy as np

from conftest import shifted_pair

FX, BASELINE, SIZE = 200.0, 0.1, (160, 96)  # rectified rig of the test bags (width, height)
T0 = 1_700_000_000_000_000_000


def stereo_frames(n=4, disparity=6):
    return [shifted_pair(disparity, shape=(SIZE[1], SIZE[0]), seed=k) for k in range(n)]


def _store(ros2: bool):
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)


def _header(ts, t, frame, ros2):
    Time = ts.types["builtin_interfaces/msg/Time"]
    fields = dict(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id=frame)
    if not ros2:
        fields["seq"] = 0
    return ts.types["std_msgs/msg/Header"](**fields)


def image_msg(ts, t, image, encoding, ros2, frame="cam"):
    if encoding == "bgr8":
        data = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    elif encoding == "rgb8":
        data = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    elif encoding == "mono16":
        data = image.astype(np.uint16) * 257
    else:
        data = image
    channels = 1 if data.ndim == 2 else 3
    raw = np.ascontiguousarray(data).view(np.uint8).ravel()
    return ts.types["sensor_msgs/msg/Image"](
        header=_header(ts, t, frame, ros2),
        height=image.shape[0],
        width=image.shape[1],
        encoding=encoding,
        is_bigendian=0,
        step=image.shape[1] * channels * data.itemsize,
        data=raw,
    )


def compressed_msg(ts, t, image, ros2):
    ok, buf = cv2.imencode(".png", image)
    return ts.types["sensor_msgs/msg/CompressedImage"](
        header=_header(ts, t, "cam", ros2), format="png", data=buf.ravel()
    )


def info_msg(ts, t, right: bool, ros2, raw=False):
    """CameraInfo of the rectified test rig; ``raw``: a distorted camera with a small rectifying rotation."""
    K = [FX, 0, SIZE[0] / 2, 0, FX, SIZE[1] / 2, 0, 0, 1]
    P = [FX, 0, SIZE[0] / 2, -FX * BASELINE if right else 0.0, 0, FX, SIZE[1] / 2, 0, 0, 0, 1, 0]
    D, R = np.zeros(5), np.eye(3)
    if raw:
        D = np.array([-0.1, 0.01, 0.0, 0.0, 0.0])
        R = cv2.Rodrigues(np.array([0.0, 0.01 if right else -0.01, 0.0]))[0]
    names = ("d", "k", "r", "p") if ros2 else ("D", "K", "R", "P")
    values = dict(zip(names, (D, np.array(K, float), R.ravel(), np.array(P, float))))
    Roi = ts.types["sensor_msgs/msg/RegionOfInterest"]
    return ts.types["sensor_msgs/msg/CameraInfo"](
        header=_header(ts, t, "cam", ros2),
        height=SIZE[1],
        width=SIZE[0],
        distortion_model="plumb_bob",
        binning_x=0,
        binning_y=0,
        roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
        **values,
    )


def imu_msg(ts, t, ros2):
    V3, Q = ts.types["geometry_msgs/msg/Vector3"], ts.types["geometry_msgs/msg/Quaternion"]
    return ts.types["sensor_msgs/msg/Imu"](
        header=_header(ts, t, "imu", ros2),
        orientation=Q(x=0, y=0, z=0, w=1),
        orientation_covariance=np.zeros(9),
        angular_velocity=V3(x=0.01, y=0.0, z=0.0),
        angular_velocity_covariance=np.zeros(9),
        linear_acceleration=V3(x=0.0, y=0.0, z=9.81),
        linear_acceleration_covariance=np.zeros(9),
    )


def write_bag(
    path: Path,
    kind="ros2",
    frames=None,
    encoding="mono8",
    compressed=False,
    info=True,
    extra_left=False,
    right_offset_ns=1_000_000,
    imu=True,
    prefix="/stereo",
    raw=False,
):
    """A stereo bag: kind 'ros1' (.bag), 'ros2' (sqlite3 folder) or 'mcap' (ROS 2 folder, mcap storage).

    Frames at 10 Hz; right stamps ``right_offset_ns`` after the left; ``extra_left`` adds a left
    frame with no partner. Returns the path to open.
    """
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    frames = stereo_frames() if frames is None else frames
    ros2 = kind != "ros1"
    ts = _store(ros2)
    path = Path(path)
    if ros2:
        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=plugin)
    else:
        writer = Writer1(path)
    ser = ts.serialize_cdr if ros2 else ts.serialize_ros1
    img_type = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
    sub = "image_raw" if raw else "image_rect/compressed" if compressed else "image_rect"
    with writer:
        cl = writer.add_connection(f"{prefix}/left/{sub}", img_type, typestore=ts)
        cr = writer.add_connection(f"{prefix}/right/{sub}", img_type, typestore=ts)
        il = writer.add_connection(f"{prefix}/left/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts)
        ir = writer.add_connection(f"{prefix}/right/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts)
        cimu = writer.add_connection("/imu/data", "sensor_msgs/msg/Imu", typestore=ts)
        if imu:
            for k in range(len(frames) * 20):
                t = T0 + k * 5_000_000
                writer.write(cimu, t, ser(imu_msg(ts, t, ros2), "sensor_msgs/msg/Imu"))
        for k, (left, right) in enumerate(frames):
            t = T0 + k * 100_000_000
            if info:
                writer.write(il, t, ser(info_msg(ts, t, False, ros2, raw), "sensor_msgs/msg/CameraInfo"))
                writer.write(ir, t, ser(info_msg(ts, t, True, ros2, raw), "sensor_msgs/msg/CameraInfo"))
            for con, image, stamp in ((cl, left, t), (cr, right, t + right_offset_ns)):
                msg = (
                    compressed_msg(ts, stamp, image, ros2)
                    if compressed
                    else image_msg(ts, stamp, image, encoding, ros2)
                )
                writer.write(con, stamp + 2_000_000, ser(msg, img_type))  # bag time after the stamp, as recorded
        if extra_left:
            t = T0 + len(frames) * 100_000_000
            writer.write(cl, t, ser(image_msg(ts, t, frames[0][0], encoding, ros2), img_type))
    return path
