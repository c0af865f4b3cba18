"""`hawkstereo bench map --nav`: what a robot navigates by (docs/map.md), measured.

- the engines' accuracy on a ray-cast pass with stereo noise (`fuse_cost.engine_accuracy`);
- the occupancy grid of that pass against the grid of its exact depth, and its trunks' cells;
- the shared recordings (EuRoC, Karlsruhe; truth/INS poses, default preset, ``--trunks``): how far the map
  reaches from the camera path (floaters), voxels carved by free space, the grid's cells, the trunks (or why
  none), the fusion time per frame;
- floaters (`floaters`): each recording's frames matched once, fused under the free-space rules before issue
  18's cure and with each part of it: the points beyond 10 m of the camera path (EuRoC's room is a few metres
  across: there they are floaters; Karlsruhe's street reaches 74 m) and the surface points each rule costs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

REAL = (
    ("EuRoC V1_01 (micro)", "euroc_V1_01_easy_micro"),
    ("Karlsruhe 2010_03_09_0023", "karlsruhe_2010_03_09_drive_0023"),
)


def raycast_occupancy(*, frames: int = 24, step_m: float = 0.2, seed: int = 0) -> dict:
    """The grid of a noisy ray-cast pass (the map's points after the two-frame rule and free space) scored
    against the grid of the same pass's exact depth."""
    from hawkstereo.mapping.clouds import CloudGate, max_range_m
    from hawkstereo.mapping.freespace import carve
    from hawkstereo.mapping.fusion import VoxelMap, remove_outliers
    from hawkstereo.mapping.occupancy import FreeRays, occupancy_grid, score_occupancy
    from hawkstereo.synth.raycast import camera, noisy_pass, orchard_row
    from hawkstereo.transforms import transform_points

    calib, orchard = camera(), orchard_row(20.0, seed=seed)
    vmap, rays, true_rays, truth, cams = VoxelMap(0.05), FreeRays(0.1), FreeRays(0.1), [], []
    for f in noisy_pass(orchard, frames, step_m, seed, CloudGate()):
        world = transform_points(f.pose, f.cam)
        vmap.integrate(world, np.full(len(f.cam), 128.0), f.sigma_m, f.pose[:3, 3])
        carve(vmap, f.pose, f.cam, f.sigma_m, calib, max_range_m(calib, CloudGate()))  # build_map's: its reach
        rays.add(f.pose[:3, 3], world)
        true_rays.add(f.pose[:3, 3], f.exact_world)
        truth.append(f.exact_world)
        cams.append(f.pose[:3, 3])
    xyz = vmap.points(2)[0]
    xyz = xyz[remove_outliers(xyz)]
    cams = np.array(cams)
    true_grid = occupancy_grid(np.concatenate(truth), true_rays, cams)
    grid = occupancy_grid(xyz, rays, cams, rig_height_m=true_grid.rig_height_m)
    return {
        "frames": frames,
        "step_m": step_m,
        "cells": grid.counts(),
        "truth_cells": true_grid.counts(),
        **score_occupancy(grid, true_grid, orchard.trunk_table()),
    }


def real_row(title: str, path: Path) -> dict:
    import tempfile

    from hawkstereo.mapping.build import MapConfig, build_map
    from hawkstereo.mapping.report import map_summary, write_map_outputs
    from hawkstereo.sequences import open_sequence

    seq = open_sequence(path)
    result = build_map(seq, MapConfig(poses="gt"))
    summary, found = map_summary(seq, result, trunks=True)
    with tempfile.TemporaryDirectory() as tmp:
        write_map_outputs(Path(tmp), seq, result, summary, found)
    trunks = summary["trunks"]
    return {
        "sequence": title,
        "frames": summary["frames_used"],
        "points": summary["points_in_map"],
        "to_path_median_m": summary["distance_to_path_m"]["median"],
        "to_path_max_m": summary["distance_to_path_m"]["max"],
        "points_beyond_10m": summary["distance_to_path_m"]["points_beyond_10m"],
        "voxels_carved": summary["voxels_carved"],
        "free_cells": summary["occupancy"].get("free"),
        "occupied_cells": summary["occupancy"].get("occupied"),
        "unknown_cells": summary["occupancy"].get("unknown"),
        "rig_height_m": summary["occupancy"].get("rig_height_m"),
        "trunks": trunks.get("found"),
        "trunk_error": trunks.get("error", ""),
        "mesh_triangles": summary.get("mesh_triangles"),
        "fuse_per_frame_s": summary["timings_s"]["fuse_per_frame_median"],
        "pipeline_per_frame_s": summary["timings_s"]["pipeline_per_frame_median"],
    }


REAL_KEYS = (
    "sequence",
    "frames",
    "points",
    "to_path_median_m",
    "to_path_max_m",
    "points_beyond_10m",
    "voxels_carved",
    "free_cells",
    "occupied_cells",
    "unknown_cells",
    "rig_height_m",
    "trunks",
    "mesh_triangles",
    "fuse_per_frame_s",
    "pipeline_per_frame_s",
)


# (name, MapConfig.carve_range_m (None: the frame's reach), CloudGate.imprecise_rays, CloudGate.drop_unbounded,
#  MapConfig.drop_occluded)
FLOATER_RULES = (
    ("before: rays of the points, carved to 8 m", 8.0, False, False, False),
    ("rays of the points, carved to each frame's reach", None, False, False, False),
    ("rays of every valid textured depth, to the reach", None, True, False, False),
    ("+ no surface where sigma_Z >= Z (--keep-occluded)", None, True, True, False),
    ("+ nothing every view sees behind a confirmed surface (the default)", None, True, True, True),
)
FLOATER_KEYS = ("sequence", "rules", "points", "points_beyond_10m", "to_path_max_m", "voxels_carved", "points_lost")


def floaters(title: str, path: Path, log=print) -> list[dict]:
    """A recording's frames matched once (`build_map`'s pipeline and poses), then fused under each of `FLOATER_RULES`
    as `build_map` fuses them (integrate, free space, the two-frame rule, outlier removal): the map points,
    those more than 10 m from the camera path, and the surface points each rule costs against the first."""
    from dataclasses import replace

    from scipy.spatial import cKDTree

    from hawkstereo.mapping.build import MapConfig
    from hawkstereo.mapping.clouds import frame_cloud
    from hawkstereo.mapping.freespace import carve, cloud_images, occluded
    from hawkstereo.mapping.fusion import VoxelMap, remove_outliers
    from hawkstereo.pipeline import run_pipeline
    from hawkstereo.sequences import open_sequence
    from hawkstereo.transforms import transform_points

    seq, config = open_sequence(path), MapConfig(poses="gt")
    frames = []
    for k in np.flatnonzero(np.isfinite(seq.truth_poses).all(axis=(1, 2))):
        left, right = seq.read(int(k))
        # build_map's worker's call (`frames.match_frame`), its depth kept for every rule
        r = run_pipeline(left, right, seq.calib, **config.pipeline.pipeline_kwargs(check_rectification=False))
        h, w = left.shape[:2]  # build_map's: free space and the mesh draw the frame's image (Karlsruhe has no size)
        calib = seq.calib if seq.calib.size else seq.calib.with_image_size(w, h)
        frames.append((seq.truth_poses[k], left, r, calib))
    path_xyz = np.array([f[0][:3, 3] for f in frames])
    rows = []
    for name, carve_range, imprecise, unbounded, drop_occluded in FLOATER_RULES:
        gate = replace(config.cloud_gate(), imprecise_rays=imprecise, drop_unbounded=unbounded)
        vmap = VoxelMap(config.voxel_m)
        for pose, left, r, calib in frames:
            cloud = frame_cloud(r.depth_m, r.calib, left, gate, r.disparity_fine.eta, sigma_m=r.depth_sigma_m)
            vmap.integrate(transform_points(pose, cloud.xyz), cloud.intensity, cloud.sigma_m, pose[:3, 3])
            reach = cloud.max_range_m if carve_range is None else carve_range
            carve(vmap, pose, cloud.xyz, cloud.sigma_m, calib, reach, images=cloud_images(cloud, calib)[0])
        xyz, _, seen = vmap.points(min(config.min_frames, len(frames)))
        if drop_occluded:
            xyz = xyz[~occluded(xyz, seen, np.array([f[0] for f in frames]), frames[0][3], config.voxel_m)]
        xyz = xyz[remove_outliers(xyz, config.outlier_neighbours, config.outlier_std_ratio)]
        reach_m, _ = cKDTree(path_xyz).query(xyz)
        rows.append(
            {
                "sequence": title,
                "rules": name,
                "points": int(len(xyz)),
                "points_beyond_10m": int((reach_m > 10).sum()),
                "to_path_max_m": float(reach_m.max()),
                "voxels_carved": vmap.carved(),
            }
        )
        rows[-1]["points_lost"] = rows[0]["points"] - rows[-1]["points"]
        log(f"floaters: {rows[-1]}")
    return rows


def run_nav(data_root: Path, log=print) -> dict:
    from hawkstereo.bench.fuse_cost import engine_accuracy

    payload = {"accuracy": engine_accuracy(), "occupancy": raycast_occupancy(), "real": []}
    log(f"accuracy {payload['accuracy']}\noccupancy {payload['occupancy']}")
    for title, folder in REAL:
        if (Path(data_root) / folder).is_dir():
            payload["real"].append(real_row(title, Path(data_root) / folder))
            log(f"{title}: {payload['real'][-1]}")
        else:
            log(f"skipped {title}: {Path(data_root) / folder} is absent")
    payload["floaters"] = [
        row
        for title, folder in REAL
        if (Path(data_root) / folder).is_dir()
        for row in floaters(title, Path(data_root) / folder, log)
    ]
    return payload


def nav_markdown(payload: dict, command: str) -> str:
    from hawkstereo.bench.fuse_cost import accuracy_table
    from hawkstereo.report import markdown_table

    occ = payload["occupancy"]
    md = [
        "# Map for navigation: engines, occupancy, real recordings\n",
        f"`{command}`\n",
        "## Engines against the true surface (24 ray-cast frames 0.2 m apart, sigma_d 0.25 px)\n",
        accuracy_table(payload["accuracy"]),
        "\n## Occupancy grid of the same pass against the grid of its exact depth (10 cm cells)\n",
        markdown_table(
            [occ],
            [
                "free_called_free",
                "free_called_occupied",
                "occupied_called_occupied",
                "occupied_called_free",
                "trunks_in_view",
                "trunks_called_occupied",
                "cells_truly_free",
                "cells_truly_occupied",
            ],
            digits=3,
        ),
    ]
    if payload["real"]:
        md += ["\n## Real recordings (truth / INS poses, `hawk` preset, `--trunks`)\n"]
        md.append(markdown_table(payload["real"], list(REAL_KEYS), digits=3))
        for row in payload["real"]:
            if row["trunk_error"]:
                md.append(f"- {row['sequence']}: {row['trunk_error']}")
    if payload.get("floaters"):
        md += [
            "\n## Floaters: free space, rule by rule (each recording's frames matched once, fused as `build_map` "
            "fuses them; `points_lost`: surface points against its first row)\n",
            markdown_table(payload["floaters"], list(FLOATER_KEYS), digits=2),
        ]
    return "\n".join(md) + "\n"


def write_nav(out: Path, payload: dict, command: str) -> None:
    from hawkstereo.report import write_results

    write_results(out, "map_nav", payload, nav_markdown(payload, command))
