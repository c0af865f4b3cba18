"""A streaming voxel map whose per-frame cost does not grow with the map (Open3D's hash map of voxel blocks).

Each voxel (a cube of ``voxel_m``) keeps inverse-variance weighted sums of the points that fell in it,
their intensity, and how many *frames* saw it. A voxel enters the map only when at least ``min_frames``
frames agree on it (multi-view consistency: a wrong match in one frame rarely lands in the same voxel as
the others'), then statistical outlier removal (Open3D) drops points far from their neighbours.

Storage: ``open3d.core.HashMap`` from block coordinates (``BLOCK`` ^ 3 voxels, 20 cm at 5 cm voxels) to dense
per-block arrays, the layout of Open3D's ``VoxelBlockGrid``. A frame touches a few thousand blocks, so its
cost is one sort of its own points and one hash lookup of its blocks, whatever the map's size (the sorted
array before this grew with ``np.insert``: 159 ms a frame at 1 M voxels, 362 ms at 4 M). The map near a
frame (`blocks_near`, the ICP target) is a hash lookup of the frame's blocks and their neighbours.
"""

from __future__ import annotations

import numpy as np

from hawkstereo.errors import HawkStereoError

_SHIFT = 2
BLOCK = 1 << _SHIFT  # voxels per block edge: 64 a block; a surface fills about a third (8^3 would waste 8x)
_BITS = 21  # per axis of a packed key: +-2^20 voxels, +-52 km at 5 cm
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


# per voxel: float32 [w*dx, w*dy, w*dz, w, w*grey] (offsets from the voxel's corner keep float32 exact
# anywhere on Earth) and int32 [frames that saw it, frames whose rays passed through it (mapping/freespace.py),
# the last frame that saw it]
_F, _I = 5, 3
_V = 3  # float32 sum over the frames that saw the voxel of (camera position - voxel corner): its mean viewpoint
_VOXEL_BYTES = 4 * (_F + _I + _V)


