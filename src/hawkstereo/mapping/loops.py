"""Loop closure for the visual odometry: place recognition over keyframes, guided verification, a pose graph.

Each keyframe keeps its stereo corners (pixels and camera-frame points, the odometry's own), upright ORB
descriptors at them, its left image (PNG in memory) and a coarse global descriptor: the image shrunk to
40x24 (a "tiny image"); the best normalised correlation over horizontal shifts of up to a fifth of the view
ranks candidates, which suits a rig that revisits a place along the same path, turned a little.

Candidates are keyframes older than the last ``exclude_recent`` that the odometry says can be the same place:
their predicted distance, less three standard deviations of the odometry's uncertainty between the two
(propagated along the keyframe chain), within half the median depth of what the candidate sees (where views
still overlap). An orchard's rows repeat (measured on the rendered loop: keyframes 3.6-4 m apart along one
aisle re-find 40-160 of their corners at a consistent pose 4 m off), so appearance alone cannot tell a
revisit from the next tree along; the odometry can. The most similar are verified: a starting pose from ORB
matches (ratio test) and ``cv2.solvePnPRansac``, or the odometry's prediction; from each, the candidate's
landmarks projected into the current image and tracked there by KLT from the candidate's image
(forward-backward checked), then PnP-RANSAC; accepted when at least ``min_inlier_share`` of the candidate's
landmarks (and ``min_inliers``) are re-found, so the bar scales with the features the image size gives
(at 320x200 ORB alone re-found 14-54 of 220 on revisits 3 cm apart: the corners of two noisy renders are not
the same pixels, while KLT from the other keyframe's image re-finds 200). The pose is refined by a
two-keyframe stereo BA (the current view's depth by the odometry's row search at the tracked pixels). At the
end every loop is tested against the odometry: the loop's pose and the chain's prediction must agree within
their combined covariance (chi-square 99.9 %, 6 dof), then loops become relative-pose factors (GTSAM
``BetweenFactorPose3``) beside the keyframe-to-keyframe steps; Levenberg-Marquardt gives the corrected poses,
and a loop the solution cannot agree with (the same gate) is dropped. Every candidate checked is reported,
accepted or rejected with its reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hawkstereo.calib import StereoCalibration
from hawkstereo.transforms import invert


@dataclass(frozen=True)
class LoopConfig:
    exclude_recent: int = 8  # keyframes just before the current one are not loop candidates
    candidates: int = 3  # most similar keyframes verified per keyframe
    min_similarity: float = 0.5  # tiny-image cosine similarity a candidate needs
    ratio: float = 0.8  # Lowe's ratio test on ORB Hamming distances
    min_start_inliers: int = 8  # ORB PnP inliers that give guided matching a starting pose
    min_inlier_share: float = 0.2  # of the candidate's landmarks, re-found at one pose, to accept a loop
    min_inliers: int = 20  # ... and never fewer than this
    overlap_depth_share: float = 0.5  # candidates predicted within this share of their median depth (+3 sigma)
    min_relocalise_inliers: int = 25  # ORB PnP inliers of a relocalisation against a recent keyframe after a loss
    ransac_px: float = 2.0
    loop_sigma_m: float = 0.005  # floor of a loop's uncertainty, added to its two-view BA covariance
    loop_sigma_rad: float = 0.001
    loop_covariance_scale: float = 4.0  # the BA's marginal, inflated (2x in sigma)
    odometry_sigma_rad: float = 0.003  # per keyframe step, plus a share of the step's turn
    odometry_sigma_per_rad: float = 0.01
    odometry_sigma_rel: float = 0.02  # of the step's length, metres per metre
    odometry_sigma_min_m: float = 0.005


@dataclass
class _Keyframe:
    kf: int
    frame: int
    tiny: np.ndarray
    pixels: np.ndarray  # Nx2 corners with stereo depth
    points: np.ndarray  # Nx3 camera frame
    described: np.ndarray  # indices into pixels of the corners ORB could describe
    descriptors: np.ndarray  # len(described) x 32 uint8
    image: bytes = b""  # the left image, PNG (guided matching tracks from it)
    median_depth: float = float("nan")  # of ``points``, m: how far the odometry may reach to this place


TINY = (40, 24)  # tiny image width, height
MAX_SHIFT = 8  # tiny-image columns compared either way (a fifth of the view: a turned revisit still matches)
CHI2_6DOF_999 = 22.46  # chi-square bound of a 6-dof residual, 99.9 %


def tiny_image(left: np.ndarray, size=TINY) -> np.ndarray:
    """The image shrunk to ``size``, blurred a little, zero-mean and unit-norm per column window (2D array)."""
    import cv2

    small = cv2.resize(left, size, interpolation=cv2.INTER_AREA).astype(np.float32)
    return cv2.GaussianBlur(small, (0, 0), 0.7)


def similarity(a: np.ndarray, b: np.ndarray, max_shift: int = MAX_SHIFT) -> float:
    """Best normalised correlation of two tiny images over horizontal shifts up to ``max_shift`` columns."""
    best = -1.0
    w = a.shape[1]
    for s in range(-max_shift, max_shift + 1):
        x = a[:, max(0, s) : w + min(0, s)].ravel()
        y = b[:, max(0, -s) : w + min(0, -s)].ravel()
        x, y = x - x.mean(), y - y.mean()
        den = float(np.linalg.norm(x) * np.linalg.norm(y))
        if den > 0:
            best = max(best, float(x @ y) / den)
    return best


def step_sigmas(step: np.ndarray, config: LoopConfig) -> np.ndarray:
    """The odometry's standard deviations for one keyframe step (GTSAM Pose3 tangent: rotation, translation)."""
    return _step_sigmas(step[None], config)[0]


