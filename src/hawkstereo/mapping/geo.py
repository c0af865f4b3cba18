"""The map on the Earth (issue 18, item 5): a recording with GNSS (`sequences.base.GeoOrigin`) gets
``trunks.geojson`` (WGS84 longitude, latitude) and a ``map.las`` in the UTM zone of its origin with that CRS
in the file. Without GNSS both are skipped with one line in map.json, never a failed run.

Conversions are PROJ's (pyproj), exact to PROJ's precision: ``"enu"`` axes are the local tangent plane at the
origin (PROJ's ``topocentric`` on the WGS84 ellipsoid), ``"utm"`` axes are the UTM grid offset to the origin
(Karlsruhe's INS). Heights are the recording's altitude plus the map's z.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hawkstereo.sequences.base import GeoOrigin


def utm_epsg(origin: GeoOrigin) -> int:
    """EPSG code of the WGS84 / UTM zone of the origin (326zz north, 327zz south; standard zones, no
    Norway/Svalbard exceptions)."""
    zone = int((origin.lon_deg + 180.0) // 6.0) % 60 + 1
    return (32600 if origin.lat_deg >= 0 else 32700) + zone


def _topocentric(origin: GeoOrigin):
    """Geodetic (lon, lat deg, h) <-> local ENU at the origin."""
    from pyproj import Transformer

    o = origin
    return Transformer.from_pipeline(
        "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad +step +proj=cart +ellps=WGS84 "
        f"+step +proj=topocentric +ellps=WGS84 +lat_0={o.lat_deg!r} +lon_0={o.lon_deg!r} +h_0={o.alt_m!r}"
    )


def _utm(origin: GeoOrigin):
    from pyproj import Transformer

    return Transformer.from_crs("EPSG:4326", f"EPSG:{utm_epsg(origin)}", always_xy=True)


def to_geodetic(origin: GeoOrigin, xyz) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Longitude, latitude (deg, WGS84) and height (m) of world-frame points (Nx3)."""
    p = np.asarray(xyz, np.float64).reshape(-1, 3)
    if origin.axes == "enu":
        lon, lat, h = _topocentric(origin).transform(p[:, 0], p[:, 1], p[:, 2], direction="INVERSE")
        return np.asarray(lon), np.asarray(lat), np.asarray(h)
    utm = _utm(origin)
    e0, n0 = utm.transform(origin.lon_deg, origin.lat_deg)
    lon, lat = utm.transform(e0 + p[:, 0], n0 + p[:, 1], direction="INVERSE")
    return np.asarray(lon), np.asarray(lat), origin.alt_m + p[:, 2]


def from_geodetic(origin: GeoOrigin, lon, lat, h) -> np.ndarray:
    """World-frame points (Nx3) of geodetic positions: the inverse of `to_geodetic`."""
    lon, lat, h = (np.asarray(v, np.float64).ravel() for v in (lon, lat, h))
    if origin.axes == "enu":
        return np.column_stack(_topocentric(origin).transform(lon, lat, h))
    utm = _utm(origin)
    e0, n0 = utm.transform(origin.lon_deg, origin.lat_deg)
    e, n = utm.transform(lon, lat)
    return np.column_stack([np.asarray(e) - e0, np.asarray(n) - n0, h - origin.alt_m])


def to_utm(origin: GeoOrigin, xyz) -> np.ndarray:
    """Easting, northing (m, the origin's UTM zone) and height of world-frame points."""
    p = np.asarray(xyz, np.float64).reshape(-1, 3)
    utm = _utm(origin)
    e0, n0 = utm.transform(origin.lon_deg, origin.lat_deg)
    if origin.axes == "utm":  # the grid itself: an offset, exact
        return np.column_stack([e0 + p[:, 0], n0 + p[:, 1], origin.alt_m + p[:, 2]])
    lon, lat, h = to_geodetic(origin, p)
    e, n = utm.transform(lon, lat)
    return np.column_stack([e, n, h])


def las_frame(origin: GeoOrigin | None, xyz) -> tuple[np.ndarray, str | None]:
    """map.las's points and CRS: UTM with its EPSG code where there is an origin, else the local frame."""
    return (xyz, None) if origin is None else (to_utm(origin, xyz), f"EPSG:{utm_epsg(origin)}")


def trunks_geojson(origin: GeoOrigin, trunks) -> dict:
    """A GeoJSON FeatureCollection (RFC 7946: WGS84, [longitude, latitude, height]) of `trunks.Trunk`s, each
    with its trunks.csv row and local position as properties."""
    xyz = np.array([[t.x, t.y, t.z_base] for t in trunks], np.float64).reshape(-1, 3)
    lon, lat, h = to_geodetic(origin, xyz)
    features = []
    for i, t in enumerate(trunks):
        props = {"trunk": i, "radius_m": t.radius, "lean_deg": t.lean_deg, "n_points": t.n_points}
        props |= {"n_frames": t.n_frames, "confidence": t.confidence, "x_m": t.x, "y_m": t.y, "z_base_m": t.z_base}
        point = {"type": "Point", "coordinates": [float(lon[i]), float(lat[i]), float(h[i])]}
        features.append({"type": "Feature", "geometry": point, "properties": props})
    return {"type": "FeatureCollection", "features": features}


def georeference(seq) -> tuple[GeoOrigin | None, dict]:
    """The sequence's origin when its map can be put on the Earth, and map.json's ``georeference``: what was
    written in which CRS, or why not. The map's world is the truth's (the poses anchor to it) only where the
    recording has truth poses."""
    origin = seq.geo_origin
    if origin is None:
        return None, {
            "skipped": "the recording has no GNSS origin: trunks.geojson not written, map.las in the "
            "map's local frame without a CRS"
        }
    if seq.truth_poses is None:
        return None, {
            "skipped": "the recording has a GNSS origin but no poses in its frame: the map's own frame "
            "is not tied to it; map.las in the local frame without a CRS"
        }
    epsg = utm_epsg(origin)
    e0, n0, _ = to_utm(origin, np.zeros((1, 3)))[0]
    return origin, {
        "origin": {"lat_deg": origin.lat_deg, "lon_deg": origin.lon_deg, "alt_m": origin.alt_m, "axes": origin.axes},
        "las_crs": f"EPSG:{epsg}",
        "las_frame": f"UTM easting/northing (EPSG:{epsg}) and the recording's height; local (0, 0) is "
        f"E {e0:.3f} N {n0:.3f}",
        "geojson": "WGS84 longitude, latitude, height",
    }


def write_geojson(path: Path, origin: GeoOrigin, trunks) -> None:
    from hawkstereo.imageio import write_json

    write_json(path, trunks_geojson(origin, trunks), indent=1)