def voxel_coords(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """Integer voxel coordinates (int32 Nx3) of points."""
    f = np.floor(np.asarray(points, np.float64) * (1.0 / voxel_m))
    if f.size and (f.min() < -_OFFSET or f.max() >= _OFFSET):
        raise HawkStereoError(
            f"points lie beyond the map's extent ({_OFFSET * voxel_m / 1000:.0f} km); check the poses' units"
        )
    return f.astype(np.int32)


def voxel_keys(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """One int64 per point naming its voxel (equal keys = same voxel)."""
    return _pack(voxel_coords(points, voxel_m))


def _pack(idx: np.ndarray) -> np.ndarray:
    idx = idx.astype(np.int64) + _OFFSET
    return (idx[:, 0] << (2 * _BITS)) | (idx[:, 1] << _BITS) | idx[:, 2]


def _unpack(keys: np.ndarray) -> np.ndarray:
    mask = (1 << _BITS) - 1
    return (np.stack([(keys >> (2 * _BITS)) & mask, (keys >> _BITS) & mask, keys & mask], axis=1) - _OFFSET).astype(
        np.int32
    )


def _unique_inverse(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(keys, return_inverse=True)``, faster on a frame's points: neighbouring pixels mostly share
    a block, so the runs of equal keys are reduced before the sort."""
    starts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
    unique, inverse = np.unique(keys[starts], return_inverse=True)
    return unique, np.repeat(inverse.ravel(), np.diff(np.r_[starts, len(keys)]))


def _dilate(blocks: np.ndarray, steps: int) -> np.ndarray:
    """The unique blocks within ``steps`` blocks (Chebyshev) of ``blocks`` (int64 Nx3)."""
    r = np.arange(-steps, steps + 1)
    offsets = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
    return _unpack(np.unique(_pack((blocks[:, None, :] + offsets[None]).reshape(-1, 3))))


class VoxelMap:
    """``integrate`` frames of world points; ``points(min_frames)`` the fused map; ``blocks_near`` the map
    near some points. ``len`` = voxels seen, ``nbytes`` = memory held by the hash map."""

    def __init__(self, voxel_m: float = 0.05, capacity_blocks: int = 1 << 14):
        import open3d as o3d

        self.voxel_m = check_voxel(voxel_m)
        c = o3d.core
        n = BLOCK**3
        self._hash = c.HashMap(
            capacity_blocks,
            c.int32,
            (3,),
            [c.float32, c.int32, c.float32],
            [(n, _F), (n, _I), (n, _V)],
            c.Device("CPU:0"),
        )
        self._voxels = 0
        self.frames = 0  # frames integrated

    def __len__(self) -> int:
        return self._voxels

    @property
    def blocks(self) -> int:
        return int(self._hash.size())

    @property
    def nbytes(self) -> int:
        """Bytes the hash map holds: its capacity of blocks (keys and per-voxel values), allocated or not."""
        return int(self._hash.capacity()) * (12 + BLOCK**3 * _VOXEL_BYTES)

    def _values(self):
        return self._hash.value_tensor(0).numpy(), self._hash.value_tensor(1).numpy()

    def _viewpoints(self):
        return self._hash.value_tensor(2).numpy()

    def _lookup(self, blocks: np.ndarray, create: bool) -> tuple[np.ndarray, np.ndarray]:
        """Buffer index of each block (int64 Nx3), and which exist; with ``create``, new blocks start empty."""
        import open3d as o3d

        keys = o3d.core.Tensor(np.ascontiguousarray(blocks, np.int32))
        if create:
            buf, fresh = self._hash.activate(keys)
            fresh = fresh.numpy()
            if fresh.any():  # the hash map does not clear reused memory
                acc, cnt = self._values()
                acc[buf.numpy()[fresh]] = 0
                cnt[buf.numpy()[fresh]] = 0
                self._viewpoints()[buf.numpy()[fresh]] = 0
        buf, found = self._hash.find(keys)
        return buf.numpy().astype(np.int64), found.numpy()

    def integrate(
        self,
        points_world: np.ndarray,
        intensity: np.ndarray,
        sigma_m: np.ndarray | None = None,
        camera_world: np.ndarray | None = None,
    ) -> None:
        """Add one frame's world-frame points (each frame counts once per voxel); ``camera_world``, the camera's
        position, joins the mean viewpoint of the voxels it saw (free space uses it: `freespace.carve`)."""
        if len(points_world) == 0:
            return
        pts = np.asarray(points_world, np.float64)
        w = np.ones(len(pts)) if sigma_m is None else 1.0 / np.maximum(np.asarray(sigma_m, np.float64), 1e-3) ** 2
        idx = voxel_coords(pts, self.voxel_m)
        offset = pts - idx * self.voxel_m  # in [0, voxel): exact in float32
        blocks, inverse = _unique_inverse(_pack(idx >> _SHIFT))  # >>: floor division by BLOCK
        local = idx & (BLOCK - 1)
        slot = (inverse << (3 * _SHIFT)) | (local[:, 0] << (2 * _SHIFT)) | (local[:, 1] << _SHIFT) | local[:, 2]
        size = len(blocks) * BLOCK**3
        sums = np.stack(
            [np.bincount(slot, wa, size) for wa in (w * offset[:, 0], w * offset[:, 1], w * offset[:, 2], w)]
            + [np.bincount(slot, w * np.asarray(intensity, np.float64), size)],
            axis=-1,
        ).astype(np.float32)
        count = np.bincount(slot, minlength=size)
        buf, _ = self._lookup(_unpack(blocks), create=True)
        acc, cnt = self._values()  # after activate: the hash map may have grown and moved its buffers
        n = BLOCK**3
        hit = count.reshape(-1, n) > 0
        seen = cnt[buf, :, 0]
        self._voxels += int(np.count_nonzero(hit & (seen == 0)))
        acc[buf] += sums.reshape(-1, n, _F)
        cnt[buf, :, 0] = seen + hit
        self.frames += 1
        cnt[buf, :, 2] = np.where(hit, self.frames, cnt[buf, :, 2])
        if camera_world is not None:
            corners = self._corners(_unpack(blocks).astype(np.int64))  # blocks x 64 x 3
            view = (np.asarray(camera_world, np.float64)[None, None] - corners) * hit[..., None]
            self._viewpoints()[buf] += view.astype(np.float32)

    def _corners(self, blocks: np.ndarray) -> np.ndarray:
        """World corners (blocks x BLOCK^3 x 3) of every voxel of the given blocks, in slot order."""
        r = np.arange(BLOCK)
        local = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
        return (blocks[:, None, :] * BLOCK + local[None]) * self.voxel_m

    def _voxels_of(self, buf: np.ndarray, blocks: np.ndarray, min_frames: int, carve: bool = True):
        acc, cnt = self._values()
        a, c = acc[buf].reshape(-1, _F), cnt[buf].reshape(-1, _I)
        keep = (c[:, 0] >= min_frames) & (c[:, 0] > 0)
        if carve:  # free space: a voxel more frames saw through than saw is not a surface
            keep &= c[:, 1] < c[:, 0]
        r = np.arange(BLOCK)
        local = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
        corner = ((blocks[:, None, :] * BLOCK + local[None]).reshape(-1, 3)[keep]) * self.voxel_m
        a = a[keep].astype(np.float64)
        w = a[:, 3]
        return corner + a[:, :3] / w[:, None], a[:, 4] / w, c[keep, 0]

    def points(self, min_frames: int = 1, carve: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Voxel centroids (weighted), mean intensity (0-255) and frame counts of voxels seen by ``min_frames``
        frames and (``carve``) seen by more frames than saw through them."""
        buf = self._hash.active_buf_indices().numpy().astype(np.int64)
        blocks = self._hash.key_tensor().numpy()[buf].astype(np.int64)
        return self._voxels_of(buf, blocks, min_frames, carve)

    def carved(self) -> int:
        """Voxels seen by some frame that more frames saw through (dropped by ``points``)."""
        _, cnt = self._values()
        c = cnt[self._hash.active_buf_indices().numpy().astype(np.int64)].reshape(-1, _I)
        return int(np.count_nonzero((c[:, 0] > 0) & (c[:, 1] >= c[:, 0])))

    def voxels_in_blocks(self, blocks: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Slots (for ``add_free``), centroids and mean viewpoints (NaN where no viewpoint was given) of the
        voxels in the given blocks (int Nx3) seen by an earlier frame than the last integrated."""
        buf, found = self._lookup(blocks, create=False)
        buf, blocks = buf[found], np.asarray(blocks, np.int64)[found]
        acc, cnt = self._values()
        a = acc[buf].reshape(-1, _F)
        # voxels this very frame saw are not passed by it (a voxel on a silhouette projects beside itself)
        keep = (cnt[buf, :, 0].ravel() > 0) & (cnt[buf, :, 2].ravel() != self.frames)
        slots = (buf[:, None] * BLOCK**3 + np.arange(BLOCK**3)[None]).ravel()[keep]
        r = np.arange(BLOCK)
        local = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
        corner = (blocks[:, None, :] * BLOCK + local[None]).reshape(-1, 3)[keep] * self.voxel_m
        a = a[keep].astype(np.float64)
        view = self._viewpoints()[buf].reshape(-1, _V)[keep].astype(np.float64)
        frames = cnt[buf, :, 0].ravel()[keep][:, None]
        view = np.where(np.any(view != 0, axis=1, keepdims=True), corner + view / frames, np.nan)
        return slots, corner + a[:, :3] / a[:, 3:4], view

    def add_free(self, slots: np.ndarray) -> None:
        """One more frame contradicts each of these voxels (slots from ``voxels_in_blocks``): its ray passed
        through, or it hid the voxel from the voxel's own viewpoint."""
        _, cnt = self._values()
        cnt.reshape(-1, _I)[np.asarray(slots, np.int64), 1] += 1

    def blocks_near(self, points_world: np.ndarray, steps: int = 1, min_frames: int = 1):
        """``points``' output restricted to the blocks holding ``points_world`` and those within ``steps``
        blocks of them: a hash lookup of the neighbourhood, never a pass over the whole map."""
        if len(points_world) == 0 or not self.blocks:
            return np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int32)
        mine = _unpack(np.unique(_pack(voxel_coords(points_world, self.voxel_m) >> _SHIFT)))
        near = _dilate(mine, steps) if steps else mine
        buf, found = self._lookup(near, create=False)
        return self._voxels_of(buf[found], near[found], min_frames, carve=False)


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