def _step_sigmas(steps: np.ndarray, config: LoopConfig) -> np.ndarray:
    turned = np.arccos(np.clip((np.trace(steps[:, :3, :3], axis1=1, axis2=2) - 1) / 2, -1.0, 1.0))
    moved = np.linalg.norm(steps[:, :3, 3], axis=1)
    sigma_r = config.odometry_sigma_rad + config.odometry_sigma_per_rad * turned
    sigma_t = config.odometry_sigma_min_m + config.odometry_sigma_rel * moved
    return np.concatenate([np.repeat(sigma_r[:, None], 3, 1), np.repeat(sigma_t[:, None], 3, 1)], 1)


def adjoint(T: np.ndarray) -> np.ndarray:
    """GTSAM's Pose3 adjoint (tangent: rotation, translation) of one pose or a stack of them."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    skew = np.zeros(t.shape[:-1] + (3, 3))
    skew[..., 0, 1], skew[..., 0, 2], skew[..., 1, 2] = -t[..., 2], t[..., 1], -t[..., 0]
    skew = skew - np.swapaxes(skew, -1, -2)
    out = np.zeros(T.shape[:-2] + (6, 6))
    out[..., :3, :3], out[..., 3:, 3:], out[..., 3:, :3] = R, R, skew @ R
    return out


def chain_covariances(kf_pose: dict[int, np.ndarray], last: int, config: LoopConfig) -> dict[int, np.ndarray]:
    """Covariance of the relative pose inv(T_j) T_last (GTSAM's right-perturbation tangent) for every keyframe j of
    the unbroken chain before ``last``, the odometry's steps taken as independent: each step's noise S_i moved to
    the world frame, C_i = Ad(T_i+1) S_i Ad(T_i+1)^T, summed over the steps between j and ``last`` (prefix
    sums, so all keyframes cost one pass) and moved to ``last``'s frame: Ad(inv(T_last)) sum Ad(.)^T (to first
    order the same as walking the chain back step by step)."""
    first = last
    while first - 1 in kf_pose:
        first -= 1
    if first == last:
        return {last: np.zeros((6, 6))}
    T = np.array([kf_pose[k] for k in range(first, last + 1)])
    steps = np.linalg.inv(T[:-1]) @ T[1:]
    sigmas = _step_sigmas(steps, config)
    ad = adjoint(T[1:])
    world = np.einsum("nij,nj,nkj->nik", ad, sigmas**2, ad)
    tail = np.cumsum(world[::-1], axis=0)[::-1]  # tail[m]: the steps from keyframe first+m to last
    back = adjoint(np.linalg.inv(T[-1]))
    covs = back @ tail @ back.T
    out = {first + m: covs[m] for m in range(len(covs))}
    out[last] = np.zeros((6, 6))
    return out


def pose_residual(predicted: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """Log(inv(predicted) measured) in GTSAM's Pose3 tangent (rotation, translation)."""
    import gtsam

    return np.asarray(gtsam.Pose3.Logmap(gtsam.Pose3(invert(predicted) @ measured)))


