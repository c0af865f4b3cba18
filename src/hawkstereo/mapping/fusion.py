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


_R = np.arange(BLOCK)
_LOCAL = np.stack(np.meshgrid(_R, _R, _R, indexing="ij"), axis=-1).reshape(-1, 3)  # slot -> voxel in its block


def grown(hashmap, incoming: int, make):
    """``hashmap``, or a copy with room for ``incoming`` more keys (``make(capacity)`` builds the empty one).

    Open3D doubles a full hash map itself, but its CPU rehash gathers the values with its own tensor
    indexing: measured here 3 s at 18k blocks of 64 voxels, 17 s at 66k (it stalled `bench map
    --fuse-cost` for 10-130 s a time). Gathering the active entries with numpy and inserting them into a
    map of twice the size costs 0.4 s at 66k: the doubling stays amortised O(1) a frame."""
    import open3d as o3d

    size, capacity = int(hashmap.size()), int(hashmap.capacity())
    if size + incoming <= capacity:
        return hashmap
    bigger = make(max(2 * capacity, size + incoming))
    keys, values = hash_entries(hashmap)
    if len(keys):
        bigger.insert(o3d.core.Tensor(keys), [o3d.core.Tensor(v) for v in values])
    return bigger


def hash_entries(hashmap) -> tuple[np.ndarray, list[np.ndarray]]:
    """A hash map's active keys and their values, as contiguous numpy copies (what a tile sends back)."""
    buf = hashmap.active_buf_indices().numpy().astype(np.int64)
    keys = np.ascontiguousarray(hashmap.key_tensor().numpy()[buf])
    return keys, [np.ascontiguousarray(v.numpy()[buf]) for v in hashmap.value_tensors()]


def activate(hashmap, keys: np.ndarray, fill) -> np.ndarray:
    """Buffer index of each key (Nx key shape) in ``hashmap`` (grown by the caller), new keys added with every
    value set to ``fill`` (the hash map does not clear reused memory)."""
    import open3d as o3d

    # a fresh copy: an array Dask unpacked exports the buffer format '=i', which Open3D refuses
    keys = o3d.core.Tensor(np.array(keys, np.int32))
    buf, fresh = hashmap.activate(keys)
    new = buf.numpy()[fresh.numpy()]
    if len(new):
        for values in hashmap.value_tensors():
            values.numpy()[new] = fill
    buf, _ = hashmap.find(keys)
    return buf.numpy().astype(np.int64)


def _dilate(blocks: np.ndarray, steps: int) -> np.ndarray:
    """The unique blocks within ``steps`` blocks (Chebyshev) of ``blocks`` (int64 Nx3)."""
    r = np.arange(-steps, steps + 1)
    offsets = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
    return _unpack(np.unique(_pack((blocks[:, None, :] + offsets[None]).reshape(-1, 3))))


