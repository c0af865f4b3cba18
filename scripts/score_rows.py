"""Score the rows stage (mapping/rows.py) on the synthetic plantings with the map's own trunk detector.

The orchard of `synth.scene.make_layout` (the rendered sequences' layout: 6 rows 4 m apart, trees 2 m apart,
'disorderly' leaves about 12 % of the trees out) is ray-cast (synth/raycast.py: exact geometry, crowns as one
sphere per tree) from a camera driven along an aisle, 1 m up, looking to both sides; each frame's depth gets
stereo noise (sigma_d 0.25 px) and the map's precision gate, is fused into the voxel map, and the trunks and rows
are found as `hawkstereo map --trunks` finds them, then scored against the truth.

    PYTHONPATH=src python scripts/score_rows.py [--planting disorderly] [--seed 0] [--length 40] [--step 0.5]

Prints one JSON object: trunk score (matched / visible, position error) and the rows score (`score_rows`).
With ``--map OUT --sequence SEQ`` it scores the rows of a map `hawkstereo map SEQ --trunks --out OUT` wrote
(its trunks.csv and map.ply) against the sequence's truth instead.
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def main() -> None:
    from hawkstereo.geometry import backproject
    from hawkstereo.mapping import evaluate
    from hawkstereo.mapping.clouds import CloudGate, max_range_m
    from hawkstereo.mapping.fusion import VoxelMap, remove_outliers
    from hawkstereo.mapping.occupancy import LocalGround
    from hawkstereo.mapping.rows import analyse, rows_summary, score_rows
    from hawkstereo.mapping.trunks import detect_trunks, score_trunks
    from hawkstereo.synth.raycast import RaycastOrchard, Tree, camera, depth_image, looking, stereo_noise
    from hawkstereo.synth.scene import make_layout
    from hawkstereo.transforms import transform_points

    ap = argparse.ArgumentParser()
    ap.add_argument("--planting", default="disorderly")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--length", type=float, default=40.0, help="metres driven along the aisle from y = -10")
    ap.add_argument("--step", type=float, default=0.5, help="metres between frames")
    ap.add_argument("--aisle", type=float, default=0.0, help="x of the aisle driven (rows at +-2, +-6, +-10)")
    ap.add_argument("--height", type=float, default=1.0, help="camera height (m); 3 = a UAV over the aisle")
    ap.add_argument("--pitch", type=float, default=10.0, help="camera tilt down (deg)")
    ap.add_argument("--map", default=None, help="a map folder written by hawkstereo map --trunks")
    ap.add_argument("--sequence", default=None, help="the synthetic sequence that map was made from")
    args = ap.parse_args()
    if args.map:
        print(json.dumps(score_map(args.map, args.sequence), indent=1))
        return

    layout = make_layout(args.seed, args.planting)
    trees = [
        Tree(t.x, t.y, t.trunk_radius, t.trunk_height, float(np.mean([c[3] for c in t.crown]))) for t in layout.trees
    ]
    orchard = RaycastOrchard(trees, (-20.0, 20.0, -40.0, 70.0))
    calib, scene, rng, gate = camera(), orchard.scene(), np.random.default_rng(args.seed), CloudGate()
    reach = max_range_m(calib, gate)
    vmap, views, exact = VoxelMap(0.05), [], []
    for y in np.arange(-10.0, -10.0 + args.length, args.step):
        for yaw in (0.0, 180.0):
            pose = looking((args.aisle, y, args.height), yaw, args.pitch)
            z_true = depth_image(scene, calib, pose)
            z = stereo_noise(z_true, calib, gate.sigma_d_px, rng)
            r, c = np.nonzero(np.isfinite(z) & (z >= gate.min_depth_m) & (z <= reach))
            sigma = z[r, c].astype(np.float64) ** 2 * gate.sigma_d_px / (calib.fx * calib.baseline_m)
            world = transform_points(pose, backproject(r, c, z[r, c], calib))
            vmap.integrate(world, np.full(len(r), 128.0), sigma, pose[:3, 3])
            views.append(pose[:3, 3])
            r, c = np.nonzero(np.isfinite(z_true) & (z_true <= reach))
            exact.append(transform_points(pose, backproject(r, c, z_true[r, c], calib))[::4])
    xyz, _, seen = vmap.points(2)
    keep = remove_outliers(xyz)
    xyz, seen = xyz[keep], seen[keep]
    trunks = detect_trunks(xyz, viewpoints=np.array(views), local_ground=LocalGround(xyz), frames=seen)
    truth = np.array([[t.x, t.y, 0.0, t.radius] for t in trees])
    visible = evaluate.trunks_seen(truth, np.vstack(exact))
    tscore = score_trunks(trunks, truth, origin_xy=(args.aisle, -10.0), visible=visible)
    found, measures = analyse(trunks, xyz)
    out = {
        "planting": args.planting,
        "seed": args.seed,
        "frames": len(views),
        "map_points": int(len(xyz)),
        "trunks": {k: tscore[k] for k in ("truth_visible", "detected", "matched", "false_positives")}
        | {"position_error_median_m": tscore["position_error_m"]["median"]},
        "rows": rows_summary(found, measures) | {"score": score_rows(found, truth[:, :2], visible)},
        "trees": tree_errors(trunks, measures, trees),
    }
    print(json.dumps(out, indent=1))


def tree_errors(trunks, measures, trees) -> dict:
    """Measured height and along-row canopy width of each found tree against its ray-cast sphere crown (top at
    height + 1.8 r, 2 r wide; a 5-95 % extent of a fully seen sphere is about 0.9 of it)."""
    truth = np.array([[t.x, t.y, t.height + 1.8 * t.crown_m, 2 * t.crown_m] for t in trees])
    dh, dw = [], []
    for tr, m in zip(trunks, measures):
        k = int(np.argmin(np.hypot(truth[:, 0] - tr.x, truth[:, 1] - tr.y)))
        if m["height_m"] is not None:
            dh.append(m["height_m"] - truth[k, 2])
            dw.append(m["canopy_along_m"] - truth[k, 3])
    med = lambda v: float(np.median(v)) if v else None  # noqa: E731
    p90 = lambda v: float(np.percentile(np.abs(v), 90)) if v else None  # noqa: E731
    return {
        "measured": len(dh),
        "height_error_median_m": med(dh),
        "height_abs_error_p90_m": p90(dh),
        "canopy_along_error_median_m": med(dw),
        "canopy_along_abs_error_p90_m": p90(dw),
    }


def score_map(map_dir: str, sequence: str) -> dict:
    import csv
    from pathlib import Path

    import open3d as o3d

    from hawkstereo.mapping import evaluate
    from hawkstereo.mapping.rows import analyse, rows_summary, score_rows
    from hawkstereo.mapping.trunks import Trunk, read_trunks_csv
    from hawkstereo.sequences import open_sequence

    out, seq = Path(map_dir), open_sequence(Path(sequence))
    with (out / "trunks.csv").open() as handle:
        trunks = [
            Trunk(*(float(r[k]) for k in ("x", "y", "z_base", "radius")), int(r["n_points"]), float(r["lean_deg"]))
            for r in csv.DictReader(handle)
        ]
    xyz = np.asarray(o3d.io.read_point_cloud(str(out / "map.ply")).points)
    summary = json.loads((out / "map.json").read_text())
    t = read_trunks_csv(seq.trunks_path)
    truth = np.column_stack([t.x, t.y, t.z_base, t.radius])
    visible = evaluate.trunks_seen(truth, evaluate.truth_cloud(seq, max_depth_m=summary["frames"][0]["max_range_m"]))
    found, measures = analyse(trunks, xyz)
    score = summary["trunks"].get("score", {})
    return {
        "map": str(out),
        "trunks": {k: score.get(k) for k in ("truth_visible", "detected", "matched", "false_positives")},
        "rows": rows_summary(found, measures) | {"score": score_rows(found, truth[:, :2], visible)},
    }


if __name__ == "__main__":
    main()
