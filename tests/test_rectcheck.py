"""The rectification check: no false alarms on rectified pairs (lighting changes, cast shadows), and it
still catches a 2 px vertical shift and a 1 degree roll."""

import cv2
import numpy as np
import pytest

from conftest import shared
from hawkstereo.errors import HawkStereoError
from hawkstereo.pipeline import check_rectified, vertical_offset_px
from hawkstereo.rectcheck import MAX_ROTATION_DEG, default_tolerance, refuses, row_check


def shifted(view, dy=2):
    return np.roll(view, dy, axis=0)


def rolled(view, degrees=1.0):
    h, w = view.shape
    m = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), degrees, 1.0)
    return cv2.warpAffine(view, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def test_bundled_pair_both_ways(motorcycle):
    left, right = motorcycle.left, motorcycle.right
    check_rectified(left, right)
    offset, n = vertical_offset_px(left, right)
    assert n >= 100 and offset < 0.3
    for bad in (shifted(right, 2), shifted(right, -2), rolled(right, 1.0), rolled(right, -1.0)):
        with pytest.raises(HawkStereoError, match="not look rectified"):
            check_rectified(left, bad)


def test_cast_shadows_and_exposure_are_no_false_alarm(motorcycle):
    from hawkstereo.bench.relight import apply_change

    for change in ("shadows", "exposure0.4", "exposure2.5", "gamma2.0", "gradient"):
        right = apply_change(motorcycle.right, change, pair=motorcycle.name)
        check_rectified(motorcycle.left, right)
        with pytest.raises(HawkStereoError, match="not look rectified"):
            check_rectified(motorcycle.left, shifted(right, 2))


def test_too_few_matches_gives_no_verdict():
    flat = np.full((200, 300), 128, np.uint8)
    check = row_check(flat, flat)
    assert not check.judged and not refuses(check, 1.0)
    check_rectified(flat, shifted(flat, 5))  # nothing to judge by: not refused


@pytest.mark.parametrize("change", ["none", "exposure0.4", "exposure2.5", "shadows"])
def test_gt_pairs_and_lighting_changes(change):
    from hawkstereo.bench.relight import apply_change
    from hawkstereo.datasets import gt_pairs

    for pair in gt_pairs(shared()):
        right = apply_change(pair.right, change, pair=pair.name)
        tol = default_tolerance(pair.left.shape[0])
        good = row_check(pair.left, right)
        assert not refuses(good, tol), (pair.name, change, good)
        if change == "shadows":  # both directions on the hardest view
            assert refuses(row_check(pair.left, shifted(right, 2)), tol), pair.name
            assert refuses(row_check(pair.left, rolled(right, 1.0)), tol), pair.name


def test_oakd_pairs_are_rectified():
    from hawkstereo.imageio import read_grey

    folder = shared("oakd_stereodemo")
    for f in sorted(folder.glob("*_left.png"))[:6]:
        left, right = read_grey(f), read_grey(f.with_name(f.name.replace("_left", "_right")))
        check = row_check(left, right)
        assert check.judged and not refuses(check, default_tolerance(left.shape[0])), (f.name, check)
        assert abs(check.rotation_deg) < MAX_ROTATION_DEG
        assert refuses(row_check(left, rolled(right, 1.0)), default_tolerance(left.shape[0])), f.name


def test_mutual_ratio_matches_are_those_of_the_plain_distance_matrix():
    """SIFT descriptors are whole numbers <= 255: OpenCV's gemm gives the exact dot products, so the matches are
    the ones a plain numpy distance matrix gives (ratio test and mutual nearest neighbour, worked out here)."""
    from hawkstereo.rectcheck import RATIO, _mutual_ratio_matches

    rng = np.random.default_rng(5)
    des1 = rng.integers(0, 256, (120, 128)).astype(np.float32)
    des2 = np.vstack([des1[::2] + rng.integers(-3, 4, (60, 128)), rng.integers(0, 256, (50, 128))])
    des2 = np.clip(des2, 0, 255).astype(np.float32)
    a, b = des1.astype(np.float64), des2.astype(np.float64)
    dist = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1))
    order = np.argsort(dist, axis=1)
    want = [
        (i, order[i, 0])
        for i in range(len(a))
        if dist[i, order[i, 0]] < RATIO * dist[i, order[i, 1]] and np.argmin(dist[:, order[i, 0]]) == i
    ]
    i, j = _mutual_ratio_matches(des1, des2)
    assert list(zip(i.tolist(), j.tolist())) == want
    assert len(want) == 60  # every perturbed copy finds its original


def test_the_tracked_quick_look_measures_shifts_and_rolls(motorcycle):
    """The first quick look (KLT tracks, `tracked_matches`) is a clear pass on the bundled pair and measures a
    2 px shift and a 1 degree roll of its right view (never a clear pass there), so only rectified pairs stop
    at it; where the tracks fall short (a clipped exposure) the SIFT look behind it still passes the pair."""
    from hawkstereo.bench.relight import exposure
    from hawkstereo.rectcheck import TRACK_FEATURES, TRACK_WIDTH, clear_pass, quick_look, row_check_at, tracked_matches

    left, right = motorcycle.left, motorcycle.right

    def tracked(r):
        return row_check_at(left, r, TRACK_WIDTH, TRACK_FEATURES, tracked_matches)

    good = tracked(right)
    assert clear_pass(good) and good.inliers >= 50 and good.offset_px < 0.3
    assert quick_look(left, right) == (good, True)
    for dy in (2, -2):
        check = tracked(shifted(right, dy))
        assert check.judged and not clear_pass(check) and abs(abs(check.shift_px) - 2) < 0.3, (dy, check)
    for deg in (1.0, -1.0):
        check = tracked(rolled(right, deg))
        assert check.judged and not clear_pass(check) and abs(abs(check.rotation_deg) - 1) < 0.15, (deg, check)
    bright = exposure(right, 3.0)  # clips most of the view: 11 tracks (x2.5 keeps 42, and passes on them)
    check, stands = quick_look(left, bright)
    assert stands and not clear_pass(tracked(bright))  # the SIFT look stood where the tracks fell short
