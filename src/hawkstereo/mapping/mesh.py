"""A surface to look at: each frame's gated depth integrated into a TSDF (Open3D's hashed ``VoxelBlockGrid`` on
the CPU, grey as colour) and meshed by marching cubes into ``map_mesh.ply``.

Measured (docs/map_fuse_cost.md, 24 ray-cast frames): the TSDF's zero crossings lie nearer the true surface
than the point map's voxel centroids (median 1.3 against 3.2 cm) but cover half the surface (34k against 76k
points at weight / frames >= 2). The point map stays the product `map.ply` and the trunks are measured on;
the mesh is for viewing.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hawkstereo.calib import StereoCalibration
from hawkstereo.mapping.freespace import depth_images


class TsdfMesh:
    def __init__(
        self,
        voxel_m: float = 0.05,
        trunc_voxels: float = 4.0,
        block_resolution: int = 8,
        max_depth_m: float = 20.0,
        capacity_blocks: int = 10000,
    ):
        self.voxel_m, self.trunc = float(voxel_m), float(trunc_voxels)
        # beyond this a stereo depth is known to decimetres (74 m on Karlsruhe): no surface to draw, only memory
        self.max_depth_m = float(max_depth_m)
        self.block_resolution = int(block_resolution)
        self.grid = self._make(capacity_blocks)
        self.frames = 0

    def _make(self, capacity: int):
        import open3d as o3d

        c = o3d.core
        return o3d.t.geometry.VoxelBlockGrid(
            ("tsdf", "weight", "color"),
            (c.float32, c.float32, c.float32),
            (1, 1, 3),
            self.voxel_m,
            self.block_resolution,
            int(capacity),
            c.Device("CPU:0"),
        )

    @property
    def capacity(self) -> int:
        """Blocks the grid holds before it grows (`_room_for`)."""
        return int(self.grid.hashmap().capacity())

    def reserve(self, blocks: int) -> None:
        """Room for ``blocks`` blocks in all, now (`fusion.VoxelMap.reserve`)."""
        self._room_for(max(0, int(blocks) - int(self.grid.hashmap().size())))

    def _room_for(self, blocks: int) -> None:
        """Grow the grid ourselves before Open3D would (`fusion.grown`: its own rehash stalled the bench for
        18-133 s at 0.2-0.5 M blocks)."""
        from hawkstereo.mapping.fusion import grown

        made = {}

        def make(capacity):
            made["grid"] = self._make(capacity)
            return made["grid"].hashmap()

        grown(self.grid.hashmap(), blocks, make)
        self.grid = made.get("grid", self.grid)

    def integrate(
        self, xyz_camera: np.ndarray, intensity: np.ndarray, pose: np.ndarray, calib: StereoCalibration, images=None
    ):
        """One frame's gated camera-frame cloud (the pixels it came from, exactly) seen from ``pose``;
        ``images``: its `freespace.frame_images`, when the caller has them already."""
        import open3d as o3d

        if len(xyz_camera) == 0 or not calib.width or not calib.height:
            return
        if images is None:
            images = depth_images(xyz_camera, [xyz_camera[:, 2], np.asarray(intensity, np.float32)], calib)
        depth, grey = images[0], images[-1]
        depth = np.where(depth <= self.max_depth_m, depth, 0.0).astype(np.float32)
        if not depth.any():
            return
        colour = np.repeat(np.nan_to_num(grey, nan=0.0)[..., None] / 255.0, 3, axis=2).astype(np.float32)
        c = o3d.core
        d = o3d.t.geometry.Image(c.Tensor(depth))
        K = c.Tensor(np.array([[calib.fx, 0, calib.cx], [0, calib.fy, calib.cy], [0, 0, 1]]))
        ext = c.Tensor(np.linalg.inv(pose))
        far = float(depth.max()) + self.trunc * self.voxel_m
        blocks = self.grid.compute_unique_block_coordinates(d, K, ext, 1.0, far, self.trunc)
        self._room_for(len(blocks))
        self.grid.integrate(blocks, d, o3d.t.geometry.Image(c.Tensor(colour)), K, K, ext, 1.0, far, self.trunc)
        self.frames += 1

    def state(self) -> tuple:
        """What ``absorb`` takes: the blocks' keys, TSDF, weights and colours (numpy), and the frames integrated."""
        from hawkstereo.mapping.fusion import hash_entries

        return hash_entries(self.grid.hashmap()), self.frames

    def absorb(self, state: tuple) -> None:
        """Add another tile's TSDF: each voxel's weighted mean of the two (Open3D's integration is the running
        weighted mean of the frames' truncated distances, unclamped: the same as integrating both tiles' frames)."""
        from hawkstereo.mapping.fusion import activate

        (keys, (tsdf, weight, colour)), frames = state
        if len(keys):
            self._room_for(len(keys))
            buf = activate(self.grid.hashmap(), keys, 0)
            t, w, c = (self.grid.attribute(name).numpy() for name in ("tsdf", "weight", "color"))
            w_sum = w[buf] + weight
            share = np.divide(weight, w_sum, out=np.zeros_like(w_sum), where=w_sum > 0)  # the tile's share
            t[buf] += share * (tsdf - t[buf])
            c[buf] += share * (colour - c[buf])
            w[buf] = w_sum
        self.frames += frames

    def mesh(self, min_weight: float = 2.0):
        """Marching cubes over voxels seen by at least ``min_weight`` frames (the map's two-frame rule)."""
        return self.grid.extract_triangle_mesh(weight_threshold=min_weight)

    def surface_points(self, min_weight: float = 2.0) -> np.ndarray:
        """The TSDF's zero crossings (for comparing its accuracy with the voxel centroids')."""
        return self.grid.extract_point_cloud(weight_threshold=min_weight).point.positions.numpy().astype(np.float64)

    def write(self, path: Path, min_weight: float = 2.0) -> int:
        """``map_mesh.ply`` (binary, vertex colours); returns the triangle count (0: nothing written)."""
        import open3d as o3d

        from hawkstereo.imageio import write_atomically

        if not self.frames:
            return 0
        mesh = self.mesh(min_weight).to_legacy()
        if not len(mesh.triangles):
            return 0
        write_atomically(Path(path), lambda tmp: o3d.io.write_triangle_mesh(str(tmp), mesh, write_ascii=False))
        return len(mesh.triangles)
