"""What `hawkstereo map` writes for a robot since issue 18: trunks that never cost the map, the occupancy grid and
the mesh beside the cloud, on a made-up sequence and on the shared recordings."""

from __future__ import annotations

import json

import pytest

from conftest import shared
from hawkstereo.mapping.rows import ROWS_HEADER
from test_map import plane_sequence

HEADER = "x,y,z_base,radius,lean_deg,n_points,n_frames,confidence"


def test_no_trunk_found_still_writes_the_table(tmp_path):
    from hawkstereo.cli import main

    plane_sequence(tmp_path / "seq")  # a wall: no trunk
    out = tmp_path / "map"
    assert main(["map", str(tmp_path / "seq"), "--out", str(out), "--trunks", "--no-progress"]) == 0
    assert (out / "trunks.csv").read_text() == HEADER + "\n"
    summary = json.loads((out / "map.json").read_text())
    assert summary["trunks"]["found"] == 0 and "trunks.csv" in summary["files"]
    assert (out / "rows.csv").read_text() == ROWS_HEADER + "\n"  # the header alone
    assert summary["rows"]["rows"] == 0 and "a row needs at least 2" in summary["rows"]["reason"]
    assert json.loads((out / "trees.json").read_text())["trees"] == [] and "trees.json" in summary["files"]
    assert "no GNSS origin" in summary["georeference"]["skipped"] and not (out / "trunks.geojson").exists()
    for name in ("map.ply", "map_mesh.ply", "map.pgm", "map.yaml", "map_height.png", "map_height.json"):
        assert (out / name).is_file(), name


def test_a_failed_trunk_detection_leaves_the_map(tmp_path, monkeypatch):
    from hawkstereo.cli import main
    from hawkstereo.errors import HawkStereoError
    from hawkstereo.mapping import occupancy

    def fail(self, xyz, tile_m=1.0):
        raise HawkStereoError("no ground visible")

    monkeypatch.setattr(occupancy.LocalGround, "__init__", fail)
    plane_sequence(tmp_path / "seq")
    out = tmp_path / "map"
    assert main(["map", str(tmp_path / "seq"), "--out", str(out), "--trunks", "--no-progress"]) == 0
    summary = json.loads((out / "map.json").read_text())
    assert "no ground visible" in summary["trunks"]["error"] and summary["trunks"]["found"] == 0
    assert (out / "map.ply").is_file() and (out / "trunks.csv").read_text() == HEADER + "\n"


@pytest.mark.slow
def test_karlsruhe_with_trunks_writes_the_map(tmp_path):
    """Before issue 18 this stopped with 'ground plane normal ... more than 45 deg from vertical', exit 2."""
    from hawkstereo.cli import main

    out = tmp_path / "ka"
    data = shared("karlsruhe_2010_03_09_drive_0023")
    assert main(["map", str(data), "--out", str(out), "--trunks", "--frames", "0:6", "--no-progress"]) == 0
    summary = json.loads((out / "map.json").read_text())
    assert summary["points_in_map"] > 10000 and "trunks" in summary
    assert (out / "trunks.csv").read_text().splitlines()[0] == HEADER
    assert summary["occupancy"]["occupied"] > 0 and (out / "map.pgm").is_file()
    # GNSS (insdata.txt): the trunks in WGS84 and the LAS in UTM zone 32N, the map shifted by the origin's grid
    import laspy
    import numpy as np

    geojson = json.loads((out / "trunks.geojson").read_text())
    assert geojson["type"] == "FeatureCollection" and len(geojson["features"]) == summary["trunks"]["found"]
    for f in geojson["features"]:
        lon, lat, _ = f["geometry"]["coordinates"]
        assert 8.35 < lon < 8.38 and 49.00 < lat < 49.02  # Karlsruhe, lon first
    las = laspy.read(out / "map.las")
    assert las.header.parse_crs().to_epsg() == 32632 and summary["georeference"]["las_crs"] == "EPSG:32632"
    assert 453_200 < np.min(las.x) and np.max(las.x) < 453_800 and 5_428_600 < np.min(las.y) < 5_429_200


def test_ros2_bag_reads_back(tmp_path):
    """The MCAP bag `hawkstereo map` writes, read back with rosbags: each topic, its type, and the map in it."""
    import numpy as np
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from hawkstereo.cli import main
    from hawkstereo.mapping.occupancy import read_ros_map

    plane_sequence(tmp_path / "seq")
    out = tmp_path / "map"
    assert main(["map", str(tmp_path / "seq"), "--out", str(out), "--no-progress"]) == 0
    summary = json.loads((out / "map.json").read_text())
    mcap = out / next(f for f in summary["files"] if f.endswith(".mcap"))
    assert mcap.read_bytes()[:8] == b"\x89MCAP0\r\n"  # the MCAP magic Foxglove looks for
    with AnyReader([out / "map_ros2"], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as bag:
        topics = {c.topic: c.msgtype for c in bag.connections}
        msgs = {}
        for conn, _, raw in bag.messages():
            msgs.setdefault(conn.topic, []).append(bag.deserialize(raw, conn.msgtype))
    assert topics == {
        "/tf": "tf2_msgs/msg/TFMessage",
        "/tf_static": "tf2_msgs/msg/TFMessage",
        "/path": "nav_msgs/msg/Path",
        "/map_points": "sensor_msgs/msg/PointCloud2",
        "/map": "nav_msgs/msg/OccupancyGrid",
    }
    assert len(msgs["/tf"]) == summary["frames_used"] and len(msgs["/path"][0].poses) == summary["frames_used"]
    assert [t.child_frame_id for t in msgs["/tf"][0].transforms] == ["odom", "base_link"]
    cloud = msgs["/map_points"][0]
    xyz = np.frombuffer(cloud.data.tobytes(), "<f4").reshape(-1, 4)[:, :3]
    assert cloud.width == summary["points_in_map"] and np.median(np.abs(xyz[:, 2] - 4.0)) < 0.05  # the wall at 4 m
    grid = msgs["/map"][0]
    cells, meta = read_ros_map(out / "map.yaml")
    assert (grid.info.width, grid.info.height) == (cells.shape[1], cells.shape[0])
    assert grid.info.origin.position.x == pytest.approx(meta["origin"][0])
    data = grid.data.reshape(cells.shape)
    assert ((data == 100) == (cells == 1)).all() and ((data == 0) == (cells == 0)).all()
