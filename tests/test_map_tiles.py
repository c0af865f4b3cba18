"""A map built in tiles (runs of frames fused on their own, merged by the engines' ``absorb``) against the map
of the same frames fused in one run: exact where the docs say it is, and the refusals where it cannot be."""

from __future__ import annotations

import numpy as np
import pytest

from hawkstereo.errors import HawkStereoError
from hawkstereo.sequences import open_sequence
from test_map import plane_sequence


def _sorted(result):
    from hawkstereo.mapping.fusion import voxel_keys

    # the hash map lists its voxels in no fixed order; a centroid rounded onto its voxel's upper face shares the
    # next voxel's key, so the coordinates break ties
    x, y, z = result.xyz.T
    order = np.lexsort((z, y, x, voxel_keys(result.xyz, 0.05)))
    return result.xyz[order], result.n_frames[order], result.intensity[order]


def _cells(rays):
    cells, low = rays.state()
    order = np.lexsort(cells.T)
    return cells[order], low[order]


@pytest.fixture()
def plane(tmp_path):
    plane_sequence(tmp_path / "seq", frames=6)
    (tmp_path / "seq" / "left" / "0004.png").write_bytes(b"not a png")
    return open_sequence(tmp_path / "seq")


def test_tiles_merge_to_the_one_run_map(plane):
    """Without carving (the one thing tiles lose), the merged tiles are the one-run map: the same voxels seen
    by the same number of frames, the same centroids (float32 sums added in another order), the same 2D rays
    and the same TSDF surface; the corrupt frame is skipped in its tile and reported."""
    from hawkstereo.mapping.build import MapConfig, build_map

    one = build_map(plane, MapConfig(carve_range_m=0))
    tiled = build_map(plane, MapConfig(carve_range_m=0, tile_frames=2))
    (xyz1, seen1, grey1), (xyz2, seen2, grey2) = _sorted(one), _sorted(tiled)
    assert len(xyz1) > 500 and seen1.max() >= 3  # voxels seen across tiles (frames 0-5 in tiles of 2)
    np.testing.assert_array_equal(seen2, seen1)
    np.testing.assert_allclose(xyz2, xyz1, atol=1e-6)
    np.testing.assert_allclose(grey2, grey1, atol=1e-3)
    for a, b in zip(_cells(tiled.free_rays), _cells(one.free_rays)):
        np.testing.assert_array_equal(a, b)
    (k1, (t1, w1, c1)), n1 = one.tsdf.state()
    (k2, (t2, w2, c2)), n2 = tiled.tsdf.state()
    o1, o2 = np.lexsort(k1.T), np.lexsort(k2.T)
    np.testing.assert_array_equal(k2[o2], k1[o1])
    assert n1 == n2 == 5 and w1.max() >= 3
    np.testing.assert_array_equal(w2[o2], w1[o1])
    np.testing.assert_allclose(t2[o2], t1[o1], atol=1e-5)
    np.testing.assert_allclose(c2[o2], c1[o1], atol=1e-5)
    np.testing.assert_array_equal(np.isfinite(tiled.poses), np.isfinite(one.poses))
    assert [s["frame"] for s in tiled.skipped] == [s["frame"] for s in one.skipped] == [4]
    tiles = tiled.stats["tiles"]
    assert [(t["first_frame"], t["last_frame"], t["frames_used"]) for t in tiles] == [(0, 1, 2), (2, 3, 2), (4, 5, 1)]
    assert len(tiled.frames) == len(one.frames) == 5


def test_the_map_command_in_tiles_writes_the_map_and_its_tiles(plane, tmp_path):
    import json

    from hawkstereo.cli import main

    out = tmp_path / "map"
    assert main(["map", str(plane.root), "--out", str(out), "--tile-frames", "3", "--no-progress"]) == 0
    summary = json.loads((out / "map.json").read_text())
    assert [(t["first_frame"], t["last_frame"]) for t in summary["tiles"]] == [(0, 2), (3, 5)]
    assert summary["config"]["map"]["tile_frames"] == 3 and "2 tiles of up to 3 frames" in summary["depth_computed"]
    assert summary["frames_used"] == 5 and summary["frames_skipped"][0]["frame"] == 4
    assert (out / "map.ply").is_file() and (out / "map.pgm").is_file()


def test_carving_stays_within_a_tile(plane):
    """With carving on, a tile's rays carve only its own voxels: the tiled map carves at most what one run does."""
    from hawkstereo.mapping.build import MapConfig, build_map

    one = build_map(plane, MapConfig(mesh=False))
    tiled = build_map(plane, MapConfig(mesh=False, tile_frames=2))
    assert tiled.stats["voxels_total"] == one.stats["voxels_total"]
    assert tiled.stats["voxels_carved"] <= one.stats["voxels_carved"]


def test_map_dependent_poses_are_refused_in_tiles(plane, tmp_path, capsys):
    from hawkstereo.cli import main
    from hawkstereo.mapping.build import MapConfig, build_map

    for config in (MapConfig(poses="gt+icp", tile_frames=2), MapConfig(consistency=True, tile_frames=2)):
        with pytest.raises(HawkStereoError, match="--tile-frames"):
            build_map(plane, config)
    code = main(["map", str(plane.root), "--out", str(tmp_path / "m"), "--poses", "icp", "--tile-frames", "2"])
    assert code == 2 and "icp needs the map of every frame before each one" in capsys.readouterr().err
    assert not (tmp_path / "m").exists()


def test_a_tile_that_fails_whole_is_reported_and_the_rest_mapped(plane, monkeypatch):
    from hawkstereo.mapping import tiles
    from hawkstereo.mapping.build import MapConfig, build_map

    real = tiles.fuse_tile

    def flaky(seq, indices, *args, **kw):
        if indices[0] == 2:
            raise MemoryError("worker ran out of memory")
        return real(seq, indices, *args, **kw)

    monkeypatch.setattr(tiles, "fuse_tile", flaky)
    result = build_map(plane, MapConfig(mesh=False, tile_frames=2))
    failed = [s for s in result.skipped if "tile failed" in s["reason"]]
    assert [s["frame"] for s in failed] == [2, 3] and "MemoryError" in failed[0]["reason"]
    assert [f["frame"] for f in result.frames] == [0, 1, 5] and len(result.xyz) > 100
    assert "failed" in result.stats["tiles"][1]


@pytest.mark.slow
def test_tiles_on_two_dask_workers_are_the_in_process_tiles(plane):
    """Each tile matched and fused on a worker: the same merged map as the tiles fused here, voxel for voxel."""
    pytest.importorskip("distributed")
    from hawkstereo.mapping.build import MapConfig, build_map

    here = build_map(plane, MapConfig(mesh=False, tile_frames=2))
    there = build_map(plane, MapConfig(mesh=False, tile_frames=2, scheduler="processes", workers=2))
    assert "2 worker processes" in there.stats["depth_computed"] and "3 tiles" in there.stats["depth_computed"]
    for a, b in zip(_sorted(there), _sorted(here)):
        np.testing.assert_array_equal(a, b)
    assert [s["frame"] for s in there.skipped] == [4]
