"""A streaming voxel map: memory grows with the mapped volume, not with the number of frames.

Each voxel (a cube of ``voxel_m``) keeps inverse-variance weighted sums of the points that fell
in it, their intensity, and how many *frames* saw it. A voxel enters the map only when at least
``min_frames`` frames agree on it (multi-view consistency: a wrong match in one frame rarely
lands in the same voxel as the others'), then statistical outlier removal (Open3D) drops points
far from their neighbours. Storage is a sorted array of packed voxel keys with parallel arrays
of sums: merging a frame is a searchsorted and one insertion, no per-point Python.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_BITS = 21  # per axis: +-2^20 voxels, +-52 km at 5 cm
_OFFSET = 1 << (_BITS - 1)
# The voxel sizes a map may have (metres): 1 mm still spans +-1 km; above 10 m a voxel holds whole trees.
# Outside, 1e-30 overflows the keys and inf puts every point in one voxel (issue 20).
VOXEL_RANGE_M = (0.001, 10.0)


def check_voxel(voxel_m, name: str = "voxel size") -> float:
    """A voxel size within `VOXEL_RANGE_M`, or one line naming the allowed range."""
    from hawkstereo.errors import HawkStereoError

    low, high = VOXEL_RANGE_M
    if not (isinstance(voxel_m, (int, float)) and low <= voxel_m <= high):  # NaN and inf fail too
        raise HawkStereoError(f"{name} {voxel_m!r} m is outside the allowed range {low:g} .. {high:g} m")
    return float(voxel_m)


def voxel_keys(points: np.ndarray, voxel_m: float) -> np.ndarray:
    idx = np.floor(np.asarray(points, np.float64) / voxel_m).astype(np.int64) + _OFFSET
    if np.any((idx < 0) | (idx >= (1 << _BITS))):
        from hawkstereo.errors import HawkStereoError

        raise HawkStereoError(
            f"points lie beyond the map's extent ({_OFFSET * voxel_m / 1000:.0f} km); check the poses' units"
        )
    return (idx[:, 0] << (2 * _BITS)) | (idx[:, 1] << _BITS) | idx[:, 2]


@dataclass
class VoxelMap:
    voxel_m: float = 0.05
    keys: np.ndarray = None  # sorted int64
    weighted_xyz: np.ndarray = None  # sum of w * p, Nx3 float64
    weight: np.ndarray = None  # sum of w
    intensity: np.ndarray = None  # sum of w * grey
    n_points: np.ndarray = None  # int32
    n_frames: np.ndarray = None  # int32

    def __post_init__(self):
        self.voxel_m = check_voxel(self.voxel_m)
        if self.keys is None:
            self.keys = np.zeros(0, np.int64)
            self.weighted_xyz = np.zeros((0, 3))
            self.weight = np.zeros(0)
            self.intensity = np.zeros(0)
            self.n_points = np.zeros(0, np.int32)
            self.n_frames = np.zeros(0, np.int32)

    def __len__(self) -> int:
        return len(self.keys)

    @property
    def nbytes(self) -> int:
        return sum(
            a.nbytes for a in (self.keys, self.weighted_xyz, self.weight, self.intensity, self.n_points, self.n_frames)
        )

    def integrate(self, points_world: np.ndarray, intensity: np.ndarray, sigma_m: np.ndarray | None = None) -> None:
        """Add one frame's world-frame points (each frame counts once per voxel)."""
        if len(points_world) == 0:
            return
        pts = np.asarray(points_world, np.float64)
        w = np.ones(len(pts)) if sigma_m is None else 1.0 / np.maximum(np.asarray(sigma_m, np.float64), 1e-3) ** 2
        keys, inverse = np.unique(voxel_keys(pts, self.voxel_m), return_inverse=True)
        sums = np.stack([np.bincount(inverse, w * pts[:, a], len(keys)) for a in range(3)], axis=1)
        wsum = np.bincount(inverse, w, len(keys))
        isum = np.bincount(inverse, w * np.asarray(intensity, np.float64), len(keys))
        count = np.bincount(inverse, minlength=len(keys)).astype(np.int32)
        pos = np.searchsorted(self.keys, keys)
        found = pos < len(self.keys)
        found[found] = self.keys[pos[found]] == keys[found]
        at = pos[found]
        self.weighted_xyz[at] += sums[found]
        self.weight[at] += wsum[found]
        self.intensity[at] += isum[found]
        self.n_points[at] += count[found]
        self.n_frames[at] += 1
        new = ~found
        where = pos[new]  # insertion points keep the keys sorted
        self.keys = np.insert(self.keys, where, keys[new])
        self.weighted_xyz = np.insert(self.weighted_xyz, where, sums[new], axis=0)
        self.weight = np.insert(self.weight, where, wsum[new])
        self.intensity = np.insert(self.intensity, where, isum[new])
        self.n_points = np.insert(self.n_points, where, count[new])
        self.n_frames = np.insert(self.n_frames, where, np.ones(int(new.sum()), np.int32))

    def points(self, min_frames: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Voxel centroids (weighted), mean intensity (0-255) and frame counts of voxels seen by ``min_frames``."""
        keep = self.n_frames >= min_frames
        w = self.weight[keep]
        xyz = self.weighted_xyz[keep] / w[:, None]
        return xyz, self.intensity[keep] / w, self.n_frames[keep]


def remove_outliers(xyz: np.ndarray, neighbours: int = 20, std_ratio: float = 2.0) -> np.ndarray:
    """Boolean mask of the points Open3D's statistical outlier removal keeps."""
    import open3d as o3d

    keep = np.zeros(len(xyz), bool)
    if len(xyz) <= neighbours:
        keep[:] = True
        return keep
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(xyz, np.float64)))
    _, index = pcd.remove_statistical_outlier(nb_neighbors=neighbours, std_ratio=std_ratio)
    keep[np.asarray(index, int)] = True
    return keep
