"""What `hawkstereo map` writes for a robot since issue 18: trunks that never cost the map, the occupancy grid and
the mesh beside the cloud, on a made-up sequence and on the shared recordings."""

from __future__ import annotations

import json

import pytest

from conftest import shared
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
