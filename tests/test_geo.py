"""The map on the Earth (mapping/geo.py): exact round trips of the local frame through WGS84, a LAS whose CRS
laspy reads back, GeoJSON of the trunks, and Karlsruhe's INS frame, which is the UTM grid."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import shared
from hawkstereo.errors import HawkStereoError
from hawkstereo.mapping import geo
from hawkstereo.mapping.trunks import Trunk
from hawkstereo.sequences.base import GeoOrigin

pyproj = pytest.importorskip("pyproj", reason="georeferencing needs pyproj (a dependency since issue 18)")

OFFSETS = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 0.0], [0.0, 100.0, 0.0], [-250.5, 730.25, 12.0], [3e3, -2e3, -5.0]])


@pytest.mark.parametrize("axes", ["enu", "utm"])
@pytest.mark.parametrize("where", [(49.0114, 8.3642, 115.9), (-33.9, 151.2, 40.0), (64.1, -21.9, 0.0)])
def test_local_offsets_round_trip_through_lon_lat_within_a_millimetre(axes, where):
    origin = GeoOrigin(*where, axes=axes)
    lon, lat, h = geo.to_geodetic(origin, OFFSETS)
    assert lon[0] == pytest.approx(where[1], abs=1e-12) and lat[0] == pytest.approx(where[0], abs=1e-12)
    back = geo.from_geodetic(origin, lon, lat, h)
    assert np.abs(back - OFFSETS).max() < 1e-3


def test_enu_axes_are_east_north_up():
    origin = GeoOrigin(49.0, 8.0, 100.0)
    lon, lat, h = geo.to_geodetic(origin, [[0.0, 1000.0, 0.0], [1000.0, 0.0, 0.0]])
    geod = pyproj.Geod(ellps="WGS84")
    az, _, dist = geod.inv([8.0, 8.0], [49.0, 49.0], lon, lat)
    np.testing.assert_allclose(az, [0.0, 90.0], atol=0.01)  # north, then east (the tangent plane's)
    np.testing.assert_allclose(dist, 1000.0, atol=0.2)  # a straight 1 km in the plane is the geodesic's +-0.2 m
    assert h[0] == pytest.approx(100.0 + 1000.0**2 / (2 * 6.37e6), abs=0.01)  # the plane rises off the ellipsoid


def test_utm_zone_and_grid_offsets():
    assert geo.utm_epsg(GeoOrigin(49.0, 8.36, 0.0)) == 32632
    assert geo.utm_epsg(GeoOrigin(-33.9, 151.2, 0.0)) == 32756
    origin = GeoOrigin(49.0, 8.36, 110.0, axes="utm")
    utm = geo.to_utm(origin, OFFSETS)
    np.testing.assert_allclose(utm - utm[0], OFFSETS - OFFSETS[0], atol=1e-9)  # the grid itself
    assert utm[0, 2] == 110.0


def test_bad_origin_is_refused():
    with pytest.raises(HawkStereoError, match="axes"):
        GeoOrigin(49.0, 8.0, 0.0, axes="ned")
    with pytest.raises(HawkStereoError, match="latitude within"):
        GeoOrigin(89.0, 8.0, 0.0)


def test_las_carries_its_crs(tmp_path):
    import laspy

    from hawkstereo.mapping.export import write_las

    origin = GeoOrigin(49.0114, 8.3642, 115.9)
    xyz, crs = geo.las_frame(origin, OFFSETS)
    write_las(tmp_path / "m.las", xyz, np.arange(5.0), crs=crs)
    las = laspy.read(tmp_path / "m.las")
    assert las.header.parse_crs().to_epsg() == 32632
    np.testing.assert_allclose(np.column_stack([las.x, las.y, las.z]), xyz, atol=6e-4)  # mm scale
    lon, lat = pyproj.Transformer.from_crs(32632, 4326, always_xy=True).transform(las.x, las.y)
    np.testing.assert_allclose(geo.from_geodetic(origin, lon, lat, las.z), OFFSETS, atol=2e-3)


def test_geojson_of_trunks_is_lon_lat(tmp_path):
    origin = GeoOrigin(49.0, 8.0, 100.0)
    trunks = [Trunk(0.0, 0.0, -1.0, 0.1, 40), Trunk(0.0, 111.0, 0.0, 0.12, 50, 2.0, 3, 0.9)]
    geo.write_geojson(tmp_path / "t.geojson", origin, trunks)
    doc = json.loads((tmp_path / "t.geojson").read_text())
    assert doc["type"] == "FeatureCollection" and len(doc["features"]) == 2
    (lon0, lat0, h0), (lon1, lat1, _) = (f["geometry"]["coordinates"] for f in doc["features"])
    assert (lon0, lat0, h0) == pytest.approx((8.0, 49.0, 99.0), abs=1e-9)
    assert lon1 == pytest.approx(8.0, abs=1e-9) and lat1 - 49.0 == pytest.approx(111.0 / 111_215, rel=1e-3)
    props = doc["features"][1]["properties"]
    assert props["radius_m"] == 0.12 and props["n_frames"] == 3 and props["trunk"] == 1
    assert geo.trunks_geojson(origin, []) == {"type": "FeatureCollection", "features": []}


def test_a_bad_origin_in_sequence_json_names_the_field(tmp_path):
    from hawkstereo.sequences import open_sequence
    from test_map import plane_sequence

    plane_sequence(tmp_path / "seq")
    (tmp_path / "seq" / "sequence.json").write_text(json.dumps({"geo_origin": {"lat_deg": 49.0, "lon_deg": 8.0}}))
    with pytest.raises(HawkStereoError, match="sequence.json field 'geo_origin' must be an object with lat_deg"):
        open_sequence(tmp_path / "seq")


def test_a_folder_sequence_with_an_origin_writes_both(tmp_path):
    import laspy

    from hawkstereo.cli import main
    from test_map import plane_sequence

    plane_sequence(tmp_path / "seq")
    origin = {"lat_deg": -33.9, "lon_deg": 151.2, "alt_m": 40.0, "axes": "enu"}
    (tmp_path / "seq" / "sequence.json").write_text(json.dumps({"geo_origin": origin}))
    out = tmp_path / "map"
    assert main(["map", str(tmp_path / "seq"), "--out", str(out), "--trunks", "--no-progress"]) == 0
    summary = json.loads((out / "map.json").read_text())
    assert summary["georeference"]["las_crs"] == "EPSG:32756" and "trunks.geojson" in summary["files"]
    assert json.loads((out / "trunks.geojson").read_text())["features"] == []  # a wall: no trunk
    las = laspy.read(out / "map.las")
    assert las.header.parse_crs().to_epsg() == 32756
    lon, lat = pyproj.Transformer.from_crs(32756, 4326, always_xy=True).transform(las.x, las.y)
    local = geo.from_geodetic(GeoOrigin(**origin), lon, lat, las.z)
    import open3d as o3d

    ply = np.asarray(o3d.io.read_point_cloud(str(out / "map.ply")).points)
    assert np.abs(np.sort(local, axis=0) - np.sort(ply, axis=0)).max() < 2e-3  # the same map, on the Earth


def test_karlsruhe_ins_frame_is_the_utm_grid():
    from hawkstereo.sequences import open_sequence

    root = shared("karlsruhe_2010_03_09_drive_0023")
    seq = open_sequence(root)
    ins = np.loadtxt(root / "insdata.txt")[[int(p.stem[3:]) for p in seq.left_paths]]  # I1_000012.png: row 12
    assert seq.geo_origin.axes == "utm" and seq.geo_origin.lat_deg == ins[0, 1]
    # every frame's INS lat/lon, put through the origin's frame, is the frame's pose (the reader's x, y, z)
    local = geo.from_geodetic(seq.geo_origin, ins[:, 2], ins[:, 1], ins[:, 3])
    positions = seq.truth_poses[:, :3, 3]
    assert np.abs(local - positions).max() < 1e-3  # docs/map.md: "agree to 1 mm over the drive"
    # a tangent plane's east-north would turn from them by UTM's grid convergence there (docs/map.md: 0.48 deg)
    o = seq.geo_origin
    enu = geo.from_geodetic(GeoOrigin(o.lat_deg, o.lon_deg, o.alt_m, "enu"), ins[:, 2], ins[:, 1], ins[:, 3])
    turn = np.degrees(np.arctan2(enu[-1, 1], enu[-1, 0]) - np.arctan2(positions[-1, 1], positions[-1, 0]))
    assert turn == pytest.approx(0.48, abs=0.01)
