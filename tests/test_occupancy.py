"""The 2D occupancy grid and height raster (mapping/occupancy.py): exact answers on a ray-cast box, the ROS
map-server files read back, and the grid `hawkstereo map` writes for a real recording."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import shared
from hawkstereo.geometry import backproject
from hawkstereo.mapping.occupancy import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    FreeRays,
    occupancy_grid,
    read_ros_map,
    score_occupancy,
    write_height_raster,
    write_ros_map,
)
from hawkstereo.synth.raycast import RaycastOrchard, camera, depth_image, looking
from hawkstereo.transforms import transform_points

BOX = (1.02, 3.02, 0.0, 1.48, 3.38, 0.8)  # x0, y0, z0, x1, y1, z1: faces inside cells, never on their edges


def _scan(boxes, positions, max_depth=8.0):
    scene = RaycastOrchard([], (-10, 10, -10, 10), boxes=boxes).scene()
    calib = camera(320, 200, 220.0)
    rays, clouds, cams = FreeRays(0.1), [], []
    for p in positions:
        pose = looking(p, 90.0, 15.0)
        z = depth_image(scene, calib, pose)
        r, c = np.nonzero(np.isfinite(z) & (z < max_depth))
        world = transform_points(pose, backproject(r, c, z[r, c], calib))
        rays.add(pose[:3, 3], world)
        clouds.append(world)
        cams.append(pose[:3, 3])
    return occupancy_grid(np.concatenate(clouds), rays, np.array(cams))


@pytest.fixture(scope="module")
def box_grid():
    return _scan([BOX], [(0.2 * k, 0.0, 1.0) for k in range(3)])


def _cell(grid, x, y):
    """The cell at (x, y); outside the grid is unknown."""
    row, col = int(np.floor(y / grid.cell_m)) - grid.origin[1], int(np.floor(x / grid.cell_m)) - grid.origin[0]
    inside = 0 <= row < grid.cells.shape[0] and 0 <= col < grid.cells.shape[1]
    return grid.cells[row, col] if inside else UNKNOWN


def test_a_box_on_flat_ground_is_exactly_its_cells(box_grid):
    g = box_grid
    assert g.rig_height_m == pytest.approx(1.0, abs=1e-3)  # the camera 1 m above the ground it sees
    occ = np.argwhere(g.cells == OCCUPIED) + [g.origin[1], g.origin[0]]
    box = {(y, x) for y in range(30, 34) for x in range(10, 15)}  # 0.46 x 0.36 m at 10 cm: 5 x 4 cells
    occupied = {tuple(int(v) for v in c) for c in occ}
    assert occupied <= box  # nothing else stands
    assert {(30, x) for x in range(10, 15)} <= occupied  # its face towards the cameras, cell by cell
    assert all(g.cells[y - g.origin[1], x - g.origin[0]] != FREE for y, x in box)  # its top hides the ground
    for y in np.arange(1.45, 2.9, 0.1):  # the corridor from the nearest ground in view to the box: seen free
        assert _cell(g, 1.25, y) == FREE, y
    assert _cell(g, 1.25, 3.55) == UNKNOWN  # right behind the box: its shadow stays unknown
    assert _cell(g, 1.25, -1.0) == UNKNOWN  # behind the cameras
    h = g.height_m[30 - g.origin[1], 12 - g.origin[0]]
    assert h == pytest.approx(0.8, abs=0.01)


def test_rays_over_a_high_crown_do_not_free_what_lies_under_it():
    """A 'crown' (a slab from 1.5 to 2.5 m, above the 1 m rig) over the corridor: the rays that end on it
    climb above the rig and are cut there, so the cells under the slab come only from the rays below it."""
    crown = (0.5, 2.0, 1.5, 2.0, 3.0, 2.5)
    g = _scan([crown], [(0.0, 0.0, 1.0)])
    assert not (g.cells == OCCUPIED).any()  # above the rig: not an obstacle for it
    assert _cell(g, 1.25, 2.5) == FREE  # the ground under it is seen, below the slab


def test_ros_map_files_read_back(tmp_path, box_grid):
    files = write_ros_map(tmp_path, box_grid)
    assert files == ["map.pgm", "map.yaml"]
    cells, meta = read_ros_map(tmp_path / "map.yaml")
    np.testing.assert_array_equal(cells, box_grid.cells)
    assert meta["resolution"] == pytest.approx(0.1) and meta["negate"] == 0 and meta["mode"] == "trinary"
    assert meta["origin"][:2] == pytest.approx([box_grid.origin[0] * 0.1, box_grid.origin[1] * 0.1])
    header = (tmp_path / "map.pgm").read_bytes()[:20].split(b"\n")
    assert header[0] == b"P5" and header[1] == f"{cells.shape[1]} {cells.shape[0]}".encode()
    write_height_raster(tmp_path, box_grid)
    import cv2  # the PNG is 16-bit

    mm = cv2.imread(str(tmp_path / "map_height.png"), cv2.IMREAD_UNCHANGED)[::-1]
    assert mm.dtype == np.uint16 and mm[30 - box_grid.origin[1], 12 - box_grid.origin[0]] == pytest.approx(800, abs=10)
    meta = json.loads((tmp_path / "map_height.json").read_text())
    assert meta["cells"]["occupied"] == int((box_grid.cells == OCCUPIED).sum())
    assert meta["rig_height_m"] == pytest.approx(1.0, abs=1e-3)


def test_score_against_truth(box_grid):
    perfect = score_occupancy(box_grid, box_grid, np.array([[1.25, 3.2, 0.0, 0.2], [9.0, -9.0, 0.0, 0.1]]))
    assert perfect["free_called_free"] == 1.0 and perfect["occupied_called_occupied"] == 1.0
    assert perfect["trunks_in_view"] == 1 and perfect["trunks_called_occupied"] == 1.0
    empty = _scan([], [(0.2 * k, 0.0, 1.0) for k in range(3)])  # the same view without the box
    missed = score_occupancy(empty, box_grid)
    assert missed["occupied_called_occupied"] == 0.0 and missed["occupied_called_free"] == 1.0
    assert missed["free_called_free"] > 0.99


def test_euroc_map_writes_the_grid(tmp_path):
    from hawkstereo.cli import main

    out = tmp_path / "euroc"
    data = shared("euroc_V1_01_easy_micro")
    assert main(["map", str(data), "--out", str(out), "--poses", "gt", "--frames", "0:8", "--no-progress"]) == 0
    summary = json.loads((out / "map.json").read_text())
    occ = summary["occupancy"]
    cells, meta = read_ros_map(out / "map.yaml")
    assert cells.shape[0] * cells.shape[1] == occ["free"] + occ["occupied"] + occ["unknown"]
    assert occ["free"] > 0 and occ["occupied"] > 0
    assert 0 < occ["rig_height_m"] < 4  # the camera above the lowest surface it sees, within the room's height
    for name in ("map.pgm", "map.yaml", "map_height.png", "map_height.json"):
        assert name in summary["files"] and (out / name).is_file()


def test_the_ground_is_the_centre_of_a_noisy_ground_layer_not_its_low_tail():
    """Stereo depth noise spreads the ground into a layer; the ground is its centre. The 5th percentile used
    before sat 1.6 sigma low (here 10 cm), which lifted the ground's own noise into the trunk and obstacle bands."""
    from hawkstereo.mapping.occupancy import LocalGround

    rng = np.random.default_rng(3)
    xy = rng.uniform(0, 6, (60_000, 2))
    ground = np.c_[xy, 0.3 + 0.05 * xy[:, 0] + rng.normal(0, 0.06, len(xy))]  # a 5 % slope, 6 cm noise
    post = np.c_[np.full((3000, 2), 2.5) + rng.normal(0, 0.05, (3000, 2)), rng.uniform(0.3, 2.0, 3000)]
    g = LocalGround(np.concatenate([ground, post]))
    probe = rng.uniform(0.5, 5.5, (200, 2))
    err = g.at(probe) - (0.3 + 0.05 * probe[:, 0])
    # within the slope across a 1 m tile (+-2.5 cm) and the mode's scatter; the old estimate: -0.1 m
    assert abs(np.median(err)) < 0.01 and np.abs(err).max() < 0.05
