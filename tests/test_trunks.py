"""Trunk detection on synthetic orchard clouds with exact answers, and trunk scoring."""

import numpy as np
import pytest

from hawkstereo.errors import HawkStereoError
from hawkstereo.mapping.trunks import (
    Trunk,
    detect_trunks,
    fit_ground_plane,
    read_trunks_csv,
    score_trunks,
    trunks_markdown,
    write_trunks_csv,
)

TILT = np.deg2rad(2.0)
NORMAL = np.array([np.sin(TILT), 0.0, np.cos(TILT)])  # ground rises 2 deg toward -x
OFFSET = 0.3
VIEW = np.array([4.0, -1.0, 3.0])  # camera position; trunks are seen from here


def ground_z(x, y):
    return (OFFSET - NORMAL[0] * x - NORMAL[1] * y) / NORMAL[2]


def orchard(sigma, seed=0):
    """Ground, 8 half-seen trunks (rows x = 2, 6; trees every 2 m in y), crowns, clutter.

    Trunk points cover a 120 deg arc facing VIEW, from the ground to 1.1 m, with Gaussian
    noise of ``sigma`` along the viewing ray (stereo depth noise). Returns (points, truth Nx4).
    """
    rng = np.random.default_rng(seed)
    parts = []
    gx, gy = rng.uniform(-1, 9, 40000), rng.uniform(-1, 11, 40000)
    parts.append(np.c_[gx, gy, ground_z(gx, gy) + rng.normal(0, 0.02, gx.size)])
    truth = []
    for k, (x, y) in enumerate([(2, 2), (2, 4), (2, 6), (2, 8), (6, 2), (6, 4), (6, 6), (6, 8)]):
        x, y, r = x + rng.uniform(-0.2, 0.2), y + rng.uniform(-0.2, 0.2), 0.08 + 0.01 * k
        zb = ground_z(x, y)
        truth.append((x, y, zb, r))
        facing = np.arctan2(VIEW[1] - y, VIEW[0] - x)
        a, h = facing + np.deg2rad(rng.uniform(-60, 60, 800)), rng.uniform(0, 1.1, 800)
        p = np.c_[x + r * np.cos(a), y + r * np.sin(a), zb + h]
        ray = (p - VIEW) / np.linalg.norm(p - VIEW, axis=1, keepdims=True)
        parts.append(p + ray * rng.normal(0, sigma, (len(p), 1)))
        u = rng.normal(size=(1500, 3))  # crown: ellipsoid surface from 1.2 m to 2.8 m
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        parts.append(np.array([x, y, zb + 2.0]) + u * (0.9, 0.9, 0.8) + rng.normal(0, 0.05, (1500, 3)))
    parts.append(rng.uniform((-1, -1, 0), (9, 11, 3), (600, 3)))  # sparse clutter
    bx, by = rng.uniform(3.3, 4.7, 3000), rng.uniform(4.3, 5.7, 3000)  # tall-grass patch: too wide
    parts.append(np.c_[bx, by, ground_z(bx, by) + rng.uniform(0.25, 0.8, 3000)])
    bush = rng.normal(0, 1, (600, 3)) * (0.12, 0.12, 0.05) + (4.0, 8.0, 0.0)  # low bush: too short
    bush[:, 2] += ground_z(bush[:, 0], bush[:, 1]) + 0.35
    parts.append(bush)
    return np.concatenate(parts), np.array(truth)


def errors(trunks, truth):
    found = np.array([[t.x, t.y, t.radius] for t in trunks])
    nearest = [np.argmin(np.hypot(*(found[:, :2] - tr[:2]).T)) for tr in truth]
    centre = np.array([np.hypot(*(found[j, :2] - tr[:2])) for j, tr in zip(nearest, truth)])
    radius = np.array([abs(found[j, 2] - tr[3]) for j, tr in zip(nearest, truth)])
    return nearest, centre, radius


def test_ground_plane_tilted_with_offset():
    points, _ = orchard(0.02)
    plane = fit_ground_plane(points)
    assert plane[2] > 0 and np.isclose(np.linalg.norm(plane[:3]), 1)
    assert np.degrees(np.arccos(plane[:3] @ NORMAL)) < 1.0
    assert abs(-plane[3] - OFFSET) < 0.02


