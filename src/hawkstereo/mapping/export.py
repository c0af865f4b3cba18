"""Writing a map: PLY and PCD (Open3D), LAS (laspy), the trajectory, and PNG views.

Every file is written to a unique temporary name beside its target and renamed
(`imageio.write_atomically`), so a reader never sees half a file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hawkstereo.errors import HawkStereoError
from hawkstereo.imageio import write_atomically
from hawkstereo.transforms import quaternion_wxyz


def write_open3d_cloud(path: Path, xyz: np.ndarray, intensity: np.ndarray) -> None:
    """PLY or PCD (by suffix), binary, grey colour = intensity / 255."""
    from hawkstereo.geometry import write_cloud

    if len(xyz) == 0:
        raise HawkStereoError(f"the map has no points; {path} not written")
    grey = np.clip(np.asarray(intensity, np.float64) / 255.0, 0, 1)
    write_cloud(path, xyz, np.repeat(grey[:, None], 3, axis=1))


def write_las(
    path: Path, xyz: np.ndarray, intensity: np.ndarray, n_frames: np.ndarray | None = None, crs: str | None = None
) -> None:
    """LAS 1.4, point format 1, millimetre scale, offset at the map's minimum corner (integers stay small).

    Intensity is the grey level scaled to 16 bits; the number of frames that saw each point goes
    in ``point_source_id`` (a multi-view confidence a GIS viewer can colour by). ``crs`` (e.g. "EPSG:32632",
    points in its coordinates) is written as the file's WKT CRS record (laspy + pyproj)."""
    import laspy

    xyz = np.asarray(xyz, np.float64)
    header = laspy.LasHeader(point_format=1, version="1.4")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.floor(xyz.min(axis=0)) if len(xyz) else np.zeros(3)
    if crs is not None:
        import pyproj

        header.add_crs(pyproj.CRS.from_user_input(crs))
    las = laspy.LasData(header)
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    las.intensity = np.clip(np.asarray(intensity, np.float64) * 257.0, 0, 65535).astype(np.uint16)
    if n_frames is not None:
        las.point_source_id = np.clip(n_frames, 0, 65535).astype(np.uint16)
    write_atomically(path, las.write)


def write_trajectory(path: Path, times_ns: np.ndarray, poses: np.ndarray, extra: dict[str, list] | None = None) -> None:
    """``t_ns,px,py,pz,qw,qx,qy,qz`` of the world-from-camera poses used (the poses.csv layout), one row per
    fused frame; ``extra`` columns (e.g. ICP fitness) are appended."""
    from hawkstereo.sequences.base import write_csv

    extra = extra or {}
    rows = []
    for i, (t, T) in enumerate(zip(times_ns, poses)):
        q = quaternion_wxyz(T[:3, :3])
        rows.append([int(t), *(f"{v:.6f}" for v in T[:3, 3]), *(f"{v:.8f}" for v in q), *(extra[k][i] for k in extra)])
    write_csv(path, ["t_ns", "px", "py", "pz", "qw", "qx", "qy", "qz", *extra], rows)


def _subsample(n: int, limit: int, seed: int = 0) -> np.ndarray:
    if n <= limit:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, limit, replace=False))


