"""Disparity -> depth -> point cloud, and writing clouds through Open3D."""

from __future__ import annotations

import os
import sys
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hawkstereo.calib import StereoCalibration
from hawkstereo.errors import HawkStereoError
from hawkstereo.types import Disparity


@dataclass(frozen=True)
class PointCloud:
    xyz: np.ndarray  # Nx3 float32, metres, camera frame (x right, y down, z forward)
    colors: np.ndarray  # Nx3 float32 in [0, 1] (grey repeated when the image is mono)
    pixels: np.ndarray  # Nx2 int32 (row, col) of each point on the native grid

    def __len__(self) -> int:
        return len(self.xyz)


def depth_map(disparity: Disparity, calib: StereoCalibration) -> np.ndarray:
    """Depth in metres on the disparity's own grid; `calib` is the native calibration."""
    return calib.scaled(disparity.eta).depth_from_disparity(disparity.values)


def backproject(rows: np.ndarray, cols: np.ndarray, z_m: np.ndarray, calib: StereoCalibration) -> np.ndarray:
    """Nx3 camera-frame points (float64) of pixels (row, col) at depths ``z_m``: X = (u - cx) Z / fx,
    Y = (v - cy) Z / fy; ``calib`` is that of the pixels' grid."""
    z = np.asarray(z_m, np.float64)
    return np.stack([(cols - calib.cx) * z / calib.fx, (rows - calib.cy) * z / calib.fy, z], axis=1)


def point_cloud(
    disparity: Disparity,
    calib: StereoCalibration,
    image: np.ndarray | None = None,
    max_depth_m: float | None = None,
) -> PointCloud:
    """Back-project every valid pixel: X = (u - cx) Z / fx, Y = (v - cy) Z / fy."""
    rows, cols, xyz = _valid_points(disparity, calib, image, max_depth_m)
    if image is None:
        colors = np.full((len(xyz), 3), 0.5, np.float32)
    else:
        values = image[rows, cols].astype(np.float32) / 255.0
        colors = np.repeat(values[:, None], 3, axis=1) if values.ndim == 1 else values[:, :3]
    return PointCloud(xyz, colors.astype(np.float32), np.stack([rows, cols], axis=1).astype(np.int32))


def _valid_points(disparity: Disparity, calib: StereoCalibration, image, max_depth_m: float | None = None):
    """(rows, cols, Nx3 float32 camera-frame points) of the pixels with a valid depth (up to ``max_depth_m``)."""
    if image is not None and image.shape[:2] != disparity.shape:
        raise HawkStereoError(f"colour image {image.shape[:2]} does not match disparity grid {disparity.shape}")
    grid_calib = calib.scaled(disparity.eta)
    z = grid_calib.depth_from_disparity(disparity.values)
    valid = np.isfinite(z)
    if max_depth_m is not None:
        valid &= z <= max_depth_m
    rows, cols = np.nonzero(valid)
    return rows, cols, backproject(rows, cols, z[rows, cols], grid_calib).astype(np.float32)


def _open3d_cloud(xyz: np.ndarray, colors: np.ndarray):
    import open3d as o3d

    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(np.asarray(xyz, np.float64))
    pcd.colors = o3d.utility.Vector3dVector(np.clip(colors, 0, 1).astype(np.float64))
    return pcd


def write_cloud(path: str | Path, xyz: np.ndarray, colors: np.ndarray) -> None:
    """PLY or PCD (by suffix), binary, through Open3D, written atomically under a unique temporary
    name (concurrent writers never share one)."""
    import open3d as o3d

    from hawkstereo.imageio import write_atomically

    pcd = _open3d_cloud(xyz, colors)

    def write(tmp):
        with native_stderr_counted() as noise:  # a full disk: one RPly line per failed write (4,073 seen)
            ok = o3d.io.write_point_cloud(tmp, pcd, write_ascii=False)
        # Open3D returns True after RPly failed to write (a full disk): its lines say so
        ok = ok and not any("Failed writing" in line for line in noise["text"])
        if ok and noise["text"]:  # a few lines on success are Open3D's own notes: pass them on
            os.write(2, ("\n".join(noise["text"]) + "\n").encode())
        if not ok:
            free = _free_bytes(Path(path).parent)
            reason = "the disk is full" if free is not None and free < 1 << 20 else "check the folder is writable"
            first = f" (Open3D: {noise['first']}, {noise['lines']} such lines)" if noise["lines"] else ""
            raise HawkStereoError(f"cannot write point cloud {path}: {reason}{first}; free space and rerun")

    write_atomically(Path(path), write)