def loop_covariance(cov: np.ndarray | None, config: LoopConfig) -> np.ndarray:
    """A loop's covariance in the graph: the two-view BA's marginal, inflated (its model knows no mismatched
    corners or rendering), never tighter than the floor (a turned view is less certain than an exact revisit)."""
    floor = np.diag(np.array([config.loop_sigma_rad] * 3 + [config.loop_sigma_m] * 3) ** 2)
    return config.loop_covariance_scale * (cov if cov is not None else np.zeros((6, 6))) + floor


class LoopDetector:
    def __init__(self, calib: StereoCalibration, config: LoopConfig = LoopConfig(), search: bool = True, odometry=None):
        """``odometry``: the run's `OdometryConfig` (corners, KLT and stereo matching as the tracker does them)."""
        import cv2

        from hawkstereo.mapping.tracking import OdometryConfig, camera_matrix

        self.calib, self.config, self.search = calib, config, search  # search: look for loops (else describe only)
        self.odo = odometry or OdometryConfig()
        self.K = camera_matrix(calib)
        self.orb = cv2.ORB_create()
        self.matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        self.keyframes: list[_Keyframe] = []
        self.loops: list[dict] = []  # accepted: {"kf", "match_kf", "T" (match-from-current), "cov", ...}
        self.rejected: list[dict] = []
        self.unlike = 0  # keyframes whose best older keyframe was under min_similarity
        self.out_of_reach = 0  # older keyframes the odometry says cannot be the same place (perceptual aliasing)

    def describe(self, kf: int, frame: int, left: np.ndarray, right=None, pixels=None, points=None) -> _Keyframe:
        """A keyframe's place: its corners with depth (``pixels``, camera-frame ``points``, the odometry's stereo
        measurements; found here from ``right`` when not given), ORB descriptors at them, its tiny image and its
        image. Upright ORB (no orientation): the rig does not roll, and the odometry's corners are reused."""
        import cv2

        from hawkstereo.mapping.tracking import detect_corners, stereo_match, stereo_points

        if pixels is None:
            pixels = detect_corners(left, self.odo)
            u_r, ok = stereo_match(left, right, pixels, self.calib, self.odo)
            pixels, points = pixels[ok], stereo_points(pixels[ok], u_r[ok], self.calib)
        pixels, points = np.asarray(pixels, np.float32).reshape(-1, 2), np.asarray(points, float).reshape(-1, 3)
        keypoints = [cv2.KeyPoint(float(x), float(y), 31.0, -1, 0, 0, i) for i, (x, y) in enumerate(pixels)]
        keypoints, descriptors = self.orb.compute(left, keypoints)
        kept = np.array([kp.class_id for kp in keypoints], int)  # ORB drops corners near the border
        if descriptors is None or not len(kept):
            kept, descriptors = np.zeros(0, int), np.zeros((0, 32), np.uint8)
        # PNG: 9 ms a 640x400 keyframe and 4 to decode, for 0.44-0.57 of the raw bytes on real views (Karlsruhe,
        # EuRoC, OAK-D; 0.70 rendered): a long recording keeps every keyframe's image
        image = cv2.imencode(".png", left)[1].tobytes() if kf >= 0 else b""
        depth = float(np.median(points[:, 2])) if len(points) else float("nan")
        return _Keyframe(kf, frame, tiny_image(left), pixels, points, kept, descriptors, image, depth)

    def add(self, kf: int, frame: int, left: np.ndarray, right=None, pixels=None, points=None, poses=None) -> None:
        """Describe keyframe ``kf`` and look for a loop to an older keyframe. ``poses``: the odometry's keyframe
        poses so far (world-from-camera by keyframe number): with them candidates are gated by where the
        odometry puts them and guided matching may start from its prediction; ``right``: the current right
        image, for the two-view BA's depth at the re-found corners."""
        cur = self.describe(kf, frame, left, right, pixels, points)
        cfg = self.config
        older = [k for k in self.keyframes if k.kf < kf - cfg.exclude_recent]
        self.keyframes.append(cur)
        if not self.search or not older or len(cur.pixels) < 2:
            return
        predicted = self._reachable(older, kf, poses) if poses is not None and kf in poses else None
        if predicted is not None:
            self.out_of_reach += len(older) - len(predicted)
            older = [k for k in older if k.kf in predicted]
            if not older:
                return
        sims = np.array([similarity(k.tiny, cur.tiny) for k in older])
        for j in np.argsort(-sims)[: cfg.candidates]:
            cand = older[j]
            entry = {"frame": frame, "match_frame": cand.frame, "similarity": round(float(sims[j]), 3)}
            if sims[j] < cfg.min_similarity:  # the rest are less similar still: not candidates
                self.unlike += 1
                break
            guess = None if predicted is None else predicted[cand.kf]
            T, cov, inliers, reason = self.verify(cand, cur, left=left, right=right, guess=guess)
            entry["inliers"] = inliers
            if T is None:
                self.rejected.append({**entry, "reason": reason})
                continue
            self.loops.append({**entry, "kf": kf, "match_kf": cand.kf, "T": T, "cov": cov})
            break  # one verified loop per keyframe is enough for the graph

    def _reachable(self, older: list[_Keyframe], kf: int, poses: dict) -> dict[int, np.ndarray]:
        """The older keyframes that can be this place by the odometry: predicted distance less three standard
        deviations of the chain's uncertainty within ``overlap_depth_share`` of the candidate's median depth.
        Returns {keyframe: predicted candidate-from-current pose}."""
        covs = chain_covariances(poses, kf, self.config)
        older = [k for k in older if k.kf in covs and len(k.points)]
        if not older:
            return {}
        T = np.array([invert(poses[k.kf]) @ poses[kf] for k in older])
        sigma = np.sqrt(np.linalg.eigvalsh(np.array([covs[k.kf][3:, 3:] for k in older]))[:, -1])
        reach = self.config.overlap_depth_share * np.array([k.median_depth for k in older])
        near = np.linalg.norm(T[:, :3, 3], axis=1) - 3 * sigma <= reach
        return {k.kf: T[i] for i, k in enumerate(older) if near[i]}

    def relocalise(self, cur: _Keyframe, recent: int = 3):
        """After a tracking loss: the pose of ``cur`` against the last ``recent`` keyframes, newest first, by ORB
        matches and PnP: (keyframe, keyframe-from-current, inliers) or None."""
        for cand in reversed(self.keyframes[-recent:]):
            T, _, inliers, _ = self.verify(cand, cur, min_inliers=self.config.min_relocalise_inliers)
            if T is not None:
                return cand.kf, T, inliers
        return None

    def _orb_pose(self, cand: _Keyframe, cur: _Keyframe):
        """Candidate-from-current pose by ratio-tested ORB matches and PnP-RANSAC: (pose | None, matches
        (cand index, cur index) of the inliers, ORB matches)."""
        from hawkstereo.mapping.tracking import solve_pnp

        if len(cand.descriptors) < 2 or len(cur.descriptors) < 2:
            return None, [], 0
        pairs = self.matcher.knnMatch(cur.descriptors, cand.descriptors, k=2)
        good = [m[0] for m in pairs if len(m) == 2 and m[0].distance < self.config.ratio * m[1].distance]
        a = cand.described[[m.trainIdx for m in good]]
        b = cur.described[[m.queryIdx for m in good]]
        T, mask = solve_pnp(cand.points[a], cur.pixels[b], self.K, None, self.config.ransac_px)
        return T, list(zip(a[mask], b[mask])), len(good)

    def verify(self, cand: _Keyframe, cur: _Keyframe, min_inliers=None, left=None, right=None, guess=None):
        """Candidate-from-current pose of keyframe ``cur`` against ``cand``: (pose | None, its 6x6 covariance |
        None, inliers, reason when rejected).

        With ``min_inliers`` (a relocalisation): ORB matches and PnP only, accepted at that many inliers. Else
        (a loop): guided matching from the ORB pose and from ``guess`` (the odometry's prediction), accepted
        when ``min_inlier_share`` of the candidate's landmarks (at least ``min_inliers``) are re-found; the
        pose then refined by the two views' stereo (``right``: the current right image)."""
        cfg = self.config
        T0, orb_inliers, matches = self._orb_pose(cand, cur)
        if min_inliers is not None:
            if T0 is None or len(orb_inliers) < min_inliers:
                return None, None, len(orb_inliers), f"{len(orb_inliers)} ORB PnP inliers (need {min_inliers})"
            return (*self._two_view(cand, cur, orb_inliers, T0), len(orb_inliers), "")
        need = max(cfg.min_inliers, math.ceil(cfg.min_inlier_share * len(cand.points)))
        starts = [T for T in (T0 if len(orb_inliers) >= cfg.min_start_inliers else None, guess) if T is not None]
        if right is None:  # no depth in the current view at re-found pixels: ORB matches between the stereo corners
            if T0 is None or len(orb_inliers) < need:
                return None, None, len(orb_inliers), f"{len(orb_inliers)} ORB PnP inliers (need {need})"
            return (*self._two_view(cand, cur, orb_inliers, T0), len(orb_inliers), "")
        if not starts:
            why = f"{len(orb_inliers)} ORB PnP inliers of {matches} matches (need {cfg.min_start_inliers} to start)"
            return None, None, len(orb_inliers), why
        left = left if left is not None else _decode(cur.image)
        best = max((self._guided(cand, left, T) for T in starts), key=lambda g: len(g[1]))
        T, found = best
        if T is None or len(found) < need:
            return None, None, len(found), f"{len(found)} landmarks re-found at one pose (need {need})"
        return (*self._refine(cand, found, T, left, right), len(found), "")

    def _guided(self, cand: _Keyframe, left: np.ndarray, start: np.ndarray):
        """The candidate's landmarks projected into the current image at ``start`` (candidate-from-current),
        tracked there by KLT from the candidate's image (forward-backward checked), and PnP-RANSAC on them:
        (pose | None, [(candidate landmark, current pixel)] of the inliers)."""
        from hawkstereo.mapping.tracking import solve_pnp, track

        cam = (cand.points - start[:3, 3]) @ start[:3, :3]
        z = np.maximum(cam[:, 2], 1e-6)
        uv = np.stack([self.K[0, 0] * cam[:, 0] / z + self.K[0, 2], self.K[1, 1] * cam[:, 1] / z + self.K[1, 2]], 1)
        h, w = left.shape
        seen = (cam[:, 2] > 0.1) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        if seen.sum() < 6:
            return None, []
        idx = np.flatnonzero(seen)
        p1, ok = track(_decode(cand.image), left, cand.pixels[idx], self.odo, guess=uv[idx].astype(np.float32))
        idx, p1 = idx[ok], p1[ok]
        T, mask = solve_pnp(cand.points[idx], p1, self.K, start, self.config.ransac_px)
        if T is None:
            return None, []
        return T, list(zip(idx[mask], p1[mask]))

    def _refine(self, cand: _Keyframe, found, T: np.ndarray, left, right):
        """The guided loop's pose refined by the two views' stereo: the current view's depth at the re-found
        pixels by the odometry's row search (from the disparity the pose predicts)."""
        from hawkstereo.mapping.tracking import stereo_match

        idx = np.array([i for i, _ in found], int)
        pix = np.array([p for _, p in found], np.float32).reshape(-1, 2)
        cam = (cand.points[idx] - T[:3, 3]) @ T[:3, :3]
        c = self.calib
        u_r, ok = stereo_match(left, right, pix, c, self.odo, guess_d=c.fx * c.baseline_m / np.maximum(cam[:, 2], 1e-3))
        return self._two_view(cand.pixels[idx], cand.points[idx], pix, np.where(ok, u_r, np.nan), T)

    def _two_view(self, *args) -> tuple[np.ndarray, np.ndarray]:
        """The loop's pose refined by a two-keyframe stereo BA over its correspondences: PnP alone uses the
        candidate's depth only and can trade a vertical shift for a pitch (measured: 10 cm on a 10 deg turned
        revisit); both views' stereo measurements pin it. Either (cand, cur, [(cand i, cur j)], T): ORB matches
        between the two keyframes' own stereo corners; or (cand pixels, cand points, cur pixels, cur right x
        (NaN: no stereo there), T)."""
        from hawkstereo.mapping.tracking import OdometryConfig, bundle_adjust

        c = self.calib
        if isinstance(args[0], _Keyframe):
            cand, cur, pairs, T = args
            a, b = np.array([i for i, _ in pairs], int), np.array([j for _, j in pairs], int)
            cur_pix, cur_z = cur.pixels[b], cur.points[b][:, 2]
            cur_ur = cur_pix[:, 0] + c.doffs - c.fx * c.baseline_m / cur_z
            args = (cand.pixels[a], cand.points[a], cur_pix, cur_ur, T)
        cand_pix, cand_pts, cur_pix, cur_ur, T = args
        obs, points = [], {}
        for i in range(len(cand_pts)):
            ul, v = cand_pix[i]
            obs.append((0, i, float(ul), float(ul + c.doffs - c.fx * c.baseline_m / cand_pts[i][2]), float(v)))
            if np.isfinite(cur_ur[i]):
                obs.append((1, i, float(cur_pix[i][0]), float(cur_ur[i]), float(cur_pix[i][1])))
            points[i] = cand_pts[i]
        poses, _, info = bundle_adjust(
            {0: np.eye(4), 1: T}, points, obs, c, 0, OdometryConfig(ba_iterations=10), covariance_of=1
        )
        return poses[1], info["covariance"]

    def close(self, kf_pose: dict[int, np.ndarray], kf_frame: list[int]) -> tuple[dict[int, np.ndarray], dict]:
        """Corrected keyframe poses from the pose graph (unchanged when no loop was accepted), and the report.
        A loop the odometry cannot agree with (its pose against the chain's prediction, within both
        covariances) is rejected before the graph; one the graph's solution cannot agree with is dropped."""
        kept = []
        for x in self.loops:
            error = odometry_disagreement(kf_pose, x["match_kf"], x["kf"], x["T"], x["cov"], self.config)
            x["odometry_chi2"] = None if error is None else round(error, 2)
            if error is not None and error > CHI2_6DOF_999:
                reason = f"disagrees with the odometry (chi-square {error:.1f} > {CHI2_6DOF_999}, 6 dof)"
                self.rejected.append({**_public(x), "reason": reason})
            else:
                kept.append(x)
        report = {"accepted": [], "rejected": self.rejected, "keyframes_without_candidate": self.unlike}
        report["candidates_out_of_reach"] = self.out_of_reach
        if not kept:
            return dict(kf_pose), report
        corrected, info = optimise_pose_graph(
            kf_pose, [(x["match_kf"], x["kf"], x["T"], x["cov"]) for x in kept], self.config
        )
        dropped = {d["loop"]: d["whitened_error"] for d in info["loops_dropped"]}
        for i, x in enumerate(kept):
            if i in dropped:
                reason = f"the pose graph's solution disagrees (whitened error {dropped[i]} > {CHI2_6DOF_999})"
                self.rejected.append({**_public(x), "reason": reason})
            else:
                report["accepted"].append(_public(x))
        report["pose_graph"] = info
        return corrected, report


