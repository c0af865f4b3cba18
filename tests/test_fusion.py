"""The hashed voxel map (mapping/fusion.py) and free space (mapping/freespace.py): exact answers on made-up frames."""

from __future__ import annotations

import numpy as np
import pytest

from hawkstereo.geometry import backproject
from hawkstereo.mapping.freespace import carve, depth_images, frustum_blocks
from hawkstereo.mapping.fusion import BLOCK, VoxelMap
from hawkstereo.synth.raycast import camera, looking
from hawkstereo.transforms import invert, transform_points


def test_map_matches_a_plain_groupby_across_blocks_and_negative_coordinates():
    """Random points on both sides of zero, four frames: centroids, grey and frame counts equal a per-voxel
    reference computed with numpy (the block layout, int32 coordinates and float32 offsets lose nothing)."""
    rng = np.random.default_rng(0)
    voxel = 0.1
    vmap = VoxelMap(voxel)
    frames = [rng.uniform(-3, 3, (4000, 3)) + [1000.0, -2000.0, 50.0] for _ in range(4)]
    greys = [rng.uniform(0, 255, 4000) for _ in frames]
    sigmas = [rng.uniform(0.01, 0.2, 4000) for _ in frames]
    for p, g, s in zip(frames, greys, sigmas):
        vmap.integrate(p, g, s)
    pts, grey, sig = (np.concatenate(a) for a in (frames, greys, sigmas))
    frame_id = np.repeat(np.arange(4), 4000)
    keys, inverse = np.unique(np.floor(pts / voxel).astype(np.int64), axis=0, return_inverse=True)
    inverse = inverse.ravel()
    w = 1 / sig**2
    ref_xyz = np.stack([np.bincount(inverse, w * pts[:, a]) for a in range(3)], 1) / np.bincount(inverse, w)[:, None]
    ref_grey = np.bincount(inverse, w * grey) / np.bincount(inverse, w)
    ref_frames = np.array(
        [
            len(set(f))
            for f in np.split(frame_id[np.argsort(inverse, kind="stable")], np.cumsum(np.bincount(inverse))[:-1])
        ]
    )
    assert len(vmap) == len(keys)
    xyz, g, n = vmap.points(1)
    order = np.lexsort(np.floor(xyz / voxel).T[::-1])
    ref_order = np.lexsort(keys.T[::-1])
    np.testing.assert_allclose(xyz[order], ref_xyz[ref_order], atol=2e-5)
    np.testing.assert_allclose(g[order], ref_grey[ref_order], rtol=1e-4)
    np.testing.assert_array_equal(n[order], ref_frames[ref_order])
    assert len(vmap.points(3)[0]) == int((ref_frames >= 3).sum())
    weight = vmap.points(1, weights=True)[3]  # each voxel's inverse variance: its points' 1 / sigma^2 summed
    np.testing.assert_allclose(weight[order], np.bincount(inverse, w)[ref_order], rtol=1e-5)


def test_blocks_near_is_the_neighbourhood_only():
    """Voxels 1 m apart on a line: the lookup around one point returns its block and the next ones (a block
    is BLOCK voxels), never the far ones."""
    voxel = 0.05
    vmap = VoxelMap(voxel)
    line = np.c_[np.arange(0, 20, 1.0) + 0.025, np.full(20, 0.025), np.full(20, 0.025)]
    vmap.integrate(line, np.zeros(20))
    assert len(vmap) == 20 and vmap.blocks == 20
    xyz, _, _ = vmap.blocks_near(np.array([[5.0, 0.0, 0.0]]))
    np.testing.assert_allclose(xyz, line[5:6])  # 1 m is beyond one neighbouring block (0.2 m)
    xyz, _, _ = vmap.blocks_near(np.array([[5.0 + 2.5 * BLOCK * voxel, 0.0, 0.0]]))
    assert len(xyz) == 0
    assert vmap.nbytes >= vmap.blocks * BLOCK**3 * 4


def test_depth_images_invert_backprojection():
    calib = camera(64, 40, 50.0)
    rows, cols = np.mgrid[0:40, 0:64]
    z = 2.0 + (rows + cols) / 100.0
    xyz = backproject(rows.ravel(), cols.ravel(), z.ravel(), calib)
    depth, other = depth_images(xyz, [xyz[:, 2], np.arange(len(xyz))], calib)
    np.testing.assert_allclose(depth, z, rtol=1e-6)
    np.testing.assert_array_equal(other.ravel(), np.arange(len(xyz)))