class VoxelMap:
    """``integrate`` frames of world points; ``points(min_frames)`` the fused map; ``blocks_near`` the map
    near some points. ``len`` = voxels seen, ``nbytes`` = memory held by the hash map. ``capacity_blocks``:
    the blocks it holds before it grows (`grown`); a caller that knows the map's extent reserves it here."""

    def __init__(self, voxel_m: float = 0.05, capacity_blocks: int = 1 << 14):
        self.voxel_m = check_voxel(voxel_m)
        self._hash = self._make(capacity_blocks)
        self._voxels = 0
        self.frames = 0  # frames integrated

    @staticmethod
    def _make(capacity: int):
        import open3d as o3d

        c, n = o3d.core, BLOCK**3
        dtypes, shapes = [c.float32, c.int32, c.float32], [(n, _F), (n, _I), (n, _V)]
        return c.HashMap(int(capacity), c.int32, (3,), dtypes, shapes, c.Device("CPU:0"))

    def __len__(self) -> int:
        return self._voxels

    def reserve(self, blocks: int) -> None:
        """Room for ``blocks`` blocks in all, now: a caller that knows the map's extent pays the growth once."""
        self._hash = grown(self._hash, max(0, int(blocks) - self.blocks), self._make)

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

        blocks = np.ascontiguousarray(blocks, np.int32)
        if create:
            self._hash = grown(self._hash, len(blocks), self._make)
            buf = activate(self._hash, blocks, 0)
            return buf, np.ones(len(buf), bool)
        buf, found = self._hash.find(o3d.core.Tensor(blocks))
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
            self.frames += 1  # a frame with no points still counts: the voxels of those before are not its own
            return
        pts = np.asarray(points_world, np.float64)
        w = np.ones(len(pts)) if sigma_m is None else 1.0 / np.maximum(np.asarray(sigma_m, np.float64), 1e-3) ** 2
        idx = voxel_coords(pts, self.voxel_m)
        offset = pts - idx * self.voxel_m  # in [0, voxel): exact in float32
        blocks, inverse = _unique_inverse(_pack(idx >> _SHIFT))  # >>: floor division by BLOCK
        local = idx & (BLOCK - 1)
        slot = (inverse << (3 * _SHIFT)) | (local[:, 0] << (2 * _SHIFT)) | (local[:, 1] << _SHIFT) | local[:, 2]
        size = len(blocks) * BLOCK**3
        count = np.bincount(slot, minlength=size)
        hit = np.flatnonzero(count)  # the voxels this frame saw: only these are read and written in the map
        weighted = (w * offset[:, 0], w * offset[:, 1], w * offset[:, 2], w, w * np.asarray(intensity, np.float64))
        frame_sums = np.stack([np.bincount(slot, x, size)[hit] for x in weighted], axis=1)
        buf, _ = self._lookup(_unpack(blocks), create=True)
        acc, cnt = self._values()  # after activate: the hash map may have grown and moved its buffers
        n = BLOCK**3
        block, within = hit >> (3 * _SHIFT), hit & (n - 1)
        flat = buf[block] * n + within
        acc, cnt = acc.reshape(-1, _F), cnt.reshape(-1, _I)
        self._voxels += int(np.count_nonzero(cnt[flat, 0] == 0))
        acc[flat] += frame_sums.astype(np.float32)
        cnt[flat, 0] += 1
        self.frames += 1
        cnt[flat, 2] = self.frames
        if camera_world is not None:
            corners = (_unpack(blocks).astype(np.int64)[block] * BLOCK + _LOCAL[within]) * self.voxel_m
            view = np.asarray(camera_world, np.float64)[None] - corners
            self._viewpoints().reshape(-1, _V)[flat] += view.astype(np.float32)

    def state(self) -> tuple:
        """What ``absorb`` takes: the blocks' keys and sums (numpy), and the frames integrated."""
        return hash_entries(self._hash), self.frames

    def absorb(self, state: tuple) -> None:
        """Add a map of later frames (``state()`` of a tile, `tiles.py`): the sums and the frame counts add, so
        this becomes the map of both tiles' frames, except that neither tile's rays carved the other's voxels."""
        (keys, (acc, cnt, view)), frames = state
        if len(keys):
            buf, _ = self._lookup(keys, create=True)
            mine, counts, views = *self._values(), self._viewpoints()
            self._voxels += int(np.count_nonzero((counts[buf, :, 0] == 0) & (cnt[..., 0] > 0)))
            mine[buf] += acc
            counts[buf, :, :2] += cnt[..., :2]
            counts[buf, :, 2] = np.where(cnt[..., 2] > 0, cnt[..., 2] + self.frames, counts[buf, :, 2])
            views[buf] += view
        self.frames += frames

    def _voxels_of(self, buf: np.ndarray, blocks: np.ndarray, min_frames: int, carve: bool = True):
        acc, cnt = self._values()
        c = cnt[buf]  # blocks x 64 x 3
        keep = (c[..., 0] >= min_frames) & (c[..., 0] > 0)
        if carve:  # free space: a voxel more frames saw through than saw is not a surface
            keep &= c[..., 1] < c[..., 0]
        b, within = np.nonzero(keep)
        corner = (blocks[b] * BLOCK + _LOCAL[within]) * self.voxel_m
        a = acc[buf[b], within].astype(np.float64)
        w = a[:, 3]
        return corner + a[:, :3] / w[:, None], a[:, 4] / w, c[b, within, 0], w

    def points(self, min_frames: int = 1, carve: bool = True, weights: bool = False) -> tuple[np.ndarray, ...]:
        """Voxel centroids (weighted), mean intensity (0-255) and frame counts of voxels seen by ``min_frames``
        frames and (``carve``) seen by more frames than saw through them; with ``weights``, also each voxel's
        summed weight (1 / sigma^2 of its points, 1/m^2: the inverse variance of its centroid)."""
        buf = self._hash.active_buf_indices().numpy().astype(np.int64)
        blocks = self._hash.key_tensor().numpy()[buf].astype(np.int64)
        xyz, intensity, frames, weight = self._voxels_of(buf, blocks, min_frames, carve)
        return (xyz, intensity, frames, weight) if weights else (xyz, intensity, frames)

    def block_coords(self) -> np.ndarray:
        """The coordinates (int64 Nx3) of the blocks the map holds."""
        return (
            self._hash.key_tensor().numpy()[self._hash.active_buf_indices().numpy().astype(np.int64)].astype(np.int64)
        )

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
        c = cnt[buf]
        # voxels this very frame saw are not passed by it (a voxel on a silhouette projects beside itself)
        b, within = np.nonzero((c[..., 0] > 0) & (c[..., 2] != self.frames))
        slots = buf[b] * BLOCK**3 + within
        corner = (blocks[b] * BLOCK + _LOCAL[within]) * self.voxel_m
        a = acc.reshape(-1, _F)[slots].astype(np.float64)
        view = self._viewpoints().reshape(-1, _V)[slots].astype(np.float64)
        frames = c[b, within, 0][:, None]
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
        keys = _pack(voxel_coords(points_world, self.voxel_m) >> _SHIFT)
        mine = _unpack(np.unique(keys[np.r_[True, keys[1:] != keys[:-1]]]))  # runs of a block first (pixel order)
        near = _dilate(mine, steps) if steps else mine
        buf, found = self._lookup(near, create=False)
        return self._voxels_of(buf[found], near[found], min_frames, carve=False)[:3]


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