def render_views(out_dir: Path, xyz: np.ndarray, positions: np.ndarray, trunks=None, title: str = "") -> list[str]:
    """``map_top.png`` (top-down, coloured by height, trajectory and trunks drawn) and ``map_view.png``
    (a perspective view from behind and above the start), rendered with matplotlib's Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hawkstereo.report import save_figure

    out_dir = Path(out_dir)
    if len(xyz) == 0:
        return []
    pick = _subsample(len(xyz), 400_000)
    p = xyz[pick]
    lo, hi = np.percentile(p[:, 2], [1, 99])
    fig, ax = plt.subplots(figsize=(8, 8))
    order = np.argsort(p[:, 2])  # draw high points last so trunks and crowns show over the ground
    sc = ax.scatter(p[order, 0], p[order, 1], c=p[order, 2], s=0.3, cmap="viridis", vmin=lo, vmax=hi, linewidths=0)
    ax.plot(positions[:, 0], positions[:, 1], "r-", lw=1.5, label="trajectory")
    ax.plot(positions[:1, 0], positions[:1, 1], "r^", ms=8)
    if trunks:
        ax.scatter(
            [t.x for t in trunks], [t.y for t in trunks], s=40, facecolors="none", edgecolors="k", label="trunks found"
        )
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{title} top view, {len(xyz):,} points, colour = height (m)")
    fig.colorbar(sc, ax=ax, shrink=0.7)
    ax.legend(loc="upper right", fontsize=8)
    save_figure(fig, out_dir / "map_top.png")

    pick = _subsample(len(xyz), 150_000, 1)
    p = xyz[pick]
    fig = plt.figure(figsize=(10, 7))
    ax = fig.add_subplot(projection="3d")
    ax.scatter(p[:, 0], p[:, 1], p[:, 2], c=p[:, 2], s=0.2, cmap="viridis", vmin=lo, vmax=hi, linewidths=0)
    ax.plot(positions[:, 0], positions[:, 1], positions[:, 2], "r-", lw=1.5)
    span = np.percentile(p, [2, 98], axis=0)
    centre, half = span.mean(0), (span[1] - span[0]).max() / 2
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half / 3, centre[2] + half / 3)
    ax.set_box_aspect((1, 1, 1 / 3))
    ax.view_init(elev=25, azim=-60)
    ax.set_title(f"{title} perspective view")
    save_figure(fig, out_dir / "map_view.png")
    if not trunks:
        return ["map_top.png", "map_view.png"]
    render_trunks(out_dir / "map_trunks.png", xyz, trunks)
    return ["map_top.png", "map_view.png", "map_trunks.png"]


def render_trunks(path: Path, xyz: np.ndarray, trunks, count: int = 8, reach_m: float = 0.6) -> None:
    """Side views (x-z and y-z) of the map around the trunks with the most points, each with its fitted
    cylinder drawn: a trunk should stand as an upright band of points under its crown."""
    import matplotlib.pyplot as plt

    from hawkstereo.report import save_figure

    chosen = sorted(trunks, key=lambda t: -t.n_points)[:count]
    fig, axes = plt.subplots(2, len(chosen), figsize=(2.2 * len(chosen), 6), squeeze=False)
    for i, t in enumerate(chosen):
        near = np.hypot(xyz[:, 0] - t.x, xyz[:, 1] - t.y) <= reach_m
        p = xyz[near]
        for row, (axis, centre) in enumerate(((0, t.x), (1, t.y))):
            ax = axes[row, i]
            ax.scatter(p[:, axis] - centre, p[:, 2] - t.z_base, s=1, c=p[:, 2], cmap="viridis", linewidths=0)
            for side in (-t.radius, t.radius):
                ax.axvline(side, color="r", lw=0.8)
            ax.set_xlim(-reach_m, reach_m)
            ax.set_ylim(-0.3, 2.5)
            ax.set_xlabel(f"{'xy'[axis]} - trunk (m)", fontsize=7)
            ax.tick_params(labelsize=6)
        axes[0, i].set_title(f"({t.x:.1f}, {t.y:.1f}) r={t.radius:.2f}", fontsize=7)
    axes[0, 0].set_ylabel("height above ground (m)", fontsize=7)
    fig.suptitle("trunks found: side views, fitted radius in red")
    fig.tight_layout()
    save_figure(fig, path)


def write_rerun(path: Path, xyz: np.ndarray, intensity: np.ndarray, positions: np.ndarray, frames: list[dict]) -> None:
    """A Rerun recording (``.rrd``): the map, the trajectory, and each frame's position over time."""
    try:
        import rerun as rr
    except ImportError:
        raise HawkStereoError("--rerun needs the rerun-sdk package: pip install 'hawkstereo[rerun]'") from None

    def write(tmp):
        rec = rr.RecordingStream("hawkstereo_map")
        rec.save(tmp)
        grey = np.clip(np.asarray(intensity), 0, 255).astype(np.uint8)
        rec.log("world/map", rr.Points3D(xyz, colors=np.repeat(grey[:, None], 3, axis=1), radii=0.02), static=True)
        rec.log("world/trajectory", rr.LineStrips3D([positions]), static=True)
        for row, pos in zip(frames, positions):
            rec.set_time("time", timestamp=row["t_ns"] * 1e-9)
            rec.log("world/camera", rr.Points3D([pos], radii=0.1))
        rec.flush()
        rec.disconnect()

    write_atomically(path, write)
