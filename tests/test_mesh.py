"""The TSDF mesh (mapping/mesh.py): a wall at a known distance, meshed where it is, written and read back."""

from __future__ import annotations

import numpy as np
import pytest

from hawkstereo.geometry import backproject
from hawkstereo.mapping.mesh import TsdfMesh
from hawkstereo.synth.raycast import camera, looking
from hawkstereo.transforms import invert, transform_points


def test_a_wall_seen_by_three_frames_is_meshed_where_it_is(tmp_path):
    import open3d as o3d

    calib = camera(160, 100, 110.0)
    tsdf = TsdfMesh(0.05)
    rows, cols = (a.ravel() for a in np.mgrid[0:100, 0:160])
    for k in range(3):
        pose = looking((0.1 * k, 0.0, 1.0), 90.0)
        cam = backproject(rows, cols, np.full(rows.size, 3.0), calib)
        tsdf.integrate(cam, np.full(len(cam), 200.0), pose, calib)
    assert tsdf.write(tmp_path / "map_mesh.ply") > 1000
    mesh = o3d.io.read_triangle_mesh(str(tmp_path / "map_mesh.ply"))
    v = np.asarray(mesh.vertices)
    np.testing.assert_allclose(transform_points(invert(looking((0.0, 0.0, 1.0), 90.0)), v)[:, 2], 3.0, atol=0.01)
    assert np.asarray(mesh.vertex_colors).mean() == pytest.approx(200 / 255, abs=0.01)
    # one frame alone is below the two-frame weight: nothing to write
    lone = TsdfMesh(0.05)
    lone.integrate(backproject(rows, cols, np.full(rows.size, 3.0), calib), np.zeros(rows.size), pose, calib)
    assert lone.write(tmp_path / "none.ply") == 0 and not (tmp_path / "none.ply").exists()