# At 3 cm the noise nears the sagitta of a 120 deg arc of an 8 cm trunk (4 cm): the circle
# shrinks toward the seen side, so that level gets 6 cm / 4 cm (5 seeds measured: 5.2 / 3.1 cm).
@pytest.mark.parametrize("sigma, centre_tol, radius_tol", [(0.01, 0.02, 0.015), (0.02, 0.05, 0.03), (0.03, 0.06, 0.04)])
def test_trunks_low_noise(sigma, centre_tol, radius_tol):
    points, truth = orchard(sigma)
    trunks = detect_trunks(points)
    assert len(trunks) == len(truth)  # no crown, clutter, grass patch or bush taken for a trunk
    nearest, centre, radius = errors(trunks, truth)
    assert sorted(nearest) == list(range(len(truth)))
    assert centre.max() < centre_tol and radius.max() < radius_tol
    for j, tr in zip(nearest, truth):
        assert abs(trunks[j].z_base - tr[2]) < 0.02 and trunks[j].n_points > 300


@pytest.mark.parametrize("sigma", [0.05, 0.10])
def test_trunks_high_noise(sigma):
    points, truth = orchard(sigma, seed=1)
    trunks = detect_trunks(points)
    assert len(trunks) == len(truth)
    nearest, centre, _ = errors(trunks, truth)
    assert sorted(nearest) == list(range(len(truth)))
    assert centre.max() < 0.15


def test_no_trunks_without_trunks():
    points, truth = orchard(0.02)
    near_trunk = np.zeros(len(points), bool)
    for x, y, zb, r in truth:  # drop the trunks, keep ground, crowns and clutter
        near_trunk |= (np.hypot(points[:, 0] - x, points[:, 1] - y) < r + 0.1) & (points[:, 2] < zb + 1.15)
    assert detect_trunks(points[~near_trunk], ground=fit_ground_plane(points)) == []


def test_too_few_points():
    with pytest.raises(HawkStereoError, match="at least"):
        fit_ground_plane(np.zeros((10, 3)))
    with pytest.raises(HawkStereoError, match="Nx3"):
        detect_trunks(np.zeros((10, 2)))


def test_score_exact():
    truth = np.array(
        [
            [3.0, 4.0, 0.0, 0.10],  # 5 m from the origin
            [0.0, 10.0, 0.0, 0.10],  # 10 m
            [6.0, 8.0, 0.0, 0.10],  # 10 m, missed
            [0.0, -20.0, 0.0, 0.1],
        ]
    )  # not visible
    det = [
        Trunk(3.0, 4.3, 0.0, 0.12, 50),  # 0.3 m off trunk 0, 0.12 m farther from the origin
        Trunk(0.1, 10.0, 0.0, 0.05, 50),  # 0.1 m off trunk 1, same distance to 1e-3
        Trunk(0.0, -20.2, 0.0, 0.1, 50),  # matches the invisible trunk: neither match nor FP
        Trunk(20.0, 20.0, 0.0, 0.1, 50),
    ]  # false positive
    s = score_trunks(det, truth, origin_xy=(0.0, 0.0), visible=np.array([True, True, True, False]))
    assert (s["truth_visible"], s["detected"], s["matched"], s["false_positives"]) == (3, 4, 2, 1)
    assert s["detection_rate"] == pytest.approx(2 / 3)
    assert s["position_error_m"]["median"] == pytest.approx(0.2)
    assert s["position_error_m"]["p90"] == pytest.approx(0.28)
    assert s["radius_error_m"]["median"] == pytest.approx(0.035)
    t0, t1, t2 = s["trees"]
    assert (t0["id"], t1["id"], t2["id"]) == (0, 1, 2)
    assert t0["true_distance_m"] == pytest.approx(5.0)
    assert t0["measured_distance_m"] == pytest.approx(np.hypot(3.0, 4.3))
    assert t0["error_pct"] == pytest.approx(100 * (np.hypot(3.0, 4.3) - 5.0) / 5.0)
    assert t1["error_m"] == pytest.approx(np.hypot(0.1, 10.0) - 10.0)
    assert t2["measured_distance_m"] is None and t2["true_distance_m"] == pytest.approx(10.0)
    md = trunks_markdown(s)
    assert md.count("\n|") == 4 and "missed" in md and "Matched 2 of 3" in md
    assert s["targets"] is None  # no path given
    # issue 18's population: a path along y = -3 from x = 0 to 4 m; trunk 0 is 7 m from it, trunks 1 and 2 are 13
    # and 11.2 m, so of the visible trunks only trunk 0 counts; precision: 3 of 4 detections lie on a true trunk
    path = np.c_[np.linspace(0.0, 4.0, 5), np.full(5, -3.0)]
    target = score_trunks(det, truth, origin_xy=(0.0, 0.0), visible=np.array([True, True, True, False]), path_xy=path)[
        "targets"
    ]
    assert (target["visible"], target["matched"], target["recall"]) == (1, 1, 1.0)
    assert target["precision"] == pytest.approx(3 / 4)
    assert target["position_error_median_m"] == pytest.approx(0.3)
    assert target["radius_error_median_m"] == pytest.approx(0.02)
    # beyond match_radius_m nothing matches; an empty detection list scores cleanly
    assert score_trunks(det, truth, origin_xy=(0, 0), match_radius_m=0.05)["matched"] == 0
    empty = score_trunks([], truth, origin_xy=(0, 0))
    assert empty["matched"] == 0 and empty["position_error_m"]["median"] is None


