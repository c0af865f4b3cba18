"""`hawkstereo bench map --fuse-cost`: per-frame fusion cost and memory against the map's size (docs/map.md).

One 640x400 depth image of a ray-cast orchard row (`synth/raycast.py`: trunks, crowns, ground; the camera
1 m up, looking across the row, 10 deg down) is replayed with fresh stereo noise (sigma_d 0.25 px) while
the pose moves along the row by half a frame's width each frame, so every frame overlaps the map before
it by half and adds new surface: the map grows to ``target_voxels``. Per frame, each step `build_map` takes
with a frame: the ICP target (`_map_target`: `VoxelMap.blocks_near`, thinned to 2 voxels, normals; paid only
with ICP), the integration, free space (`freespace.carve`), the occupancy rays (`occupancy.FreeRays.add`)
and the mesh's TSDF (`mesh.TsdfMesh`, Open3D's ``VoxelBlockGrid``, the issue's reference engine); wall and
CPU time (all of the process's threads), the map's voxels, blocks and bytes, and the resident memory.
``engine_accuracy`` compares the engines' points with the true surface.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

# the engine-accuracy table (`engine_accuracy`), in the fuse-cost and the nav report alike: (field, header)
ACCURACY_COLUMNS = (
    ("engine", "engine"),
    ("median_m", "median (m)"),
    ("p90_m", "p90 (m)"),
    ("within_0.1m", "share within 10 cm"),
    ("points", "points"),
)
BINS = 10  # the curve is reported as medians over this many equal stretches of frames


def _rss_mb() -> float:
    from hawkstereo.mapping.report import process_memory_mb

    rss = process_memory_mb("VmRSS")
    return float("nan") if rss is None else rss


def _timed(fn, *args):
    wall, cpu = time.perf_counter(), time.process_time()
    out = fn(*args)
    return out, 1e3 * (time.perf_counter() - wall), 1e3 * (time.process_time() - cpu)


def _free_space(vmap, pose, cam, sigma, grey, calib, reach):
    """build_map's free-space step: the frame's images (projected once for free space and the TSDF: the
    replayed frame has no pixels beyond its reach, so its rays are its points) and `carve` up to its reach."""
    from hawkstereo.mapping.freespace import carve, frame_images

    images = frame_images(cam, sigma, grey, calib)
    return images, carve(vmap, pose, cam, sigma, calib, reach, images=images[:2])


def run_fuse_cost(
    *,
    voxel_m: float = 0.05,
    target_voxels: int = 10_000_000,
    max_frames: int = 2000,
    mesh: bool = True,
    reserve: bool = True,
    log=print,
) -> dict:
    """The cost curve; ``reserve``: after the first frame, the maps reserve room for ``target_voxels`` (at that
    frame's blocks per voxel, +10 %), as a caller that knows the map's extent would; without it they double
    as `build_map`'s do (`fusion.grown`), and the frames where they grow stall."""
    from hawkstereo.geometry import backproject
    from hawkstereo.mapping.clouds import CloudGate, max_range_m
    from hawkstereo.mapping.frames import _map_target
    from hawkstereo.mapping.fusion import VoxelMap
    from hawkstereo.mapping.mesh import TsdfMesh
    from hawkstereo.mapping.occupancy import FreeRays
    from hawkstereo.synth.raycast import camera, depth_image, looking, orchard_row, stereo_noise
    from hawkstereo.transforms import transform_points

    calib = camera()
    gate = CloudGate()
    reach = max_range_m(calib, gate)
    scene = orchard_row(40.0).scene()
    start_pose = looking((10.0, 0.0, 1.0), 90.0, 10.0)
    truth = depth_image(scene, calib, start_pose)
    width_m = 2 * reach * calib.width / 2 / calib.fx  # the frame's footprint across at its reach
    step = np.array([width_m / 2, 0.0, 0.0])
    rng = np.random.default_rng(0)
    vmap = VoxelMap(voxel_m)
    tsdf = TsdfMesh(voxel_m) if mesh else None
    rays = FreeRays(0.1)
    rows = []
    k = 0
    while len(vmap) < target_voxels and k < max_frames:
        pose = start_pose.copy()
        pose[:3, 3] += k * step
        z = stereo_noise(truth, calib, gate.sigma_d_px, rng)
        keep = np.isfinite(z) & (z >= gate.min_depth_m) & (z <= reach)
        r, c = np.nonzero(keep)
        zs = z[r, c].astype(np.float64)
        world = transform_points(pose, backproject(r, c, zs, calib))
        sigma = zs * zs * gate.sigma_d_px / (calib.fx * calib.baseline_m)
        row = {"frame": k, "points": int(len(world))}
        if len(vmap):
            _, row["target_ms"], row["target_cpu_ms"] = _timed(_map_target, vmap, world)
        capacity = (vmap.nbytes, rays.capacity, tsdf.capacity if tsdf is not None else 0)
        _, row["integrate_ms"], row["integrate_cpu_ms"] = _timed(
            vmap.integrate,
            world,
            np.full(len(world), 128.0),
            sigma,
            pose[:3, 3],  # as build_map: with the viewpoint
        )
        cam = backproject(r, c, zs, calib)
        grey = np.full(len(cam), 128.0)
        (images, _), row["carve_ms"], row["carve_cpu_ms"] = _timed(
            _free_space, vmap, pose, cam, sigma, grey, calib, reach
        )
        _, row["rays_ms"], row["rays_cpu_ms"] = _timed(rays.add, pose[:3, 3], world)
        if tsdf is not None:
            _, row["tsdf_ms"], row["tsdf_cpu_ms"] = _timed(
                tsdf.integrate, cam, grey, pose, calib, [images[0], images[2]]
            )
        after = (vmap.nbytes, rays.capacity, tsdf.capacity if tsdf is not None else 0)
        row["grew"] = "+".join(name for name, a, b in zip(("map", "rays", "tsdf"), capacity, after) if a != b)
        for unit in ("ms", "cpu_ms"):  # what build_map pays a frame with known poses (no ICP target)
            row[f"fuse_{unit}"] = sum(row.get(f"{k}_{unit}", 0.0) for k in ("integrate", "carve", "rays", "tsdf"))
        if k == 0 and reserve:  # room for the whole run, at the first frame's blocks per voxel: no growth after
            share = target_voxels / max(len(vmap), 1)
            vmap.reserve(1.1 * share * vmap.blocks)
            if tsdf is not None:
                tsdf.reserve(1.1 * share * tsdf.grid.hashmap().size())
        row.update(voxels=len(vmap), blocks=vmap.blocks, map_mb=vmap.nbytes / 2**20, rss_mb=_rss_mb())
        rows.append(row)
        if k % 25 == 0:
            log(f"fuse cost: frame {k}, {len(vmap):,} voxels, {row}")
        k += 1
    return {
        "voxel_m": voxel_m,
        "reserved": reserve,
        "image": [calib.width, calib.height],
        "step_m": float(step[0]),
        "reach_m": reach,
        "rows": rows,
        "curve": fuse_cost_curve(rows),
        "flatness": flatness(rows),
        "accuracy": engine_accuracy(voxel_m=voxel_m),
    }


COST_KEYS = (
    "fuse_ms",
    "fuse_cpu_ms",
    "integrate_ms",
    "integrate_cpu_ms",
    "target_ms",
    "target_cpu_ms",
    "carve_ms",
    "carve_cpu_ms",
    "rays_ms",
    "rays_cpu_ms",
    "tsdf_ms",
    "tsdf_cpu_ms",
)


def fuse_cost_curve(rows: list[dict], bins: int = BINS) -> list[dict]:
    """Medians over ``bins`` equal stretches of frames (the first frame, with no map to look up, left out)."""
    rows = rows[1:]
    out = []
    for part in np.array_split(np.arange(len(rows)), bins):
        if not len(part):
            continue
        chunk = [rows[i] for i in part]
        entry = {"frames": f"{chunk[0]['frame']}-{chunk[-1]['frame']}", "voxels_m": chunk[-1]["voxels"] / 1e6}
        for key in COST_KEYS:
            vals = [r[key] for r in chunk if key in r]
            if vals:
                entry[key] = float(np.median(vals))
        entry.update(map_mb=chunk[-1]["map_mb"], rss_mb=chunk[-1]["rss_mb"])
        out.append(entry)
    return out


def flatness(rows: list[dict]) -> dict:
    """Per cost: the last tenth's median over the first tenth's (1.0 = flat; the target is within 25 %)."""
    curve = fuse_cost_curve(rows)
    if len(curve) < 2:
        return {}
    return {k: curve[-1][k] / curve[0][k] for k in COST_KEYS if k in curve[0] and k in curve[-1] and curve[0][k] > 0}


SLOW_KEYS = (
    "frame",
    "voxels",
    "blocks",
    "grew",
    "fuse_cpu_ms",
    "integrate_cpu_ms",
    "carve_cpu_ms",
    "rays_cpu_ms",
    "tsdf_cpu_ms",
    "fuse_ms",
)


def slowest_frames(rows: list[dict], count: int = 8) -> list[dict]:
    """The ``count`` frames of the largest fusion CPU time, in frame order."""
    top = sorted(rows, key=lambda r: -r.get("fuse_cpu_ms", 0.0))[:count]
    return [{k: r.get(k) for k in SLOW_KEYS} for r in sorted(top, key=lambda r: r["frame"])]


CURVE_COLUMNS = (
    ("frames", "frames"),
    ("voxels_m", "voxels (M) at the end"),
    ("fuse_ms", "fuse ms (all below but ICP)"),
    ("fuse_cpu_ms", "fuse CPU ms"),
    ("integrate_ms", "integrate ms"),
    ("integrate_cpu_ms", "integrate CPU ms"),
    ("target_ms", "ICP target ms"),
    ("target_cpu_ms", "ICP target CPU ms"),
    ("carve_ms", "free space ms"),
    ("carve_cpu_ms", "free space CPU ms"),
    ("rays_ms", "2D rays ms"),
    ("rays_cpu_ms", "2D rays CPU ms"),
    ("tsdf_ms", "TSDF (mesh) ms"),
    ("tsdf_cpu_ms", "TSDF CPU ms"),
    ("map_mb", "map MB"),
    ("rss_mb", "process RSS MB"),
)


def accuracy_table(rows: list[dict]) -> str:
    from hawkstereo.report import markdown_table

    return markdown_table(rows, [k for k, _ in ACCURACY_COLUMNS], [h for _, h in ACCURACY_COLUMNS], digits=3)


def fuse_cost_markdown(payload: dict, command: str) -> str:
    from hawkstereo.report import markdown_table

    flat = ", ".join(f"{k} {v:.2f}" for k, v in payload["flatness"].items())
    return "\n".join(
        [
            "# Map fusion: per-frame cost against the map's size\n",
            f"`{command}`; {payload['image'][0]}x{payload['image'][1]} frames, {100 * payload['voxel_m']:g} cm "
            f"voxels, the pose moved {payload['step_m']:.2f} m a frame (half the frame's width at its "
            f"{payload['reach_m']:.1f} m reach). "
            + (
                "After the first frame the maps reserved room for the target (at that frame's blocks per voxel, "
                "+10 %), as a caller that knows the map's extent does; `build_map` doubles them as they fill. "
                if payload.get("reserved")
                else ""
            )
            + "Medians over each tenth of the frames:\n",
            markdown_table(payload["curve"], [k for k, _ in CURVE_COLUMNS], [h for _, h in CURVE_COLUMNS], digits=2),
            f"\nLast tenth over first tenth (1.00 = flat): {flat}.\n",
            "\nThe slowest frames (`grew`: the hash maps that grew in that frame, `fusion.grown`):\n",
            markdown_table(slowest_frames(payload["rows"]), list(SLOW_KEYS), digits=0),
            "\nWhich engine lies nearer the true surface (24 ray-cast frames 0.2 m apart, statistical outlier "
            "removal on each, distances to the noise-free surface):\n",
            accuracy_table(payload["accuracy"]),
        ]
    )


def fuse_cost_plot(payload: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hawkstereo.report import save_figure

    rows = payload["rows"][1:]
    v = np.array([r["voxels"] for r in rows]) / 1e6
    fig, (ax, mem) = plt.subplots(1, 2, figsize=(11, 4))
    labels = (
        ("fuse_cpu_ms", "fuse, all steps (no ICP)"),
        ("integrate_cpu_ms", "VoxelMap integrate"),
        ("target_cpu_ms", "ICP target lookup"),
        ("carve_cpu_ms", "free space (carve)"),
        ("rays_cpu_ms", "2D rays (occupancy)"),
        ("tsdf_cpu_ms", "VoxelBlockGrid TSDF (mesh)"),
    )
    for i, (key, label) in enumerate(labels):
        if all(key in r for r in rows):
            colour = f"C{i}"
            ax.plot(v, [r[key] for r in rows], ".", ms=2, alpha=0.4, color=colour)
            curve = payload["curve"]
            ax.plot([c["voxels_m"] for c in curve], [c[key] for c in curve], "-", lw=2, label=label, color=colour)
    ax.set_xlabel("voxels in the map (millions)")
    ax.set_ylabel("CPU ms per frame (all threads)")
    # the frames where a hash map grew would flatten the curve: they are listed in the markdown instead
    ax.set_ylim(0, 3 * max(c.get("fuse_cpu_ms", 0.0) for c in payload["curve"]))
    ax.legend(fontsize=8)
    ax.set_title("per-frame cost")
    mem.plot(v, [r["map_mb"] for r in rows], label="VoxelMap hash map")
    mem.plot(v, [r["rss_mb"] for r in rows], label="process RSS")
    mem.set_xlabel("voxels in the map (millions)")
    mem.set_ylabel("MB")
    mem.legend(fontsize=8)
    mem.set_title("memory")
    fig.tight_layout()
    save_figure(fig, path)


def write_fuse_cost(out: Path, payload: dict, command: str) -> None:
    from hawkstereo.report import write_results

    write_results(out, "map_fuse_cost", payload, fuse_cost_markdown(payload, command))
    fuse_cost_plot(payload, Path(out) / "map_fuse_cost.png")


def engine_accuracy(*, frames: int = 24, step_m: float = 0.2, voxel_m: float = 0.05, seed: int = 0) -> list[dict]:
    """Which engine's points lie nearer the true surface: the voxel centroids (two-frame rule, with and without
    free space) or the TSDF's zero crossings (weight >= 2), on a ray-cast pass along the row (1 m up, looking
    across it, ``step_m`` a frame, stereo noise sigma_d 0.25 px). Truth: the noise-free depth, back-projected."""
    from hawkstereo.mapping.clouds import CloudGate, max_range_m
    from hawkstereo.mapping.evaluate import surface_distance
    from hawkstereo.mapping.freespace import carve
    from hawkstereo.mapping.fusion import VoxelMap, remove_outliers
    from hawkstereo.mapping.mesh import TsdfMesh
    from hawkstereo.synth.raycast import camera, noisy_pass, orchard_row
    from hawkstereo.transforms import transform_points

    calib = camera()
    vmap, tsdf, truth = VoxelMap(voxel_m), TsdfMesh(voxel_m), []
    for f in noisy_pass(orchard_row(20.0, seed=seed), frames, step_m, seed, CloudGate()):
        vmap.integrate(transform_points(f.pose, f.cam), np.full(len(f.cam), 128.0), f.sigma_m, f.pose[:3, 3])
        carve(vmap, f.pose, f.cam, f.sigma_m, calib, max_range_m(calib, CloudGate()))  # build_map's: its reach
        tsdf.integrate(f.cam, np.full(len(f.cam), 128.0), f.pose, calib)
        truth.append(f.exact_world[::4])
    truth = np.concatenate(truth)
    rows = []
    for name, xyz in (
        ("VoxelMap centroids, 2 frames, free space", vmap.points(2)[0]),
        ("VoxelMap centroids, 2 frames, no free space", vmap.points(2, carve=False)[0]),
        ("VoxelBlockGrid TSDF zero crossings, weight >= 2", tsdf.surface_points(2.0)),
    ):
        keep = remove_outliers(xyz)
        rows.append({"engine": name, **surface_distance(xyz[keep], truth)})
    return rows
