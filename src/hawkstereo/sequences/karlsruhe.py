"""KIT Karlsruhe stereo sequences (Geiger et al.): rectified ``images/I1_*.png`` (left) and
``I2_*.png`` (right), ``calib.txt`` (``P1_roi``/``P2_roi`` for the rectified, cropped images) and
``insdata.txt`` with one GPS/INS row per frame: timestamp(ns) lat lon alt x y z roll pitch yaw.

Poses: position from the INS's metric x, y, z (taken relative to the first frame, so the map
starts at the origin) and heading from ``yaw``. The ``pitch`` column of the published files is
not a vehicle pitch (about 119 deg, with jumps to 0), so roll and pitch are taken as level: the
car drives on a road. The camera is assumed to look forward along the INS heading, level, at the
INS origin (the extrinsics are not published); `hawkstereo bench map` measures how consistent the
frames are under these poses. The first frame's latitude, longitude and altitude are the map's `GeoOrigin`
(trunks.geojson, map.las in UTM).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hawkstereo.errors import HawkStereoError
from hawkstereo.sequences.base import GeoOrigin, StereoSequence, read_numeric_csv


def is_karlsruhe(root: Path) -> bool:
    return (root / "insdata.txt").is_file() and (root / "calib.txt").is_file() and (root / "images").is_dir()


def read_karlsruhe(root: Path) -> StereoSequence:
    from scipy.spatial.transform import Rotation

    from hawkstereo.calib import load_karlsruhe_calib
    from hawkstereo.imageio import natural_key
    from hawkstereo.transforms import body_from_camera, make_pose

    root = Path(root)
    lefts = sorted((root / "images").glob("I1_*.png"), key=lambda p: natural_key(p.name))
    if not lefts:
        raise HawkStereoError(f"{root / 'images'} holds no I1_*.png frames")
    rights = [p.with_name("I2_" + p.name[3:]) for p in lefts]
    for r in rights:
        if not r.is_file():
            raise HawkStereoError(f"right frame {r} is missing")
    indices = [int(p.stem[3:]) for p in lefts]
    ins = read_numeric_csv(root / "insdata.txt", 10)
    if max(indices) >= len(ins):
        raise HawkStereoError(f"{root / 'insdata.txt'} has {len(ins)} rows; frame {max(indices)} has no INS pose")
    rows = ins[indices]
    origin = ins[indices[0], 4:7]
    # insdata's x, y are the UTM zone 32 grid (minus a constant): from lat/lon with pyproj they agree to 1 mm
    # over the drive, while a tangent plane's east-north turns 0.48 deg from them (UTM's grid convergence here)
    geo = GeoOrigin(*ins[indices[0], 1:4], axes="utm")
    T_bc = body_from_camera()
    poses = np.array([make_pose(Rotation.from_euler("z", r[9]).as_matrix(), r[4:7] - origin) @ T_bc for r in rows])
    return StereoSequence(
        name=root.name,
        root=root,
        layout="karlsruhe",
        calib=load_karlsruhe_calib(root / "calib.txt"),
        times_ns=rows[:, 0].astype(np.int64),
        left_paths=lefts,
        right_paths=rights,
        T_body_camera=T_bc,
        truth_poses=poses,
        truth_source="INS",
        geo_origin=geo,
        notes=["INS heading only (roll, pitch level); camera assumed forward-looking at the INS origin"],
    )
