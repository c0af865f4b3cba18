"""Is a pair rectified? A row-consistency test that lighting cannot fool.

A rectified pair puts corresponding points on the same row. The test:

1. SIFT features on CLAHE-equalised views (an exposure change, a shadow or dusk changes the grey
   levels, not where corners are), Lowe's ratio test (0.75) and a mutual best match; or, for the first
   quick look (`quick_look`), corners tracked by KLT on the same equalised views;
2. RANSAC (deterministic seed) of the row offset model ``dy = y_left - y_right = a + b x_r + c y_r``
   (a vertical shift is ``a``, a roll of the right view by theta gives ``b = -theta``, a vertical scale
   ``c``) with a 1 px inlier threshold, so the wrong matches of repeated texture or of a shadow edge
   are outvoted instead of averaged;
3. no verdict unless at least `MIN_INLIERS` matches and `MIN_INLIER_FRACTION` of them agree, spread over
   at least `MIN_SPREAD` of the width and of the height (10th-90th percentile): matches on one strip
   cannot show a roll or a vertical scale. No verdict is "cannot verify", never a pass (issue 20);
4. the offset is the median of the model's |dy| at the agreeing matches: refuse when it is above
   the tolerance (default 1 px, or 0.1 % of the height on images over 1000 rows), or when the
   model's roll is above `MAX_ROTATION_DEG` (features near the centre column hide a roll from the median).

Measured on every rectified pair of ../shared/data and the lighting benchmark's changed views
(tests/test_rectcheck.py, docs/reliability.md): largest fitted offset well under the tolerance; a 2 px
vertical shift and a 1 degree rotation are refused.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

RATIO = 0.75
INLIER_PX = 1.0
MIN_INLIERS = 20
MAX_ROTATION_DEG = 0.5  # a roll this large puts the image edges ~3 px off at 640 px wide
MIN_INLIER_FRACTION = 0.25
# Agreeing matches must span this share of the width and of the height (10th-90th percentile); the
# 71 rectified views of docs/reliability.md span at least 0.20 of the width and 0.43 of the height.
MIN_SPREAD = 0.15
RANSAC_ITERATIONS = 400
MAX_FEATURES = 1000
MAX_WIDTH = 640  # px: wider views are checked at this width (offsets scaled back to full resolution)
# The quick looks (`row_check`), cheapest first; a clear pass at either stands, else the full check runs.
# `hawkstereo bench cost` (docs/cost.md) measures how many views each settles and that no verdict changes.
# First corners tracked by KLT on views `TRACK_WIDTH` wide: sub-pixel in both axes and a third to a half of the SIFT
# look's time (two scratch runs), but KLT loses its tracks where an exposure change clips or crushes one view.
TRACK_WIDTH = 320
# 200 corners, not 300: the same verdicts on bench cost's 242 views; 4.9 against 5.9 ms a check over the 12 OAK-D
# pairs (interleaved, scratch), 3.5 against 4.7 ms on `desk` (150: no quicker)
TRACK_FEATURES = 200
TRACK_WINDOW = 11  # px at the quick look's scale; 3 pyramid levels reach disparities of about 80 px there
TRACK_LEVELS = 3
TRACK_FB_PX = 0.25  # forward-backward agreement, px at the quick look's scale
# Then SIFT on CLAHE-equalised views `QUICK_WIDTH` wide, which lighting does not fool (its cost grows with the pixels).
QUICK_WIDTH = 200
QUICK_FEATURES = 500
QUICK_PASS_PX = 0.5  # half the smallest tolerance (`default_tolerance`: at least 1 px)


@dataclass(frozen=True)
class RowCheck:
    offset_px: float  # median |dy| of the fitted model at the agreeing matches; nan when no verdict
    shift_px: float  # the model at the image centre
    rotation_deg: float  # roll of the right view implied by the model's x slope
    inliers: int
    matches: int
    judged: bool  # enough agreeing, well spread matches to judge
    spread: tuple[float, float] = (float("nan"), float("nan"))  # 10-90 % span of the agreeing matches / (w, h)

    @property
    def why_not_judged(self) -> str:
        """Why there is no verdict, in words (empty when judged)."""
        if self.judged:
            return ""
        if self.inliers < MIN_INLIERS or self.inliers < MIN_INLIER_FRACTION * self.matches:
            return (
                f"only {self.inliers} of {self.matches} feature matches agree on one row model "
                f"(at least {MIN_INLIERS} and {100 * MIN_INLIER_FRACTION:.0f} % are needed)"
            )
        return (
            f"the {self.inliers} agreeing matches span only {100 * self.spread[0]:.0f} % of the width and "
            f"{100 * self.spread[1]:.0f} % of the height (at least {100 * MIN_SPREAD:.0f} % of each is needed)"
        )


def _equalised(view: np.ndarray) -> np.ndarray:
    return cv2.createCLAHE(clipLimit=3.0, tileGridSize=(8, 8)).apply(view)


def _features(view: np.ndarray, sift):
    return sift.detectAndCompute(_equalised(view), None)


def tracked_matches(left: np.ndarray, right: np.ndarray, max_features: int = TRACK_FEATURES):
    """Corners of the left view (GFTT) tracked into the right one by pyramidal KLT, both views CLAHE-equalised,
    kept where tracking back lands within `TRACK_FB_PX`: (left points Nx2, right points Nx2)."""
    a, b = _equalised(left), _equalised(right)
    h, w = a.shape
    empty = np.zeros((0, 2), np.float32)
    corners = cv2.goodFeaturesToTrack(a, max_features, 0.01, max(3, w // 64), blockSize=7)
    if corners is None:
        return empty, empty
    klt = {
        "winSize": (TRACK_WINDOW, TRACK_WINDOW),
        "maxLevel": TRACK_LEVELS,
        "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.01),
    }
    ahead, st, _ = cv2.calcOpticalFlowPyrLK(a, b, corners, None, **klt)
    back, st_back, _ = cv2.calcOpticalFlowPyrLK(b, a, ahead, corners.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **klt)
    p1, p2, back = corners.reshape(-1, 2), ahead.reshape(-1, 2), back.reshape(-1, 2)
    ok = (st.ravel() == 1) & (st_back.ravel() == 1) & (np.linalg.norm(back - p1, axis=1) < TRACK_FB_PX)
    ok &= (p2[:, 0] >= 0) & (p2[:, 0] <= w - 1) & (p2[:, 1] >= 0) & (p2[:, 1] <= h - 1)
    return p1[ok], p2[ok]


def matches(left: np.ndarray, right: np.ndarray, max_features: int = MAX_FEATURES):
    """Ratio-tested mutual SIFT matches: (left points Nx2, right points Nx2)."""
    sift = cv2.SIFT_create(nfeatures=max_features)
    kp1, des1 = _features(left, sift)
    kp2, des2 = _features(right, sift)
    empty = np.zeros((0, 2), np.float32)
    if des1 is None or des2 is None or len(kp1) < 2 or len(kp2) < 2:
        return empty, empty
    i, j = _mutual_ratio_matches(des1, des2)
    if not len(i):
        return empty, empty
    p1 = np.array([kp1[k].pt for k in i], np.float32)
    p2 = np.array([kp2[k].pt for k in j], np.float32)
    return p1, p2


def _mutual_ratio_matches(des1: np.ndarray, des2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices (i, j) of the matches whose nearest neighbour beats the second by `RATIO` and that are each
    other's nearest neighbour: what BFMatcher's knnMatch(k=2) + a backward match give, in one distance matrix
    (tens of ms less than OpenCV's matcher objects and a Python loop over them)."""
    a, b = des1.astype(np.float32), des2.astype(np.float32)
    # SIFT's descriptors are whole numbers <= 255, so every dot product is exact in float32 whatever the order
    # of the sum: OpenCV's gemm gives numpy's answer without the BLAS threads that stall on busy cores
    dot = cv2.gemm(a, b, 1.0, None, 0.0, flags=cv2.GEMM_2_T)
    dist = np.sqrt(np.maximum((a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * dot, 0.0))
    if dist.shape[1] < 2:
        return np.zeros(0, int), np.zeros(0, int)
    two = np.argpartition(dist, 1, axis=1)[:, :2]
    rows = np.arange(len(dist))
    d2 = dist[rows[:, None], two]
    order = np.argsort(d2, axis=1, kind="stable")
    nearest, best, second = two[rows, order[:, 0]], d2[rows, order[:, 0]], d2[rows, order[:, 1]]
    back = np.argmin(dist, axis=0)
    keep = (best < RATIO * second) & (back[nearest] == rows)
    return rows[keep], nearest[keep]


def fit_rows(p1: np.ndarray, p2: np.ndarray, seed: int = 0):
    """RANSAC fit of dy = a + b x_r + c y_r; (coefficients, inlier mask). The `RANSAC_ITERATIONS`
    hypotheses (3 distinct matches each, seeded) are solved and scored in one array operation."""
    n = len(p1)
    dy = (p1[:, 1] - p2[:, 1]).astype(np.float64)
    A = np.column_stack([np.ones(n), p2[:, 0], p2[:, 1]]).astype(np.float64)
    if n < 3:
        return np.zeros(3), np.zeros(n, bool)
    rng = np.random.default_rng(seed)
    # 3 matches per hypothesis; one drawn twice makes M singular, and the determinant test drops it (drawing
    # 3 distinct by an argpartition of n random keys per hypothesis cost 2-3 ms of a 13 ms check)
    idx = rng.integers(0, n, (RANSAC_ITERATIONS, 3))
    M, y = A[idx], dy[idx]
    solvable = np.abs(np.linalg.det(M)) > 1e-9
    if not solvable.any():
        return np.zeros(3), np.zeros(n, bool)
    coefs = np.linalg.solve(M[solvable], y[solvable][..., None])[..., 0]
    counts = (np.abs(coefs @ A.T - dy) <= INLIER_PX).sum(axis=1)
    best = np.abs(A @ coefs[int(np.argmax(counts))] - dy) <= INLIER_PX
    if best.sum() < 3:
        return np.zeros(3), np.zeros(n, bool)
    coef, *_ = np.linalg.lstsq(A[best], dy[best], rcond=None)  # refit on the consensus
    inl = np.abs(A @ coef - dy) <= INLIER_PX
    coef, *_ = np.linalg.lstsq(A[inl], dy[inl], rcond=None)
    return coef, inl


def row_check(left: np.ndarray, right: np.ndarray, quick: bool = True) -> RowCheck:
    """The check: first the quick looks (`quick_look`), whose verdict stands only when it is a clear pass
    (judged, offset and roll at most half of the smallest limits); otherwise (a close or unjudged pass, any
    refusal) again at `MAX_WIDTH` with `MAX_FEATURES` SIFT features, the check of before.
    `hawkstereo bench cost` (docs/cost.md) counts the views of the shared data the quick looks settle and
    checks the full check says the same on each of them."""
    if quick:
        first, stands = quick_look(left, right)
        if stands:
            return first
    return row_check_at(left, right, MAX_WIDTH, MAX_FEATURES)


def quick_look(left: np.ndarray, right: np.ndarray) -> tuple[RowCheck, bool]:
    """(the first clear pass of the quick looks, True), or (the last quick look's check, False): KLT tracks on
    views `TRACK_WIDTH` wide, then SIFT on views `QUICK_WIDTH` wide."""
    for width, features, find in (
        (TRACK_WIDTH, TRACK_FEATURES, tracked_matches),
        (QUICK_WIDTH, QUICK_FEATURES, matches),
    ):
        check = row_check_at(left, right, width, features, find)
        if clear_pass(check):
            return check, True
    return check, False


def clear_pass(check: RowCheck) -> bool:
    """A verdict no finer look would change: judged, offset and roll at most half the smallest limits."""
    return check.judged and check.offset_px <= QUICK_PASS_PX and abs(check.rotation_deg) <= MAX_ROTATION_DEG / 2


def row_check_at(left: np.ndarray, right: np.ndarray, max_width: int, max_features: int, find=None) -> RowCheck:
    """The check on views at most ``max_width`` px wide (offsets scaled back to full resolution), with the
    matches of ``find`` (`matches`, SIFT, by default; `tracked_matches`)."""
    find = find or matches
    h, w = left.shape[:2]
    scale = min(1.0, max_width / w)
    if scale < 1.0:
        size = (int(round(w * scale)), int(round(h * scale)))
        q1, q2 = find(
            cv2.resize(left, size, interpolation=cv2.INTER_AREA),
            cv2.resize(right, size, interpolation=cv2.INTER_AREA),
            max_features,
        )
        p1, p2 = (q1 + 0.5) / scale - 0.5, (q2 + 0.5) / scale - 0.5  # pixel-centre convention
    else:
        p1, p2 = find(left, right, max_features)
    if len(p1) < MIN_INLIERS:
        return RowCheck(float("nan"), float("nan"), float("nan"), 0, len(p1), False)
    coef, inl = fit_rows(p1, p2)
    k = int(inl.sum())
    spread = _spread(p2[inl], w, h)
    judged = k >= MIN_INLIERS and k >= MIN_INLIER_FRACTION * len(p1) and min(spread) >= MIN_SPREAD
    # the model's |dy| where the scene has features (median): a shift gives |a|, a roll about
    # |theta| x the mean distance of the features from the centre column
    A = np.column_stack([np.ones(len(p2)), p2[:, 0], p2[:, 1]])
    offset = float(np.median(np.abs(A[inl] @ coef)))
    centre = float(coef[0] + coef[1] * (w - 1) / 2 + coef[2] * (h - 1) / 2)
    rotation = float(np.degrees(np.arctan(-coef[1])))
    return RowCheck(offset if judged else float("nan"), centre, rotation, k, len(p1), judged, spread)


def _spread(points: np.ndarray, width: int, height: int) -> tuple[float, float]:
    if len(points) < 2:
        return (0.0, 0.0)
    lo, hi = np.percentile(points, [10, 90], axis=0)
    return (float((hi[0] - lo[0]) / width), float((hi[1] - lo[1]) / height))


def refuses(check: RowCheck, tolerance_px: float) -> bool:
    return check.judged and (check.offset_px > tolerance_px or abs(check.rotation_deg) > MAX_ROTATION_DEG)


def default_tolerance(height: int) -> float:
    return max(1.0, 0.001 * height)
