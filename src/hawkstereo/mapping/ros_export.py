"""The map for a robot's tools: a ROS 2 bag in MCAP (rosbags: no ROS install) that Foxglove Studio and RViz open.

``map_ros2/`` (a rosbag2 folder: ``metadata.yaml`` + ``map_ros2_0.mcap``) holds

- ``/map`` (``nav_msgs/msg/OccupancyGrid``): the occupancy grid (0 free, 100 occupied, -1 unknown), frame ``map``;
- ``/map_points`` (``sensor_msgs/msg/PointCloud2``): the map, x, y, z, intensity (float32), frame ``map``;
- ``/path`` (``nav_msgs/msg/Path``): the body's poses, frame ``map``;
- ``/tf`` (``tf2_msgs/msg/TFMessage``) per frame: ``map -> odom`` (identity: the poses are already in the map)
  and ``odom -> base_link`` (the body); ``/tf_static``: ``base_link -> camera`` (``T_body_camera``, OpenCV
  optical axes).

Types and CDR serialisation come from rosbags' ROS 2 Humble type store.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hawkstereo.mapping.occupancy import FREE, OCCUPIED, OccupancyGrid
from hawkstereo.transforms import invert, quaternion_wxyz


def _stamp(ts, t_ns: int):
    return ts.types["builtin_interfaces/msg/Time"](sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))


def _header(ts, t_ns: int, frame: str):
    return ts.types["std_msgs/msg/Header"](stamp=_stamp(ts, t_ns), frame_id=frame)


def _pose(ts, T: np.ndarray):
    g = ts.types
    w, x, y, z = quaternion_wxyz(T[:3, :3])
    return g["geometry_msgs/msg/Pose"](
        position=g["geometry_msgs/msg/Point"](x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
        orientation=g["geometry_msgs/msg/Quaternion"](x=float(x), y=float(y), z=float(z), w=float(w)),
    )


def _transform(ts, t_ns: int, parent: str, child: str, T: np.ndarray):
    g = ts.types
    w, x, y, z = quaternion_wxyz(T[:3, :3])
    return g["geometry_msgs/msg/TransformStamped"](
        header=_header(ts, t_ns, parent),
        child_frame_id=child,
        transform=g["geometry_msgs/msg/Transform"](
            translation=g["geometry_msgs/msg/Vector3"](x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
            rotation=g["geometry_msgs/msg/Quaternion"](x=float(x), y=float(y), z=float(z), w=float(w)),
        ),
    )


def point_cloud2(ts, t_ns: int, xyz: np.ndarray, intensity: np.ndarray):
    g = ts.types
    field = g["sensor_msgs/msg/PointField"]
    fields = [field(name=n, offset=4 * i, datatype=field.FLOAT32, count=1) for i, n in enumerate("xyz")]
    fields.append(field(name="intensity", offset=12, datatype=field.FLOAT32, count=1))
    data = np.c_[np.asarray(xyz, np.float32), np.asarray(intensity, np.float32)].astype("<f4").tobytes()
    return g["sensor_msgs/msg/PointCloud2"](
        header=_header(ts, t_ns, "map"),
        height=1,
        width=len(xyz),
        fields=fields,
        is_bigendian=False,
        point_step=16,
        row_step=16 * len(xyz),
        data=np.frombuffer(data, np.uint8),
        is_dense=True,
    )


def occupancy_message(ts, t_ns: int, grid: OccupancyGrid):
    g = ts.types
    h, w = grid.cells.shape
    values = np.full(grid.cells.shape, -1, np.int8)
    values[grid.cells == FREE] = 0
    values[grid.cells == OCCUPIED] = 100
    origin = np.eye(4)
    origin[:2, 3] = np.array(grid.origin) * grid.cell_m
    info = g["nav_msgs/msg/MapMetaData"](
        map_load_time=_stamp(ts, t_ns), resolution=float(grid.cell_m), width=w, height=h, origin=_pose(ts, origin)
    )
    # row-major from the origin cell, rows along +y: the grid's own layout
    return g["nav_msgs/msg/OccupancyGrid"](header=_header(ts, t_ns, "map"), info=info, data=values.ravel())


def write_ros2_bag(
    path: Path,
    times_ns: np.ndarray,
    poses: np.ndarray,
    T_body_camera: np.ndarray,
    xyz: np.ndarray,
    intensity: np.ndarray,
    grid: OccupancyGrid | None,
) -> Path:
    """Write the rosbag2 folder ``path`` (it must not exist); returns the .mcap file in it."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    g = ts.types
    body = [T @ invert(T_body_camera) for T in poses]  # world-from-body
    last = int(times_ns[-1])
    with Writer(Path(path), version=9, storage_plugin=StoragePlugin.MCAP) as bag:

        def connect(topic, msgtype):
            return bag.add_connection(topic, msgtype, typestore=ts)

        def put(conn, t_ns, msg):
            bag.write(conn, int(t_ns), ts.serialize_cdr(msg, msg.__msgtype__))

        tf, tf_static = connect("/tf", "tf2_msgs/msg/TFMessage"), connect("/tf_static", "tf2_msgs/msg/TFMessage")
        put(
            tf_static,
            times_ns[0],
            g["tf2_msgs/msg/TFMessage"](
                transforms=[_transform(ts, int(times_ns[0]), "base_link", "camera", T_body_camera)]
            ),
        )
        for t, T in zip(times_ns, body):
            msg = g["tf2_msgs/msg/TFMessage"](
                transforms=[
                    _transform(ts, int(t), "map", "odom", np.eye(4)),
                    _transform(ts, int(t), "odom", "base_link", T),
                ]
            )
            put(tf, t, msg)
        stamped = [
            g["geometry_msgs/msg/PoseStamped"](header=_header(ts, int(t), "map"), pose=_pose(ts, T))
            for t, T in zip(times_ns, body)
        ]
        put(
            connect("/path", "nav_msgs/msg/Path"),
            last,
            g["nav_msgs/msg/Path"](header=_header(ts, last, "map"), poses=stamped),
        )
        if len(xyz):
            put(connect("/map_points", "sensor_msgs/msg/PointCloud2"), last, point_cloud2(ts, last, xyz, intensity))
        if grid is not None:
            put(connect("/map", "nav_msgs/msg/OccupancyGrid"), last, occupancy_message(ts, last, grid))
    return next(Path(path).glob("*.mcap"))
