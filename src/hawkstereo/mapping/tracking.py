"""The odometry's front end and its window: what `odometry.py` (frame to frame) and `loops.py` (keyframe to
keyframe) both use. Corners spread by a grid, KLT tracks with a forward-backward check, stereo depth by a
KLT search along the rectified row, PnP-RANSAC, and the windowed stereo bundle adjustment in GTSAM
(``GenericStereoFactor3D``, Huber, Levenberg-Marquardt). Below both modules, so neither imports the other
for it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hawkstereo.calib import StereoCalibration
from hawkstereo.transforms import invert, make_pose


@dataclass(frozen=True)
class OdometryConfig:
    max_features: int = 500  # corners kept per keyframe, over the whole image
    grid: tuple[int, int] = (8, 5)  # columns x rows of cells the corners are spread over
    quality: float = 0.005  # GFTT quality level (share of the strongest corner's response)
    min_distance_px: int = 8
    klt_window: int = 15
    klt_levels: int = 3  # pyramid levels of a KLT search that a prediction did not settle
    klt_levels_predicted: int = 1  # levels of the first search, from a predicted pose (odometry._Run._attempts)
    stereo_levels: int = 4  # the right-image search reaches about 2^levels x window/2 px of disparity
    fb_max_px: float = 1.0  # forward-backward KLT disagreement allowed
    max_row_error_px: float = 1.0  # a stereo match must lie on the same rectified row
    min_disparity_px: float = 0.5
    ransac_px: float = 2.0
    min_inliers: int = 15  # fewer PnP inliers than this: tracking is lost
    min_stereo_features: int = 20  # a keyframe needs this many landmarks with depth
    keyframe_parallax_px: float = 25.0  # median image motion since the keyframe that makes a new one
    keyframe_track_ratio: float = 0.6  # or: fewer than this share of its landmarks still tracked
    window: int = 6  # keyframes in the bundle adjustment
    ba_iterations: int = 5
    ba_every: int = 1  # keyframes per windowed bundle adjustment (the keyframes between keep their PnP pose until it)
    pixel_sigma: float = 1.0
    still_px: float = 0.2  # median image motion below this: the camera is at rest


DEFAULT_CONFIG = OdometryConfig()


# ---------------------------------------------------------------- features and stereo depth


def detect_corners(image: np.ndarray, config: OdometryConfig, existing: np.ndarray | None = None) -> np.ndarray:
    """GFTT corners spread over a grid (each cell gets its share), away from ``existing`` points. Nx2 float32."""
    import cv2

    h, w = image.shape
    cols, rows = config.grid
    per_cell = max(1, config.max_features // (cols * rows))
    mask = np.full((h, w), 255, np.uint8)
    if existing is not None and len(existing):
        for x, y in np.round(existing).astype(int):
            cv2.circle(mask, (int(x), int(y)), config.min_distance_px, 0, -1)
    found = []
    for r in range(rows):
        for c in range(cols):
            y0, y1, x0, x1 = r * h // rows, (r + 1) * h // rows, c * w // cols, (c + 1) * w // cols
            have = 0 if existing is None else int(np.sum(_inside(existing, x0, y0, x1, y1)))
            want = per_cell - have
            if want <= 0:
                continue
            pts = cv2.goodFeaturesToTrack(
                image[y0:y1, x0:x1],
                want,
                config.quality,
                config.min_distance_px,
                mask=mask[y0:y1, x0:x1],
                blockSize=7,
            )
            if pts is not None:
                found.append(pts.reshape(-1, 2) + [x0, y0])
    if not found:
        return np.zeros((0, 2), np.float32)
    corners = np.concatenate(found).astype(np.float32).reshape(-1, 1, 2)
    # GFTT gives whole pixels; the same corner seen from two keyframes (a loop, a relocalisation) must agree
    # to a fraction of one, or the two-view pose takes the quantisation as motion
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03)
    return cv2.cornerSubPix(image, corners, (3, 3), (-1, -1), crit).reshape(-1, 2)


def _inside(pts: np.ndarray, x0, y0, x1, y1) -> np.ndarray:
    return (pts[:, 0] >= x0) & (pts[:, 0] < x1) & (pts[:, 1] >= y0) & (pts[:, 1] < y1)


def track(prev, cur, pts: np.ndarray, config: OdometryConfig, guess=None, levels=None):
    """KLT from ``prev`` to ``cur`` with a forward-backward check: (points Nx2, ok N)."""
    import cv2

    if len(pts) == 0:
        return pts.copy(), np.zeros(0, bool)
    win = (config.klt_window, config.klt_window)
    lv = config.klt_levels if levels is None else levels
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03)
    p0 = pts.reshape(-1, 1, 2).astype(np.float32)
    flags = 0
    p1 = None
    if guess is not None:
        p1 = guess.reshape(-1, 1, 2).astype(np.float32).copy()
        flags = cv2.OPTFLOW_USE_INITIAL_FLOW
    p1, st, _ = cv2.calcOpticalFlowPyrLK(prev, cur, p0, p1, winSize=win, maxLevel=lv, criteria=crit, flags=flags)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(
        cur,
        prev,
        p1,
        p0.copy(),
        winSize=win,
        maxLevel=lv,
        criteria=crit,
        flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
    )
    p1, back = p1.reshape(-1, 2), back.reshape(-1, 2)
    h, w = cur.shape
    ok = (st.ravel() == 1) & (st2.ravel() == 1) & (np.linalg.norm(back - pts, axis=1) < config.fb_max_px)
    ok &= (p1[:, 0] >= 0) & (p1[:, 0] <= w - 1) & (p1[:, 1] >= 0) & (p1[:, 1] <= h - 1)
    return p1, ok


def stereo_match(
    left, right, pts: np.ndarray, calib: StereoCalibration, config: OdometryConfig, guess_d=None, levels=None
):
    """Right-image x of each left point by KLT along the rectified row: (u_right N, ok N).

    Kept: forward-backward agreement, the match on the same row (within ``max_row_error_px``) and a
    positive disparity of at least ``min_disparity_px`` (after ``doffs``)."""
    if len(pts) == 0:
        return np.zeros(0), np.zeros(0, bool)
    guess = None
    if guess_d is not None:  # a predicted disparity (NaN: none) starts the search there
        shift = np.nan_to_num(np.asarray(guess_d, float) - calib.doffs, nan=0.0)
        guess = pts - np.stack([shift, np.zeros_like(shift)], axis=1)
    p_r, ok = track(left, right, pts, config, guess=guess, levels=config.stereo_levels if levels is None else levels)
    ok &= np.abs(p_r[:, 1] - pts[:, 1]) <= config.max_row_error_px
    disparity = pts[:, 0] - p_r[:, 0] + calib.doffs
    ok &= disparity >= config.min_disparity_px
    return p_r[:, 0], ok


def stereo_points(pts: np.ndarray, u_right: np.ndarray, calib: StereoCalibration) -> np.ndarray:
    """Camera-frame 3D points of left pixels and their right-image x (OpenCV axes)."""
    d = pts[:, 0] - u_right + calib.doffs
    z = calib.fx * calib.baseline_m / d
    x = (pts[:, 0] - calib.cx) * z / calib.fx
    y = (pts[:, 1] - calib.cy) * z / calib.fy
    return np.stack([x, y, z], axis=1)


def camera_matrix(calib: StereoCalibration) -> np.ndarray:
    return np.array([[calib.fx, 0, calib.cx], [0, calib.fy, calib.cy], [0, 0, 1.0]])


def solve_pnp(world: np.ndarray, pixels: np.ndarray, K: np.ndarray, guess: np.ndarray | None, ransac_px: float):
    """World-from-camera pose of the view that sees ``world`` points at ``pixels``: (pose | None, inlier mask)."""
    import cv2

    n = len(world)
    if n < 6:
        return None, np.zeros(n, bool)
    kwargs = {}
    if guess is not None and np.isfinite(guess).all():
        T_cw = invert(guess)
        kwargs = {
            "rvec": cv2.Rodrigues(T_cw[:3, :3])[0],
            "tvec": T_cw[:3, 3].reshape(3, 1).copy(),
            "useExtrinsicGuess": True,
        }
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        world.astype(np.float64),
        pixels.astype(np.float64),
        K,
        None,
        iterationsCount=200,
        reprojectionError=ransac_px,
        confidence=0.999,
        flags=cv2.SOLVEPNP_ITERATIVE,
        **kwargs,
    )
    mask = np.zeros(n, bool)
    if not ok or inl is None or len(inl) < 6:
        return None, mask
    mask[inl.ravel()] = True
    rvec, tvec = cv2.solvePnPRefineLM(
        world[mask].astype(np.float64), pixels[mask].astype(np.float64), K, None, rvec, tvec
    )
    R = cv2.Rodrigues(rvec)[0]
    # inliers again under the refined pose
    proj = (world @ R.T + tvec.ravel()).astype(np.float64)
    front = proj[:, 2] > 1e-6
    uv = (proj[:, :2] / np.where(front, proj[:, 2], 1.0)[:, None]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    mask = front & (np.linalg.norm(uv - pixels, axis=1) <= ransac_px)
    return invert(make_pose(R, tvec.ravel())), mask


# ---------------------------------------------------------------- the windowed bundle adjustment


def bundle_adjust(
    kf_poses: dict[int, np.ndarray],
    landmarks: dict[int, np.ndarray],
    observations: list[tuple[int, int, float, float, float]],
    calib: StereoCalibration,
    fixed: int,
    config: OdometryConfig,
    covariance_of: int | None = None,
    inertial: dict | None = None,
    factors: dict | None = None,
) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray], dict]:
    """GTSAM Levenberg-Marquardt over keyframe poses and landmarks, stereo factors with a Huber loss.

    ``observations``: (keyframe, landmark, u_left, u_right, v); keyframe ``fixed`` is held (the gauge).
    Returns the refined poses, landmarks and {initial_error, final_error, factors}, with ``covariance``
    (6x6, the marginal of keyframe ``covariance_of``) when asked. ``inertial`` (visual-inertial):
    {"factors": [(kf_a, kf_b, PreintegratedCombinedMeasurements)], "velocity": {kf: 3}, "bias": {kf: ConstantBias},
    "T_body_camera": 4x4} adds GTSAM CombinedImuFactors between those keyframes (velocities the body's, the pose
    variables the body's through ``T_body_camera``), priors on the held keyframe's velocity and bias,
    and returns the refined velocities and biases in info["velocity"], info["bias"]. ``factors``: a dict kept
    by the caller over the windows of one run (one calibration and config), (keyframe, landmark) -> its stereo
    factor: an observation's factor is made once, not again in every window that holds it (building a factor
    costs ten times adding a made one, and in a window of six keyframes the building outweighed the solve)."""
    import gtsam
    from gtsam.symbol_shorthand import L, X

    K = gtsam.Cal3_S2Stereo(calib.fx, calib.fy, 0.0, calib.cx, calib.cy, calib.baseline_m)
    huber = gtsam.noiseModel.mEstimator.Huber.Create(1.345)
    noise = gtsam.noiseModel.Robust.Create(huber, gtsam.noiseModel.Isotropic.Sigma(3, config.pixel_sigma))
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    # with the IMU the pose variables are the body's (the IMU factors' navigation frame, `inertial.imu_params`)
    # and the stereo factors see the camera through body_P_sensor; the poses in and out stay the camera's
    T_bc = None if inertial is None else inertial["T_body_camera"]
    body = (lambda T: T) if T_bc is None else (lambda T: T @ invert(T_bc))  # noqa: E731 - a camera pose's body
    camera = (lambda T: T) if T_bc is None else (lambda T: T @ T_bc)  # noqa: E731
    sensor = () if T_bc is None else (gtsam.Pose3(T_bc),)
    for kf, T in kf_poses.items():
        values.insert(X(kf), gtsam.Pose3(body(T)))
    prior = gtsam.Pose3(body(kf_poses[fixed]))
    graph.add(gtsam.PriorFactorPose3(X(fixed), prior, gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    # a symbol is its character in the top byte and its index below (gtsam.Symbol): the keys by arithmetic, as
    # the thousands of per-factor calls into GTSAM cost more than the optimisation of a small window
    xk, l0 = {kf: X(kf) for kf in kf_poses}, L(0)
    factor, point, doffs = gtsam.GenericStereoFactor3D, gtsam.StereoPoint2, calib.doffs
    add, made = graph.add, {} if factors is None else factors
    for kf, lid, ul, ur, v in observations:
        f = made.get((kf, lid))
        if f is None:  # GTSAM's stereo model shares cx between the views: the right x is taken back by doffs
            f = made[kf, lid] = factor(point(ul, ur - doffs, v), noise, xk[kf], l0 | lid, K, *sensor)
        add(f)
    used = {lid for _, lid, *_ in observations}
    for lid in used:
        values.insertPoint3(l0 | lid, landmarks[lid])
    if inertial is not None:
        _add_inertial(graph, values, inertial, fixed)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(config.ba_iterations)
    optimiser = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    initial = graph.error(values)
    result = optimiser.optimize()
    poses = {kf: camera(result.atPose3(X(kf)).matrix()) for kf in kf_poses}
    at = result.atPoint3
    points = {lid: np.asarray(at(l0 | lid)) for lid in used}
    info = {"initial_error": float(initial), "final_error": float(graph.error(result)), "factors": len(observations)}
    if inertial is not None:
        from gtsam.symbol_shorthand import B, V

        info["velocity"] = {kf: np.asarray(result.atVector(V(kf))) for kf in inertial["velocity"]}
        info["bias"] = {kf: result.atConstantBias(B(kf)) for kf in inertial["bias"]}
    if covariance_of is not None:  # the pose's marginal covariance (GTSAM Pose3 tangent: rotation, translation)
        info["covariance"] = gtsam.Marginals(graph, result).marginalCovariance(X(covariance_of))
    return poses, points, info


def _add_inertial(graph, values, inertial: dict, fixed: int) -> None:
    import gtsam
    from gtsam.symbol_shorthand import B, V, X

    for kf, v in inertial["velocity"].items():
        values.insert(V(kf), np.asarray(v, float))
        values.insert(B(kf), inertial["bias"][kf])
    # the held keyframe's velocity and bias: the last window's estimate, loosely (its own factors are gone)
    graph.add(
        gtsam.PriorFactorVector(
            V(fixed), np.asarray(inertial["velocity"][fixed], float), gtsam.noiseModel.Isotropic.Sigma(3, 0.2)
        )
    )
    bias_sigmas = np.array([0.1] * 3 + [0.01] * 3)  # accelerometer m/s^2, gyroscope rad/s
    graph.add(
        gtsam.PriorFactorConstantBias(B(fixed), inertial["bias"][fixed], gtsam.noiseModel.Diagonal.Sigmas(bias_sigmas))
    )
    for a, b, pim in inertial["factors"]:
        graph.add(gtsam.CombinedImuFactor(X(a), V(a), X(b), V(b), B(a), B(b), pim))


# ---------------------------------------------------------------- the world frame