def _wall_frame(calib, pose, depth_m, floater=None):
    """Camera-frame points of a wall at depth_m filling the view; ``floater`` = (depth, half-size px) patch."""
    rows, cols = (a.ravel() for a in np.mgrid[0 : calib.height, 0 : calib.width])
    z = np.full(rows.size, depth_m)
    if floater is not None:
        near = (np.abs(rows - calib.height // 2) <= floater[1]) & (np.abs(cols - calib.width // 2) <= floater[1])
        z[near] = floater[0]
    return backproject(rows, cols, z, calib)


def test_rays_of_other_frames_carve_a_floater_and_keep_the_wall():
    """A still camera sees a wall at 4 m; two frames also see a patch hanging at 2 m (a wrong match or a
    passer-by). Three later frames see the wall through it: the patch's voxels are carved, exactly, and the
    wall keeps every voxel."""
    calib = camera(160, 100, 110.0)
    pose = looking((0.0, 0.0, 1.0), 90.0)
    vmap = VoxelMap(0.05)
    for k in range(5):
        cam = _wall_frame(calib, pose, 4.0, floater=(2.0, 4) if k < 2 else None)
        vmap.integrate(transform_points(pose, cam), np.zeros(len(cam)), np.full(len(cam), 0.01))
        carve(vmap, pose, cam, np.full(len(cam), 0.01), calib)
    xyz, _, seen = vmap.points(2, carve=False)
    floater = transform_points(invert(pose), xyz)[:, 2] < 3
    assert floater.sum() > 0 and seen[floater].max() == 2
    assert vmap.carved() == floater.sum()  # 3 frames saw through each, 2 saw it
    kept, _, _ = vmap.points(2)
    assert len(kept) == len(xyz) - floater.sum()
    np.testing.assert_allclose(transform_points(invert(pose), kept)[:, 2], 4.0, atol=0.03)


def test_a_surface_seen_from_the_side_is_not_carved():
    """A wall seen from five positions along it (parallax): no voxel of it is carved by the others' rays."""
    calib = camera(160, 100, 110.0)
    vmap = VoxelMap(0.05)
    rng = np.random.default_rng(1)
    for k in range(5):
        pose = looking((0.3 * k, 0.0, 1.0), 90.0)
        cam = _wall_frame(calib, pose, 4.0)
        cam *= (1 + rng.normal(0, 0.002, len(cam)))[:, None]  # depth noise along the ray, sigma 8 mm at 4 m
        vmap.integrate(transform_points(pose, cam), np.zeros(len(cam)), np.full(len(cam), 0.008))
        carve(vmap, pose, cam, np.full(len(cam), 0.008), calib)
    assert vmap.carved() == 0


def test_frustum_blocks_cover_the_view():
    calib = camera(160, 100, 110.0)
    pose = looking((1.0, 2.0, 1.0), 30.0, 10.0)
    blocks = frustum_blocks(pose, calib, 5.0, 0.05)
    cam = _wall_frame(calib, pose, 5.0)[::7] * np.linspace(0.05, 1, 5)[:, None, None]
    world = transform_points(pose, cam.reshape(-1, 3))
    inside = {tuple(b) for b in np.floor(world / (BLOCK * 0.05)).astype(int)}
    assert inside <= {tuple(b) for b in blocks}
    assert len(blocks) < 3 * 5.0**3 * (160 / 110) * (100 / 110) / 3 / (BLOCK * 0.05) ** 3  # about the frustum


def test_bad_voxel_and_far_points_refused():
    from hawkstereo.errors import HawkStereoError

    with pytest.raises(HawkStereoError, match="voxel size"):
        VoxelMap(0.0)
    with pytest.raises(HawkStereoError, match="extent"):
        VoxelMap(0.05).integrate(np.array([[1e6, 0, 0]]), np.zeros(1))


def test_a_match_behind_the_wall_from_a_hovering_camera_is_contradicted():
    """A hovering camera (it does not move) sees a wall at 3 m; in two frames a patch of pixels matches wrongly
    at 9 m, behind the wall. Three later frames, from the same place, see the wall at those pixels: no camera
    there could have seen the patch, so its voxels go; the wall keeps every voxel."""
    calib = camera(160, 100, 110.0)
    pose = looking((0.0, 0.0, 1.0), 90.0)
    vmap = VoxelMap(0.05)
    for k in range(5):
        cam = _wall_frame(calib, pose, 3.0, floater=(9.0, 6) if k < 2 else None)
        vmap.integrate(transform_points(pose, cam), np.zeros(len(cam)), np.full(len(cam), 0.01), pose[:3, 3])
        carve(vmap, pose, cam, np.full(len(cam), 0.01), calib, carve_range_m=10.0)
    xyz, _, _ = vmap.points(2, carve=False)
    behind = transform_points(invert(pose), xyz)[:, 2] > 5
    assert behind.sum() > 0 and vmap.carved() == behind.sum()
    kept, _, _ = vmap.points(2)
    np.testing.assert_allclose(transform_points(invert(pose), kept)[:, 2], 3.0, atol=0.03)
    # seen from 1 m aside (parallax), the same patch is not judged: a camera there might see past an edge
    moved = VoxelMap(0.05)
    for k in range(5):
        p = looking((0.0 if k < 2 else 1.0, 0.0, 1.0), 90.0)
        cam = _wall_frame(calib, p, 3.0, floater=(9.0, 6) if k < 2 else None)
        moved.integrate(transform_points(p, cam), np.zeros(len(cam)), np.full(len(cam), 0.01), p[:3, 3])
        carve(moved, p, cam, np.full(len(cam), 0.01), calib, carve_range_m=10.0)
    far = transform_points(invert(pose), moved.points(2, carve=False)[0])[:, 2] > 5
    assert far.sum() > 0 and moved.carved() == 0


def test_fuse_cost_summaries_on_hand_written_rows():
    from hawkstereo.bench.fuse_cost import flatness, fuse_cost_curve, slowest_frames

    rows = [
        {"frame": k, "voxels": 100 * (k + 1), "fuse_cpu_ms": 10.0 + k, "map_mb": 1.0, "rss_mb": 2.0} for k in range(21)
    ]
    rows[7]["fuse_cpu_ms"] = 500.0  # a rehash
    curve = fuse_cost_curve(rows, bins=4)  # frame 0 (no map to look up) left out: 20 rows, 5 a stretch
    assert [c["frames"] for c in curve] == ["1-5", "6-10", "11-15", "16-20"]
    assert curve[0]["fuse_cpu_ms"] == 13.0 and curve[1]["fuse_cpu_ms"] == 19.0  # medians: the rehash is one
    assert curve[-1]["voxels_m"] == 2100 / 1e6
    assert flatness(rows)["fuse_cpu_ms"] == pytest.approx(29.5 / 11.5)  # ten stretches of two frames
    assert [r["frame"] for r in slowest_frames(rows, 2)] == [7, 20]


def test_committed_fuse_cost_and_nav_reports_are_their_json():
    import json
    from pathlib import Path

    from hawkstereo.bench.fuse_cost import fuse_cost_markdown
    from hawkstereo.bench.map_nav import nav_markdown

    docs = Path(__file__).resolve().parents[1] / "docs"
    fuse = json.loads((docs / "map_fuse_cost.json").read_text())
    text = (docs / "map_fuse_cost.md").read_text()
    assert fuse_cost_markdown(fuse, text.split("`")[1]) == text
    assert fuse["rows"][-1]["voxels"] >= 10_000_000 and max(fuse["flatness"].values()) < 1.25
    # docs/map.md's table: its "now" columns are this run's first and last tenth and their ratio
    map_md = (docs / "map.md").read_text()
    first, last = fuse["curve"][0], fuse["curve"][-1]
    for key in ("fuse_cpu_ms", "integrate_cpu_ms", "target_cpu_ms", "carve_cpu_ms", "rays_cpu_ms", "tsdf_cpu_ms"):
        assert f"| {first[key]:.1f} | {last[key]:.1f} | {fuse['flatness'][key]:.2f} |" in map_md, key
    now = f"{last['fuse_cpu_ms']:.0f} CPU ms"
    assert f"not met ({now} a frame now)" in map_md and f"({now} now)" in " ".join(map_md.split())
    worst = max(v for k, v in fuse["flatness"].items() if k.endswith("_cpu_ms"))
    assert f"within {100 * (worst - 1):.0f} % of the first tenth" in map_md
    nav = json.loads((docs / "map_nav.json").read_text())
    text = (docs / "map_nav.md").read_text()
    assert nav_markdown(nav, text.split("`")[1]) == text
    # the floaters table fuses the recordings' frames as build_map does: its default rules give the real rows
    for real in nav["real"]:
        rules = [row for row in nav["floaters"] if row["sequence"] == real["sequence"]]
        default = next(row for row in rules if row["rules"].endswith("(the default)"))
        kept = next(row for row in rules if row["rules"].endswith("(--keep-occluded)"))
        assert default["points"] <= kept["points"]
        if real["sequence"].startswith("EuRoC"):  # README, docs/map.md: none left beyond 10 m, with or without
            assert default["points_beyond_10m"] == kept["points_beyond_10m"] == 0  # the occlusion rule (edge gate)
            assert rules[0]["points_beyond_10m"] == 1  # "152 -> 1 point" under the oldest free-space rule
        assert (default["points"], default["points_beyond_10m"]) == (real["points"], real["points_beyond_10m"])
        assert default["points_lost"] == rules[0]["points"] - real["points"]


def test_a_map_that_grows_holds_what_a_large_one_holds():
    """`fusion.grown` copies the hash map when it fills (Open3D's own rehash stalled for seconds): a map that
    starts with room for 4 blocks and grows ends exactly as one that never grew, voxel for voxel."""
    calib = camera(160, 100, 110.0)
    small, large = VoxelMap(0.05, capacity_blocks=4), VoxelMap(0.05)
    for k in range(4):
        pose = looking((0.3 * k, 0.0, 1.0), 90.0)
        cam = _wall_frame(calib, pose, 3.0 + 0.2 * k, floater=(1.5, 6))
        for vmap in (small, large):
            vmap.integrate(transform_points(pose, cam), np.arange(len(cam)) % 256, np.full(len(cam), 0.02), pose[:3, 3])
            carve(vmap, pose, cam, np.full(len(cam), 0.02), calib)
    assert small.nbytes < large.nbytes or small.blocks > 4  # it grew
    for carved in (True, False):
        a, b = small.points(1, carve=carved), large.points(1, carve=carved)
        order_a, order_b = np.lexsort(a[0].T), np.lexsort(b[0].T)
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x[order_a], y[order_b])
    assert len(small) == len(large) and small.carved() == large.carved()


def test_the_frustum_among_the_maps_blocks_is_the_boxes_frustum_the_map_holds():
    """With few blocks in the map (a far reach) the frustum test runs on the map's blocks instead of the
    frustum's box: the same blocks, exactly."""
    calib = camera(160, 100, 110.0)
    vmap = VoxelMap(0.05)
    pose = looking((0.0, 0.0, 1.0), 90.0, 10.0)
    cam = _wall_frame(calib, looking((0.0, 0.0, 1.0), 60.0), 3.0)  # a wall partly outside the view
    vmap.integrate(transform_points(looking((0.0, 0.0, 1.0), 60.0), cam), np.zeros(len(cam)))
    box = {tuple(b) for b in frustum_blocks(pose, calib, 20.0, 0.05)}
    held = {tuple(b) for b in vmap.block_coords()}
    among = frustum_blocks(pose, calib, 20.0, 0.05, vmap)
    assert len(held) < len(box)  # the map's blocks are the smaller set: that path ran
    assert {tuple(b) for b in among} == box & held and 0 < len(among) < len(held)


def test_a_pixel_whose_own_sigma_reaches_its_depth_places_no_surface():
    """sigma_Z >= Z: the disparity is within one sigma of zero, so the depth could be anything from about half
    to infinity. Such pixels leave the cloud (a NaN sigma gives no verdict); their rays stay for free space."""
    from hawkstereo.mapping.clouds import CloudGate, frame_cloud

    calib = camera(5, 1, 110.0)
    depth = np.full((1, 5), 1.0, np.float32)
    sigma = np.array([[0.5, 0.999, 1.0, 2.0, np.nan]], np.float32)
    left = np.zeros((1, 5), np.uint8)
    cloud = frame_cloud(depth, calib, left, CloudGate(min_texture=0), sigma_m=sigma)
    np.testing.assert_array_equal(cloud.pixels[1], [0, 1, 4])
    np.testing.assert_array_equal(cloud.ray_depth_m, depth)  # every valid pixel is a ray
    kept = frame_cloud(depth, calib, left, CloudGate(min_texture=0, drop_unbounded=False), sigma_m=sigma)
    assert len(kept) == 5


def test_the_near_side_of_a_depth_edge_places_no_surface():
    """A bar at 1 m (8.25 px of disparity) before a wall at 4 m (2.06 px), and a hole (no depth) in the wall:
    within 2 px of the wall or of the hole a pixel's matching window straddled the edge (foreground fattening),
    so it places no surface; the wall beside the bar does (its neighbours are nearer, not farther), and so does
    every pixel with the gate off."""
    from hawkstereo.mapping.clouds import CloudGate, frame_cloud

    calib = camera(40, 5, 110.0)
    depth = np.full((5, 40), 4.0, np.float32)
    depth[:, 10:20] = 1.0  # the bar: columns 10-19
    depth[:, 30] = np.nan  # the hole
    left = np.zeros((5, 40), np.uint8)
    gate = CloudGate(min_texture=0, max_relative_sigma=1.0)  # reach beyond the wall
    cols = set(frame_cloud(depth, calib, left, gate).pixels[1].tolist())
    assert cols == set(range(40)) - {10, 11, 18, 19} - {28, 29, 30, 31, 32}
    assert len(frame_cloud(depth, calib, left, CloudGate(min_texture=0, max_relative_sigma=1.0, edge_px=0))) == 195


def test_rays_too_imprecise_for_a_surface_carve_a_floater_in_front_of_them():
    """A still camera looks at a wall at 4 m, beyond its precision reach (0.05 f B / sigma_d = 1.65 m): the wall
    is never a surface. Two frames also see a patch at 1 m (a wrong match). Three later frames see only the
    wall: their rays (every valid depth) pass through the patch and carve it, exactly; with the rays of the
    points alone nothing passes through it and it stays."""
    from dataclasses import replace

    from hawkstereo.mapping.clouds import CloudGate, frame_cloud
    from hawkstereo.mapping.freespace import cloud_images

    calib = camera(160, 100, 110.0)
    pose = looking((0.0, 0.0, 1.0), 90.0)
    left = np.zeros((calib.height, calib.width), np.uint8)
    patch = np.zeros((calib.height, calib.width), bool)
    patch[45:56, 75:86] = True
    results = []
    for gate in (CloudGate(min_texture=0), replace(CloudGate(min_texture=0), imprecise_rays=False)):
        vmap = VoxelMap(0.05)
        for k in range(5):
            depth = np.where(patch & (k < 2), 1.0, 4.0).astype(np.float32)
            cloud = frame_cloud(depth, calib, left, gate)
            assert cloud.max_range_m == pytest.approx(1.65) and np.all(cloud.xyz[:, 2] == 1.0)
            vmap.integrate(transform_points(pose, cloud.xyz), cloud.intensity, cloud.sigma_m, pose[:3, 3])
            carve(vmap, pose, cloud.xyz, cloud.sigma_m, calib, cloud.max_range_m, images=cloud_images(cloud, calib)[0])
        results.append((len(vmap.points(2, carve=False)[0]), vmap.carved(), len(vmap.points(2)[0])))
    (seen, carved, kept), (seen_points, carved_points, kept_points) = results
    assert seen > 0 and carved == seen and kept == 0  # 3 frames saw through each voxel, 2 saw it
    assert seen_points == seen and carved_points == 0 and kept_points == seen


def test_what_every_view_sees_behind_a_wall_is_occluded_and_a_window_keeps_it():
    """The patch matched at 9 m behind a 3 m wall, now from a camera that moved 1 m (parallax: the carve cannot
    judge it): from every camera that has it in view a confirmed wall stands in front of it, so `occluded` drops
    it and nothing of the wall. Cut a window into the wall where the patch is and it is kept: seen through it."""
    from hawkstereo.mapping.freespace import occluded

    calib = camera(160, 100, 110.0)

    def fused(window: bool):
        vmap, poses = VoxelMap(0.05), []
        for k in range(5):
            p = looking((0.0 if k < 2 else 1.0, 0.0, 1.0), 90.0)
            cam = _wall_frame(calib, p, 3.0, floater=(9.0, 6) if k < 2 else None)
            world = transform_points(p, cam)
            if window:  # no wall within 0.5 m of the patch's line of sight, from any camera
                world = world[~((np.abs(world[:, 0]) < 0.5) & (np.abs(world[:, 2] - 1.0) < 0.5) & (world[:, 1] < 5))]
            vmap.integrate(world, np.zeros(len(world)), np.full(len(world), 0.01), p[:3, 3])
            poses.append(p)
        xyz, _, seen = vmap.points(2)
        return xyz, seen, np.array(poses)

    xyz, seen, poses = fused(window=False)
    behind = transform_points(invert(poses[0]), xyz)[:, 2] > 5
    hidden = occluded(xyz, seen, poses, calib, 0.05)
    assert behind.sum() > 0 and np.array_equal(hidden, behind)
    xyz, seen, poses = fused(window=True)
    behind = transform_points(invert(poses[0]), xyz)[:, 2] > 5
    assert behind.sum() > 0 and not occluded(xyz, seen, poses, calib, 0.05).any()
