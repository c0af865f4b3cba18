"""Loop closure for the visual odometry: place recognition over keyframes, PnP verification, a pose graph.

Each keyframe keeps ORB descriptors (upright) at the odometry's corners with stereo depth (camera frame)
and a coarse global descriptor: the image shrunk to 40x24 (a "tiny image"); the best normalised
correlation over horizontal shifts of up to a fifth of the view picks candidates, which suits a rig that
revisits a place along the same path, turned a little. Candidates are keyframes older than the last
``exclude_recent``, most similar first; each is verified by matching ORB descriptors (ratio test) and
``cv2.solvePnPRansac`` of the candidate's 3D points in the current image, accepted with at least
``min_inliers`` inliers, its pose then refined by a two-keyframe stereo BA on those inliers. Accepted
loops become relative-pose factors (GTSAM ``BetweenFactorPose3``) beside the odometry's
keyframe-to-keyframe factors; Levenberg-Marquardt gives the corrected poses, and a loop the solution
cannot agree with (chi-square gate) is dropped. Every candidate checked is reported, accepted or
rejected with its reason.
"""

from __future__ import annotations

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
    min_inliers: int = 40  # PnP-RANSAC inliers that accept a loop
    min_relocalise_inliers: int = 25  # ... and a relocalisation against a recent keyframe after a loss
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
    pixels: np.ndarray  # Nx2 ORB keypoints with depth
    points: np.ndarray  # Nx3 camera frame
    descriptors: np.ndarray  # N x 32 uint8


TINY = (40, 24)  # tiny image width, height
MAX_SHIFT = 8  # tiny-image columns compared either way (a fifth of the view: a turned revisit still matches)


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