def _free_bytes(folder: Path) -> int | None:
    import shutil

    try:
        return shutil.disk_usage(folder).free
    except OSError:
        return None


@contextmanager
def native_stderr_counted():
    """Hold what C code (Open3D's RPly) writes to file descriptor 2 during the block; yield a dict with the
    number of lines, the first one and the first 10 (``text``), for the caller to pass on or to sum up in
    one error line instead of thousands (issue 20). The lines go into an anonymous pipe read by a thread,
    not a file: on a full disk no file could take them. Process-wide while it lasts (one write)."""
    import threading

    sys.stderr.flush()
    found = {"lines": 0, "first": "", "text": []}
    read_fd, write_fd = os.pipe()
    saved = os.dup(2)

    def drain():
        with os.fdopen(read_fd, "rb") as pipe:
            for raw in pipe:
                line = raw.decode(errors="replace").strip()
                if line:
                    found["lines"] += 1
                    found["first"] = found["first"] or line
                    if len(found["text"]) < 10:
                        found["text"].append(line)

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    os.dup2(write_fd, 2)
    os.close(write_fd)
    try:
        yield found
    finally:
        os.dup2(saved, 2)  # closes the pipe's last write end: the reader sees its end
        os.close(saved)
        reader.join(timeout=5)


# Open3D's binary PLY layout (double x y z, uchar red green blue), written with numpy: importing Open3D
# costs more than a second, several times what a `depth --preset fast` call spends matching
# (docs/cost.md). tests/test_cli.py checks Open3D reads back the same points and colours.
_PLY_HEADER = (
    "ply\nformat binary_little_endian 1.0\ncomment Created by hawkstereo{note}\n"
    "element vertex {n}\nproperty double x\nproperty double y\nproperty double z\n"
    "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
)
_PLY_VERTEX = np.dtype([("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
_EMPTY_PLY = _PLY_HEADER.format(note=" (no valid points)", n=0).encode()


def ply_bytes(cloud: PointCloud) -> bytes:
    """A binary PLY of the cloud, as Open3D writes it (colours rounded as its std::round does)."""
    if len(cloud) == 0:
        return _EMPTY_PLY
    rgb = np.floor(np.clip(np.asarray(cloud.colors, np.float64), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    return _ply(cloud.xyz, rgb)


def _ply(xyz: np.ndarray, rgb: np.ndarray) -> bytearray:
    """The binary PLY of Nx3 points and their uint8 colours (N or Nx3: grey is the three channels alike), filled
    in place after its header (bytes-like: written as it is, no copy)."""
    head = _PLY_HEADER.format(note="", n=len(xyz)).encode()
    out = bytearray(len(head) + len(xyz) * _PLY_VERTEX.itemsize)
    out[: len(head)] = head
    vertices = np.frombuffer(out, _PLY_VERTEX, offset=len(head))
    for k, name in enumerate(("x", "y", "z")):
        vertices[name] = xyz[:, k]
    for k, name in enumerate(("red", "green", "blue")):
        vertices[name] = rgb if rgb.ndim == 1 else rgb[:, k]
    return out


def cloud_ply_bytes(disparity: Disparity, calib: StereoCalibration, image: np.ndarray | None) -> tuple[bytes, int]:
    """(``ply_bytes(point_cloud(disparity, calib, image))`` to the byte, its points) for less: the vertices are
    filled straight from the pixels (a uint8 image's values are the PLY's colours as they are: v / 255 in
    float32, times 255 and rounded, gives v back for all 256 values), with no PointCloud in between."""
    if image is None or image.dtype != np.uint8 or not (image.ndim == 2 or image.ndim == 3 and image.shape[2] >= 3):
        cloud = point_cloud(disparity, calib, image)
        return ply_bytes(cloud), len(cloud)
    rows, cols, xyz = _valid_points(disparity, calib, image)
    if not len(rows):
        return _EMPTY_PLY, 0
    return _ply(xyz, image[rows, cols]), len(rows)


def write_ply(path: str | Path, cloud: PointCloud) -> None:
    """Binary PLY in Open3D's layout, written atomically; an empty cloud is a result too (0 vertices)."""
    from hawkstereo.imageio import atomic_write_bytes

    atomic_write_bytes(Path(path), ply_bytes(cloud))