def _public(loop: dict) -> dict:
    """A loop for the report (JSON-safe): frames, similarity, inliers, chi-square, the measured pose."""
    out = {k: v for k, v in loop.items() if k not in ("T", "cov", "kf", "match_kf")}
    out["match_from_current"] = np.round(loop["T"], 6).tolist()
    return out


def odometry_disagreement(kf_pose, a: int, b: int, T_ab: np.ndarray, cov, config: LoopConfig = LoopConfig()):
    """Squared Mahalanobis distance between a loop's pose (``T_ab``: keyframe ``a`` from ``b``, with its two-view
    covariance) and the odometry chain's prediction inv(T_a) T_b, under both covariances (None when the chain
    between them is broken)."""
    covs = chain_covariances(kf_pose, b, config)
    if a not in covs:
        return None
    e = pose_residual(invert(kf_pose[a]) @ kf_pose[b], T_ab)
    return float(e @ np.linalg.solve(covs[a] + loop_covariance(cov, config), e))


def optimise_pose_graph(
    kf_pose: dict[int, np.ndarray], loops: list[tuple], config: LoopConfig = LoopConfig()
) -> tuple[dict[int, np.ndarray], dict]:
    """GTSAM pose graph: the odometry's steps between consecutive keyframes, the loops (a, b, T_a_b[, 6x6
    covariance in GTSAM's Pose3 tangent]).

    Robust by a consistency gate rather than a kernel: a Huber kernel treats a true loop after a large
    drift as an outlier and barely moves the chain, so the loops enter as Gaussian factors, and any loop
    whose whitened error after the optimisation exceeds the chi-square 99.9 % bound (6 dof) is dropped and
    the graph solved again. Returns the corrected world-from-camera poses and {initial_error,
    final_error, loops, loops_dropped, end_correction_m}."""
    keys = sorted(kf_pose)
    kept = list(range(len(loops)))
    dropped = []
    while True:
        result, graph, values, loop_errors = _solve(kf_pose, [loops[i] for i in kept], config)
        worst = int(np.argmax(loop_errors)) if loop_errors else -1
        if worst < 0 or loop_errors[worst] <= CHI2_6DOF_999:
            break
        dropped.append({"loop": kept[worst], "whitened_error": round(float(loop_errors[worst]), 2)})
        kept.pop(worst)
    corrected = {k: result.atPose3(k).matrix() for k in keys}
    last = keys[-1]
    info = {
        "initial_error": float(graph.error(values)),
        "final_error": float(graph.error(result)),
        "loops": len(kept),
        "loops_dropped": dropped,
        "end_correction_m": float(np.linalg.norm(corrected[last][:3, 3] - kf_pose[last][:3, 3])),
    }
    return corrected, info


def _solve(kf_pose, loops, config: LoopConfig):
    import gtsam

    keys = sorted(kf_pose)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for k in keys:
        values.insert(k, gtsam.Pose3(kf_pose[k]))
    graph.add(gtsam.PriorFactorPose3(keys[0], gtsam.Pose3(kf_pose[keys[0]]), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    for a, b in zip(keys[:-1], keys[1:]):
        step = invert(kf_pose[a]) @ kf_pose[b]
        noise = gtsam.noiseModel.Diagonal.Sigmas(step_sigmas(step, config))
        graph.add(gtsam.BetweenFactorPose3(a, b, gtsam.Pose3(step), noise))
    first_loop = graph.size()
    for a, b, T, *cov in loops:
        noise = gtsam.noiseModel.Gaussian.Covariance(loop_covariance(cov[0] if cov else None, config))
        graph.add(gtsam.BetweenFactorPose3(a, b, gtsam.Pose3(T), noise))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(50)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    loop_errors = [2 * graph.at(first_loop + i).error(result) for i in range(len(loops))]  # = whitened squared norm
    return result, graph, values, loop_errors


def _decode(png: bytes) -> np.ndarray:
    import cv2

    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