def test_csv_round_trip(tmp_path):
    trunks = [Trunk(1.25, 2.5, 0.1, 0.12, 40), Trunk(-3.0, 4.0, 0.0, 0.08, 7)]
    write_trunks_csv(tmp_path / "det.csv", trunks)
    assert (tmp_path / "det.csv").read_text().splitlines()[
        0
    ] == "x,y,z_base,radius,lean_deg,n_points,n_frames,confidence"
    got = read_trunks_csv(tmp_path / "det.csv")
    assert got.x.tolist() == [1.25, -3.0] and got["radius"].tolist() == [0.12, 0.08]
    (tmp_path / "trunks.csv").write_text("id,x,y,z_base,radius,height\n0,1.0,2.0,0.0,0.1,1.1\n1,5.0,2.0,0.0,0.15,1.0\n")
    truth = read_trunks_csv(tmp_path / "trunks.csv")
    assert truth.dtype.names == ("x", "y", "z_base", "radius") and truth.y.tolist() == [2.0, 2.0]
    assert score_trunks(trunks, truth, origin_xy=(0, 0))["detected"] == 2
    (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
    with pytest.raises(HawkStereoError, match="bad.csv"):
        read_trunks_csv(tmp_path / "bad.csv")


def test_ray_fit_handles_depth_smear_along_the_viewing_ray():
    """Stereo noise lies along the ray: 10 cm of it breaks a circle fit, not the ray-aware fit."""
    from hawkstereo.mapping.trunks import _circle, _ray_fit

    rng = np.random.default_rng(7)
    centre, radius, view = np.array([5.0, 2.0]), 0.12, np.array([0.0, 0.0])
    to_view = (view - centre) / np.linalg.norm(view - centre)
    ang0 = np.arctan2(to_view[1], to_view[0])
    phi = ang0 + np.arcsin(rng.uniform(-1, 1, 3000))  # the visible half, uniform across the image
    surface = centre + radius * np.c_[np.cos(phi), np.sin(phi)]
    ray = (surface - view) / np.linalg.norm(surface - view, axis=1, keepdims=True)
    xy = surface + ray * rng.normal(0, 0.10, (len(surface), 1))
    x, y, r = _ray_fit(xy, view[None], 0.35)
    assert np.hypot(x - centre[0], y - centre[1]) < 0.03
    assert abs(r - radius) < 0.02
    cx, cy, cr = _circle(xy, 0.35)
    assert abs(cr - radius) > 0.05  # what the circle fit makes of the smear


def test_ray_fit_weighs_each_point_by_the_frames_that_saw_it():
    """The stereo smear around a trunk is voxels seen by two frames, behind and beside the surface; the
    surface's voxels are seen by many. Weighted by those counts the fit comes back to the trunk."""
    from hawkstereo.mapping.trunks import _ray_fit

    rng = np.random.default_rng(3)
    centre, radius, view = np.array([6.0, 0.0]), 0.10, np.array([0.0, 0.0])
    phi = np.pi + np.arcsin(rng.uniform(-1, 1, 400))  # the half facing the camera
    surface = centre + radius * np.c_[np.cos(phi), np.sin(phi)] + rng.normal(0, 0.005, (400, 2))
    smear = centre + np.c_[rng.uniform(-0.05, 0.25, 400), rng.uniform(-0.18, 0.18, 400)]  # behind and wider
    xy = np.vstack([surface, smear])
    seen = np.r_[np.full(400, 8.0), np.full(400, 2.0)]
    plain, weighted = _ray_fit(xy, view[None], 0.35), _ray_fit(xy, view[None], 0.35, seen)
    error = lambda fit: (np.hypot(fit[0] - centre[0], fit[1] - centre[1]), abs(fit[2] - radius))  # noqa: E731
    (p_pos, p_rad), (w_pos, w_rad) = error(plain), error(weighted)
    assert w_pos < 0.6 * p_pos and w_rad < 0.6 * p_rad
    assert _ray_fit(xy, view[None], 0.35, np.ones(len(xy))) == plain  # equal weights: the plain fit


def test_empty_csv_is_the_header_alone(tmp_path):
    write_trunks_csv(tmp_path / "none.csv", [])
    assert (tmp_path / "none.csv").read_text() == "x,y,z_base,radius,lean_deg,n_points,n_frames,confidence\n"
    assert len(read_trunks_csv(tmp_path / "none.csv")) == 0


def test_trunks_on_a_terraced_field_use_the_local_ground():
    """The orchard with its far row on a terrace 1 m higher: one plane cannot hold both rows (the band above
    it misses the high row), the ground of each neighbourhood does: all 8 trunks, bases on their terrace."""
    from hawkstereo.mapping.occupancy import LocalGround

    points, truth = orchard(0.02)
    step = points[:, 0] > 4.0
    points[step, 2] += 1.0
    truth[truth[:, 0] > 4.0, 2] += 1.0
    frames = np.full(len(points), 3)
    trunks = detect_trunks(points, local_ground=LocalGround(points), frames=frames)
    assert len(trunks) == len(truth)
    nearest, centre, _ = errors(trunks, truth)
    assert sorted(nearest) == list(range(len(truth))) and centre.max() < 0.05
    for j, tr in zip(nearest, truth):
        assert abs(trunks[j].z_base - tr[2]) < 0.05
        assert (
            trunks[j].n_frames == 3 and trunks[j].confidence == 1.0 and trunks[j].lean_deg < 5
        )  # upright; half-seen: +-3 deg
    high_row = sum(t.x > 4 for t in detect_trunks(points, ground=fit_ground_plane(points[~step])))
    assert high_row == 0  # what the one plane of the low field makes of the terrace


def test_lean_of_a_leaning_trunk():
    """A trunk leaning 10 deg (its axis moves 0.1 m per 0.57 m of height) is measured leaning 10 deg."""
    from hawkstereo.mapping.trunks import _lean_and_cover

    rng = np.random.default_rng(3)
    h = rng.uniform(0.25, 0.85, 4000)
    a = rng.uniform(0, 2 * np.pi, 4000)
    xy = np.c_[0.1 * np.cos(a) + np.tan(np.radians(10)) * h, 0.1 * np.sin(a)]
    lean, cover = _lean_and_cover(xy, h, (0.25, 0.85))
    assert lean == pytest.approx(10.0, abs=0.5) and cover == 1.0


def test_the_fit_weighs_each_point_by_its_inverse_variance():
    """A trunk seen from 2 m (1 cm of depth noise) and, with 3x the points, from 10 m (25 cm of noise, and off as a
    whole by 20 cm along its rays: a far frame's error on a thin trunk is mostly one offset, docs/map.md). Weighed
    by each point's inverse variance (`MapResult.weight`) the fit stays on the near view's trunk; weighed alike,
    the far view pulls it off. `detect_trunks` takes ``weights`` over ``frames``."""
    from hawkstereo.mapping.trunks import _ray_fit

    rng = np.random.default_rng(5)
    centre, radius = np.array([6.0, 0.0]), 0.10
    views = np.array([[4.0, 0.0], [-4.0, 0.0]])  # 2 m and 10 m away, on one line

    def seen_from(view, sigma, offset, n):
        phi = np.pi + np.arcsin(rng.uniform(-1, 1, n))  # the half facing the views, uniform across the image
        surface = centre + radius * np.c_[np.cos(phi), np.sin(phi)]
        ray = (surface - view) / np.linalg.norm(surface - view, axis=1, keepdims=True)
        return surface + ray * (offset + rng.normal(0, sigma, (n, 1)))

    xy = np.vstack([seen_from(views[0], 0.01, 0.0, 1000), seen_from(views[1], 0.25, 0.2, 3000)])
    inverse_variance = np.r_[np.full(1000, 1 / 0.01**2), np.full(3000, 1 / 0.25**2)]
    error = lambda fit: np.hypot(fit[0] - centre[0], fit[1] - centre[1])  # noqa: E731
    assert error(_ray_fit(xy, views, 0.35, inverse_variance)) < 0.015
    assert error(_ray_fit(xy, views, 0.35)) > 0.05
    points, _ = orchard(0.02)
    frames = np.random.default_rng(0).integers(2, 9, len(points))
    assert detect_trunks(points, frames=frames, weights=frames.astype(float)) == detect_trunks(points, frames=frames)