class LoopDetector:
    def __init__(self, calib: StereoCalibration, config: LoopConfig = LoopConfig(), search: bool = True, odometry=None):
        """``odometry``: the run's `OdometryConfig` (corners and stereo matching as the tracker does them)."""
        import cv2

        from hawkstereo.mapping.tracking import OdometryConfig

        self.calib, self.config, self.search = calib, config, search  # search: look for loops (else describe only)
        self.odo = odometry or OdometryConfig()
        self.orb = cv2.ORB_create()
        self.matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        self.keyframes: list[_Keyframe] = []
        self.loops: list[dict] = []  # accepted: {"kf", "match_kf", "T" (match-from-current), ...}
        self.rejected: list[dict] = []
        self.unlike = 0  # keyframes whose best older keyframe was under min_similarity

    def describe(self, kf: int, frame: int, left: np.ndarray, right=None, pixels=None, points=None) -> _Keyframe:
        """A keyframe's place: ORB descriptors at its corners with depth (``pixels``, camera-frame ``points``,
        the odometry's stereo measurements; found here from ``right`` when not given) and its tiny image.
        Upright ORB (no orientation): the rig does not roll, and the odometry's corners are reused."""
        import cv2

        from hawkstereo.mapping.tracking import detect_corners, stereo_match, stereo_points

        if pixels is None:
            pixels = detect_corners(left, self.odo)
            u_r, ok = stereo_match(left, right, pixels, self.calib, self.odo)
            pixels, points = pixels[ok], stereo_points(pixels[ok], u_r[ok], self.calib)
        keypoints = [cv2.KeyPoint(float(x), float(y), 31.0, -1, 0, 0, i) for i, (x, y) in enumerate(pixels)]
        keypoints, descriptors = self.orb.compute(left, keypoints)
        kept = np.array([kp.class_id for kp in keypoints], int)  # ORB drops corners near the border
        if descriptors is None or not len(kept):
            kept, descriptors = np.zeros(0, int), np.zeros((0, 32), np.uint8)
        return _Keyframe(kf, frame, tiny_image(left), np.asarray(pixels)[kept], np.asarray(points)[kept], descriptors)

    def add(self, kf: int, frame: int, left: np.ndarray, right=None, pixels=None, points=None) -> None:
        """Describe keyframe ``kf`` and look for a loop to an older keyframe."""
        cur = self.describe(kf, frame, left, right, pixels, points)
        cfg = self.config
        older = [k for k in self.keyframes if k.kf < kf - cfg.exclude_recent]
        self.keyframes.append(cur)
        if not self.search or not older or len(cur.descriptors) < 2:
            return
        sims = np.array([similarity(k.tiny, cur.tiny) for k in older])
        for j in np.argsort(-sims)[: cfg.candidates]:
            cand = older[j]
            entry = {"frame": frame, "match_frame": cand.frame, "similarity": round(float(sims[j]), 3)}
            if sims[j] < cfg.min_similarity:  # the rest are less similar still: not candidates
                self.unlike += 1
                break
            T, cov, inliers, reason = self.verify(cand, cur)
            entry["inliers"] = inliers
            if T is None:
                self.rejected.append({**entry, "reason": reason})
                continue
            self.loops.append({**entry, "kf": kf, "match_kf": cand.kf, "T": T, "cov": cov})
            break  # one verified loop per keyframe is enough for the graph

    def relocalise(self, cur: _Keyframe, recent: int = 3):
        """After a tracking loss: the pose of ``cur`` against the last ``recent`` keyframes, newest first, by the
        same verification as a loop: (keyframe, keyframe-from-current, inliers) or None."""
        for cand in reversed(self.keyframes[-recent:]):
            T, _, inliers, _ = self.verify(cand, cur, min_inliers=self.config.min_relocalise_inliers)
            if T is not None:
                return cand.kf, T, inliers
        return None

    def verify(self, cand: _Keyframe, cur: _Keyframe, min_inliers: int | None = None):
        """Candidate-from-current pose by PnP of the candidate's 3D points in the current image, refined by
        both views' stereo: (pose | None, its 6x6 covariance | None, inliers, reason when rejected)."""
        from hawkstereo.mapping.tracking import camera_matrix, solve_pnp

        cfg = self.config
        need = cfg.min_inliers if min_inliers is None else min_inliers
        if len(cand.descriptors) < need or len(cur.descriptors) < 2:
            return None, None, 0, "too few ORB features with depth"
        pairs = self.matcher.knnMatch(cur.descriptors, cand.descriptors, k=2)
        good = [m[0] for m in pairs if len(m) == 2 and m[0].distance < cfg.ratio * m[1].distance]
        if len(good) < need:
            return None, None, len(good), f"{len(good)} ratio-tested ORB matches (need {need})"
        world = cand.points[[m.trainIdx for m in good]]
        pixels = cur.pixels[[m.queryIdx for m in good]]
        T, mask = solve_pnp(world, pixels, camera_matrix(self.calib), None, cfg.ransac_px)
        n = int(mask.sum())
        if T is None or n < need:
            return None, None, n, f"{n} PnP-RANSAC inliers (need {need})"
        inliers = [m for m, ok in zip(good, mask) if ok]
        return (*self._two_view(cand, cur, inliers, T), n, "")

    def _two_view(self, cand: _Keyframe, cur: _Keyframe, matches, T: np.ndarray) -> np.ndarray:
        """The loop's pose refined by a two-keyframe stereo BA over the PnP inliers: PnP alone uses the
        candidate's depth only and can trade a vertical shift for a pitch (measured: 10 cm on a 10 deg
        turned revisit); both views' stereo measurements pin it."""
        from hawkstereo.mapping.tracking import OdometryConfig, bundle_adjust

        c = self.calib
        obs, points = [], {}
        for i, m in enumerate(matches):
            for view, kf, j in ((0, cand, m.trainIdx), (1, cur, m.queryIdx)):
                (ul, v), z = kf.pixels[j], kf.points[j][2]
                obs.append((view, i, float(ul), float(ul + c.doffs - c.fx * c.baseline_m / z), float(v)))
            points[i] = cand.points[m.trainIdx]
        poses, _, info = bundle_adjust(
            {0: np.eye(4), 1: T}, points, obs, c, 0, OdometryConfig(ba_iterations=10), covariance_of=1
        )
        return poses[1], info["covariance"]

    def close(self, kf_pose: dict[int, np.ndarray], kf_frame: list[int]) -> tuple[dict[int, np.ndarray], dict]:
        """Corrected keyframe poses from the pose graph (unchanged when no loop was accepted), and the report."""
        report = {
            "accepted": [{k: v for k, v in x.items() if k not in ("T", "cov", "kf", "match_kf")} for x in self.loops],
            "rejected": self.rejected,
            "keyframes_without_candidate": self.unlike,
        }
        if not self.loops:
            return dict(kf_pose), report
        corrected, info = optimise_pose_graph(
            kf_pose, [(x["match_kf"], x["kf"], x["T"], x["cov"]) for x in self.loops], self.config
        )
        report["pose_graph"] = info
        return corrected, report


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


CHI2_6DOF_999 = 22.46  # chi-square bound of a 6-dof residual, 99.9 %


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
        turned = float(np.linalg.norm(gtsam.Rot3(step[:3, :3]).ypr()))
        moved = float(np.linalg.norm(step[:3, 3]))
        sigma_r = config.odometry_sigma_rad + config.odometry_sigma_per_rad * turned
        sigma_t = config.odometry_sigma_min_m + config.odometry_sigma_rel * moved
        sigmas = np.array([sigma_r] * 3 + [sigma_t] * 3)  # GTSAM's Pose3 tangent: rotation first
        graph.add(gtsam.BetweenFactorPose3(a, b, gtsam.Pose3(step), gtsam.noiseModel.Diagonal.Sigmas(sigmas)))
    floor = np.diag(np.array([config.loop_sigma_rad] * 3 + [config.loop_sigma_m] * 3) ** 2)
    first_loop = graph.size()
    for a, b, T, *cov in loops:
        # the two-view BA's marginal, inflated (its model knows no mismatched corners or rendering), never
        # tighter than the floor: a loop seen from a turned view is less certain than an exact revisit
        given = cov[0] if cov and cov[0] is not None else np.zeros((6, 6))
        noise = gtsam.noiseModel.Gaussian.Covariance(config.loop_covariance_scale * given + floor)
        graph.add(gtsam.BetweenFactorPose3(a, b, gtsam.Pose3(T), noise))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(50)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    loop_errors = [2 * graph.at(first_loop + i).error(result) for i in range(len(loops))]  # = whitened squared norm
    return result, graph, values, loop_errors
