"""Orchard rows from trunk positions (mapping/rows.py): exact answers on made-up layouts, and the files the map
command writes beside trunks.csv."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from hawkstereo.mapping.rows import (
    ROWS_HEADER,
    analyse,
    fit_rows,
    rows_summary,
    score_rows,
    tree_measures,
    write_rows,
)
from hawkstereo.mapping.trunks import Trunk


def grid(rows=(0.0, 4.0), spacing=2.0, n=8, angle_deg=0.0, drop=(), jitter=0.0, seed=0):
    """Trunks along rows at across-row offsets ``rows``, rotated by ``angle_deg``; ``drop``: (row, k) left out."""
    rng = np.random.default_rng(seed)
    d = np.array([np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))])
    nrm = np.array([-d[1], d[0]])
    pts = [d * (k * spacing) + nrm * off for r, off in enumerate(rows) for k in range(n) if (r, k) not in drop]
    return np.array(pts) + rng.normal(0, jitter, (len(pts), 2))


def test_two_straight_rows():
    layout = fit_rows(grid())
    assert len(layout.rows) == 2 and not layout.lone and not layout.reason
    assert layout.direction_deg() == pytest.approx(0.0, abs=1e-9)
    assert layout.row_spacings() == pytest.approx([4.0])
    assert all(r.spacing_m == pytest.approx(2.0) and not r.missing for r in layout.rows)


def test_a_missing_tree_is_placed_in_its_gap():
    layout = fit_rows(grid(drop=[(1, 3)]))
    assert [len(r.missing) for r in layout.rows] == [0, 1]
    np.testing.assert_allclose(layout.missing_xy(), [[6.0, 4.0]], atol=1e-9)
    two = fit_rows(grid(n=10, drop=[(0, 4), (0, 5)]))  # a gap of 3 spacings: 2 trees
    np.testing.assert_allclose(two.missing_xy(), [[8.0, 0.0], [10.0, 0.0]], atol=1e-9)


def test_a_short_row_judges_its_gaps_by_the_other_rows():
    # 3 trees 2 m and 6 m apart: their own median (4 m) would hide the gap; the 5-tree row's 2 m shows 2 missing
    xy = np.vstack([grid(rows=(0.0,), n=5), [[0.0, 4.0], [2.0, 4.0], [8.0, 4.0]]])
    layout = fit_rows(xy)
    assert [r.spacing_m for r in layout.rows] == pytest.approx([2.0, 2.0])
    np.testing.assert_allclose(layout.missing_xy(), [[4.0, 4.0], [6.0, 4.0]], atol=1e-9)


def test_no_spacing_no_missing_trees_and_long_gaps_are_not_filled():
    # a false trunk 0.4 m beside a true one among 5 trees: no 3 steps agree, so no gap is judged
    stray = fit_rows([[0.0, 0.0], [0.4, 0.0], [2.0, 0.0], [7.0, 0.0], [9.5, 0.0]])
    assert stray.rows[0].spacing_m is None and stray.missing_xy().shape == (0, 2)
    # a gap of 6 spacings in a regular row: an unseen stretch, not 5 dead trees
    long = fit_rows(grid(rows=(0.0,), n=12, drop=[(0, k) for k in range(3, 8)]))
    assert long.rows[0].spacing_m == 2.0 and long.rows[0].long_gaps == 1 and len(long.missing_xy()) == 0
    assert rows_summary(long, [])["long_gaps"] == 1


@pytest.mark.parametrize("angle", [17.0, 63.5, 151.0])
def test_a_tilted_row_direction(angle):
    layout = fit_rows(grid(rows=(0.0, 3.5, 7.0), spacing=1.5, n=10, angle_deg=angle, drop=[(2, 6)]))
    assert layout.direction_deg() == pytest.approx(angle, abs=1e-6)
    assert layout.row_spacings() == pytest.approx([3.5, 3.5], abs=1e-6)
    assert len(layout.missing_xy()) == 1


def test_noisy_rows_keep_their_spacing():
    layout = fit_rows(grid(rows=(0.0, 4.0, 8.0), n=12, angle_deg=30.0, jitter=0.1, seed=3))
    assert abs(layout.direction_deg() - 30.0) < 1.0
    assert layout.row_spacings() == pytest.approx([4.0, 4.0], abs=0.15)
    assert layout.missing_xy().shape == (0, 2)


def test_one_row_only():
    layout = fit_rows(grid(rows=(0.0,), angle_deg=90.0))
    assert len(layout.rows) == 1 and layout.row_spacings() == []
    assert layout.direction_deg() == pytest.approx(90.0)


def test_no_trunks_and_lone_trunks():
    assert fit_rows(np.zeros((0, 2))).reason.startswith("0 trunk")
    one = fit_rows([[1.0, 2.0]])
    assert one.direction is None and one.lone == [0]
    far = fit_rows([[0.0, 0.0], [50.0, 0.0]])  # no pair within reach: no direction
    assert far.direction is None and "within" in far.reason


def test_tree_height_and_canopy_width():
    # two trunks 4 m apart on a row along y; a crown box 1.2 m across x, 0.8 m along y, from 1 to 2.5 m
    rng = np.random.default_rng(0)
    crown = rng.uniform([-0.6, -0.4, 1.0], [0.6, 0.4, 2.5], (4000, 3))
    points = np.vstack([crown, crown + (0, 4, 0), rng.uniform([-3, -3, 0], [3, 7, 0.02], (3000, 3))])
    trunks = np.array([[0.0, 0.0, 0.0], [0.0, 4.0, 0.0], [20.0, 0.0, 0.0]])
    m = tree_measures(trunks, points, direction=np.array([0.0, 1.0]))
    assert m[0]["height_m"] == pytest.approx(2.47, abs=0.02)
    assert m[0]["canopy_across_m"] == pytest.approx(1.08, abs=0.03)  # 90 % of 1.2 m
    assert m[1]["canopy_along_m"] == pytest.approx(0.72, abs=0.03)
    assert m[2]["height_m"] is None and m[2]["canopy_points"] == 0  # nothing seen there


def test_files_written_with_headers_even_when_empty(tmp_path):
    layout, trees = analyse([], np.zeros((0, 3)))
    write_rows(tmp_path, [], layout, trees)
    assert (tmp_path / "rows.csv").read_text() == ROWS_HEADER + "\n"
    doc = json.loads((tmp_path / "trees.json").read_text())
    assert doc["trees"] == [] and doc["missing"] == [] and "a row needs" in doc["reason"]

    xy = grid(drop=[(0, 2)])
    trunks = [Trunk(x, y, 0.0, 0.1, 50) for x, y in xy]
    layout, trees = analyse(trunks, np.zeros((0, 3)))
    write_rows(tmp_path, trunks, layout, trees)
    table = list(csv.DictReader((tmp_path / "rows.csv").open()))
    assert [int(r["n_trees"]) for r in table] == [7, 8] and table[0]["missing_trees"] == "1"
    assert float(table[0]["spacing_to_next_row_m"]) == pytest.approx(4.0) and table[1]["spacing_to_next_row_m"] == ""
    doc = json.loads((tmp_path / "trees.json").read_text())
    assert len(doc["trees"]) == 15 and doc["missing"][0]["x"] == pytest.approx(4.0)
    assert doc["missing"][0]["between_trunks"] == [1, 2]


def test_score_against_truth():
    truth = grid(rows=(0.0, 4.0, 8.0), n=10, drop=[(1, 4), (2, 7)])
    found = fit_rows(truth[[i for i in range(len(truth)) if i != 3]])  # one more tree missed by the map
    s = score_rows(found, truth)
    assert s["direction_error_deg"] == pytest.approx(0.0, abs=1e-6)
    assert s["row_spacing_error_m"]["each"] == pytest.approx([0.0, 0.0], abs=1e-9)
    assert s["row_offset_error_median_m"] == pytest.approx(0.0, abs=1e-9)
    # the map saw rows 0 and 2 only: their spacing is compared with the true 8 m, not the planting's 4 m
    outer = fit_rows(truth[np.abs(truth[:, 1] - 4.0) > 1])
    assert score_rows(outer, truth)["row_spacing_error_m"]["each"] == pytest.approx([0.0], abs=1e-9)
    assert s["missing"] == {"truth": 2, "found": 3, "matched": 2, "share_found": 1.0, "found_not_in_truth": 1}
    hidden = np.ones(len(truth), bool)
    hidden[-2] = False  # a truth gap next to a trunk the camera never saw is not counted
    assert score_rows(found, truth, hidden)["missing"]["truth"] == 1


def test_rows_of_a_ray_cast_orchard_map():
    """Two rows 5 m apart seen from the aisle between them (exact ray-cast depth fused into the voxel map, trunks
    detected over the local ground): the rows, their spacing and the one tree left out are found."""
    from hawkstereo.geometry import backproject
    from hawkstereo.mapping.fusion import VoxelMap
    from hawkstereo.mapping.occupancy import LocalGround
    from hawkstereo.mapping.trunks import detect_trunks
    from hawkstereo.synth.raycast import RaycastOrchard, camera, depth_image, looking, orchard_row
    from hawkstereo.transforms import transform_points

    full = orchard_row(20.0, spacing_m=2.5, rows=(-2.5, 2.5), seed=1)
    gone = full.trees[3]  # row y = -2.5, x = 8.75
    orchard = RaycastOrchard([t for t in full.trees if t is not gone], full.extent)
    calib, scene, vmap, views = camera(320, 200, 220.6), orchard.scene(), VoxelMap(0.05), []
    for x in np.arange(0.0, 20.0, 2.0):
        for yaw in (90.0, -90.0):
            pose = looking((x, 0.0, 1.0), yaw, 5.0)
            z = depth_image(scene, calib, pose)
            r, c = np.nonzero(np.isfinite(z) & (z < 7.0))
            vmap.integrate(transform_points(pose, backproject(r, c, z[r, c], calib)), np.full(len(r), 128.0))
            views.append(pose[:3, 3])
    xyz, _, seen = vmap.points(2)
    trunks = detect_trunks(xyz, viewpoints=np.array(views), local_ground=LocalGround(xyz), frames=seen)
    layout, trees = analyse(trunks, xyz)
    assert len(layout.rows) == 2 and abs(layout.direction_deg() % 180) < 1.0
    assert layout.row_spacings()[0] == pytest.approx(5.0, abs=0.1)
    np.testing.assert_allclose(layout.missing_xy(), [[gone.x, gone.y]], atol=0.3)
    truth = np.array([[t.x, t.y, t.height + 1.8 * t.crown_m] for t in orchard.trees])  # x, y, crown top
    measured = [(tr, m["height_m"]) for tr, m in zip(trunks, trees) if m["height_m"] is not None]
    top = lambda tr: truth[np.argmin(np.hypot(truth[:, 0] - tr.x, truth[:, 1] - tr.y)), 2]  # noqa: E731
    assert measured and all(h <= top(tr) + 0.05 for tr, h in measured)  # seen from below: at most the top
