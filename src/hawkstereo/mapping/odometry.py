"""Poses from the cameras themselves: stereo visual odometry with a windowed bundle adjustment.

Per frame: GFTT corners on the left image, spread by a grid, tracked by pyramidal KLT with a
forward-backward check; each new landmark's depth from a KLT search into the right image (same row
within ``max_row_error_px``, positive disparity, forward-backward again); the frame's pose by
``cv2.solvePnPRansac`` against the landmarks of the keyframes (world points, refined by LM on the
inliers). A keyframe is made when the tracks thin out or the image has moved (parallax); each keyframe
runs a windowed bundle adjustment over the last ``window`` keyframes in GTSAM (``GenericStereoFactor3D``,
Huber, Levenberg-Marquardt, the oldest keyframe held). Frames between keyframes keep their pose
relative to their keyframe, so later corrections (the window, the loop closures of ``mapping/loops.py``)
carry to them. When tracking is lost the frame takes a constant-velocity guess, becomes a new keyframe
and tracking starts again; the loss is reported, never hidden.

GTSAM is the field's reference for these factor graphs (docs/odometry.md); it is imported here only.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from hawkstereo.calib import StereoCalibration
from hawkstereo.errors import HawkStereoError
from hawkstereo.mapping.tracking import (
    DEFAULT_CONFIG,
    OdometryConfig,
    bundle_adjust,
    camera_matrix,
    detect_corners,
    solve_pnp,
    stereo_match,
    stereo_points,
    track,
)
from hawkstereo.sequences.base import StereoSequence
from hawkstereo.transforms import invert, make_pose


class NoTexture(HawkStereoError):
    """No frame had texture enough to start tracking (``--poses auto`` then falls back to another source)."""

    def __init__(self, message: str, detail: str):
        super().__init__(message)
        self.detail = detail


@dataclass
class OdometryResult:
    poses: np.ndarray  # len(seq) x 4x4 world-from-camera, NaN for frames not estimated
    report: dict  # JSON-safe: keyframes, tracking losses, per-frame counts, loops, timing, warnings
    keyframes: list[int] = field(default_factory=list)


def initial_pose(seq: StereoSequence, first: int, imu: bool):
    """World-from-camera pose of the first estimated frame, and a line saying how it was chosen.

    With an IMU the body is levelled by the accelerometer's gravity over the still start (yaw 0, at the
    origin), else the camera's own axes are turned into the world's z-up convention through
    ``T_body_camera`` (the first body frame is the world)."""
    from scipy.spatial.transform import Rotation

    T_bc = seq.T_body_camera
    if imu and seq.imu is not None and len(seq.imu) >= 10:
        from hawkstereo.mapping.poses import still_window

        window = still_window(seq.imu, int(seq.imu_frame_times()[first]), 0.25)
        g_body = seq.imu.accel[window].mean(0)
        if np.linalg.norm(g_body) > 1.0:
            R_level, _ = Rotation.align_vectors([[0, 0, 1]], [g_body / np.linalg.norm(g_body)])
            return make_pose(R_level.as_matrix(), np.zeros(3)) @ T_bc, "levelled by the accelerometer's gravity, yaw 0"
    return T_bc.copy(), "the first body frame as the world (camera axes through T_body_camera), at the origin"


# ---------------------------------------------------------------- the tracker


class _Tracker:
    """State of one run: landmarks, tracks, keyframes, and the per-frame record."""

    def __init__(self, calib: StereoCalibration, config: OdometryConfig):
        self.calib, self.config = calib, config
        self.K = camera_matrix(calib)
        self.landmarks: dict[int, np.ndarray] = {}  # id -> world xyz
        self.obs: dict[int, list] = {}  # keyframe number -> [(landmark, ul, ur, v)]
        self.kf_pose: dict[int, np.ndarray] = {}  # keyframe number -> world-from-camera
        self.kf_frame: list[int] = []  # keyframe number -> frame index
        self.next_id = 0
        self.pts = np.zeros((0, 2), np.float32)  # tracks on the previous frame
        self.ids = np.zeros(0, int)
        self.kf_pts: dict[int, np.ndarray] = {}  # landmark -> its pixel in the current keyframe
        self.prev_left = None
        self.ba = []
        self.factors: dict = {}  # (keyframe, landmark) -> its GTSAM stereo factor, made once (bundle_adjust)
        self.segment_start = 0  # the keyframe tracking last (re)started at
        self.unadjusted = 0  # keyframes made since the last bundle adjustment
        self.inertial = None  # visual-inertial: {"imu", "params", "times"}, and per keyframe velocity and bias
        self.kf_vel: dict[int, np.ndarray] = {}
        self.kf_bias: dict = {}

    def make_keyframe(self, frame: int, left, right, pose: np.ndarray) -> int:
        """Stereo measurements of the tracked landmarks, new corners in the empty cells, a BA over the window.
        Returns the number of landmarks with a stereo measurement in this keyframe."""
        cfg = self.config
        kf = len(self.kf_frame)
        self.kf_frame.append(frame)
        self.kf_pose[kf] = pose
        new = detect_corners(left, cfg, existing=self.pts)
        pts = np.concatenate([self.pts, new]).astype(np.float32)
        ids = np.concatenate([self.ids, np.full(len(new), -1)]).astype(int)
        guess_d = np.full(len(pts), np.nan)
        if len(self.ids):  # tracked landmarks: their predicted disparity guides the search
            cam = (np.array([self.landmarks[i] for i in self.ids]) - pose[:3, 3]) @ pose[:3, :3]
            guess_d[: len(self.ids)] = self.calib.fx * self.calib.baseline_m / np.maximum(cam[:, 2], 1e-3)
        # tracked landmarks start at their predicted disparity (a search on fewer pyramid levels from there
        # lost accuracy on Karlsruhe: 0.037 -> 0.060 m ATE), new corners at zero
        u_r, ok = stereo_match(left, right, pts, self.calib, cfg, guess_d=guess_d)
        # keep tracked landmarks even without a stereo match this time; new corners need one
        keep = ok | (ids >= 0)
        fresh = (ids < 0) & ok
        xyz = stereo_points(pts[fresh], u_r[fresh], self.calib) @ pose[:3, :3].T + pose[:3, 3]
        new_ids = np.arange(self.next_id, self.next_id + int(fresh.sum()))
        self.next_id += len(new_ids)
        for lid, p in zip(new_ids, xyz):
            self.landmarks[int(lid)] = p
        ids[fresh] = new_ids
        self.obs[kf] = [(int(i), float(p[0]), float(r), float(p[1])) for i, p, r, o in zip(ids, pts, u_r, ok) if o]
        self.pts, self.ids = pts[keep], ids[keep]
        self.kf_pts = {int(i): p.copy() for i, p in zip(self.ids, self.pts)}
        self.unadjusted += 1
        if kf > 0 and self.unadjusted >= cfg.ba_every:
            self._window_ba()
        return int(ok.sum())

    def finish(self):
        """The window's last bundle adjustment, when keyframes were made since the one before (``ba_every``)."""
        if len(self.kf_frame) > 1 and self.unadjusted:
            self._window_ba()

    def _window_ba(self):
        cfg = self.config
        self.unadjusted = 0
        # a restart shares no landmark with the keyframes before it: the window starts there
        kfs = list(range(max(self.segment_start, len(self.kf_frame) - cfg.window), len(self.kf_frame)))
        counts: dict[int, int] = {}
        for kf in kfs:
            for lid, *_ in self.obs[kf]:
                counts[lid] = counts.get(lid, 0) + 1
        observations = [(kf, lid, ul, ur, v) for kf in kfs for lid, ul, ur, v in self.obs[kf] if counts[lid] >= 2]
        if len(observations) < 2 * cfg.min_stereo_features:
            return
        inertial = self._inertial_factors(kfs) if self.inertial is not None else None
        poses, points, info = bundle_adjust(
            {kf: self.kf_pose[kf] for kf in kfs},
            self.landmarks,
            observations,
            self.calib,
            kfs[0],
            cfg,
            inertial=inertial,
            factors=self.factors,
        )
        self.kf_pose.update(poses)
        self.landmarks.update(points)
        for key in [key for key in self.factors if key[0] < kfs[0]]:  # keyframes that left the window
            del self.factors[key]
        if inertial is not None:
            self.kf_vel.update(info.pop("velocity"))
            self.kf_bias.update(info.pop("bias"))
        self.ba.append({"keyframe": self.kf_frame[kfs[-1]], "keyframes": len(kfs), **info})

    def _inertial_factors(self, kfs: list[int]) -> dict:
        """IMU preintegration between the window's consecutive keyframes; a keyframe new to the inertial state
        starts with the velocity of its step from the one before and that one's bias."""
        import gtsam

        from hawkstereo.mapping.inertial import preintegrate

        imu, params, times = self.inertial["imu"], self.inertial["params"], self.inertial["times"]
        camera_body = invert(self.inertial["T_body_camera"])
        for a, b in zip(kfs[:-1], kfs[1:]):
            if b not in self.kf_vel:  # the body's velocity (the IMU's navigation frame)
                dt = max((times[self.kf_frame[b]] - times[self.kf_frame[a]]) * 1e-9, 1e-3)
                step = (self.kf_pose[b] @ camera_body)[:3, 3] - (self.kf_pose[a] @ camera_body)[:3, 3]
                self.kf_vel[b] = step / dt
                self.kf_vel.setdefault(a, self.kf_vel[b].copy())
                self.kf_bias[b] = self.kf_bias.get(a, gtsam.imuBias.ConstantBias())
                self.kf_bias.setdefault(a, self.kf_bias[b])
        factors = [
            (
                a,
                b,
                preintegrate(imu, int(times[self.kf_frame[a]]), int(times[self.kf_frame[b]]), params, self.kf_bias[a]),
            )
            for a, b in zip(kfs[:-1], kfs[1:])
        ]
        return {
            "factors": factors,
            "velocity": {k: self.kf_vel[k] for k in kfs},
            "bias": {k: self.kf_bias[k] for k in kfs},
            "T_body_camera": self.inertial["T_body_camera"],
        }


def estimate_trajectory(
    seq: StereoSequence,
    indices=None,
    *,
    imu: bool = False,
    loops: bool = True,
    progress=None,
    config: OdometryConfig = DEFAULT_CONFIG,
    anchor: tuple[int, np.ndarray] | None = None,
    vio: bool = False,
) -> OdometryResult:
    """Stereo visual odometry over ``indices`` (default every frame) of ``seq``; loop closure when ``loops``.

    ``imu``: level the start by the accelerometer's gravity and predict each frame's turn by the gyroscope
    (``vio`` adds IMU preintegration factors between keyframes to the BA, biases estimated). ``anchor`` (frame,
    world-from-camera): the whole trajectory is moved rigidly so that frame has that pose (the first
    true pose, to score maps in the truth's frame).
    ``progress()`` is called after each frame. Raises HawkStereoError when no frame has texture enough
    to track; every other failure is a reported tracking loss."""
    idx = list(range(len(seq))) if indices is None else [int(i) for i in indices]
    if not idx:
        raise HawkStereoError(f"{seq.root}: no frames selected for visual odometry")
    t0 = time.perf_counter()
    run = _Run(seq, config, imu or vio, loops)
    if vio:
        run.tr.inertial = _inertial_setup(seq, idx)
    unreadable = []
    with ThreadPoolExecutor(max_workers=1) as pool:  # the next pair is read (and rectified) while this one is tracked
        pending = pool.submit(seq.read, idx[0])
        for pos, k in enumerate(idx):
            try:
                left, right = pending.result()
            except Exception as exc:  # noqa: BLE001 - an unreadable frame gets no pose, the rest go on
                left = None
                unreadable.append({"frame": k, "reason": f"{type(exc).__name__}: {exc}"})
            if pos + 1 < len(idx):
                pending = pool.submit(seq.read, idx[pos + 1])
            if left is not None:
                run.step(k, left, right)
            _tick(progress)
    tr, cfg = run.tr, config
    tr.finish()
    if not tr.kf_frame:
        detail = f"at most {run.max_stereo} corners with a stereo match in any frame (need {cfg.min_stereo_features})"
        raise NoTexture(
            f"{seq.root}: too little texture to track: {detail}; use --poses imu or icp, or a recording with more "
            "texture",
            detail,
        )
    loop_report = {"accepted": [], "rejected": []}
    if run.detector is not None:
        corrected, loop_report = run.detector.close(tr.kf_pose, tr.kf_frame)
        tr.kf_pose.update(corrected)
    poses = np.full((len(seq), 4, 4), np.nan)
    for k, (kf, T) in run.rel.items():
        poses[k] = T if kf < 0 else tr.kf_pose[kf] @ T
    if anchor is not None and np.isfinite(poses[anchor[0]]).all():  # the truth's frame, so maps can be scored
        poses = np.asarray(anchor[1], float) @ invert(poses[anchor[0]]) @ poses
        run.world_note = f"anchored at the true pose of frame {anchor[0]}"
    warnings = list(run.notes)
    guessed = [x["frame"] for x in run.losses if "relocalised_to" not in x]
    if guessed:
        warnings.append(
            f"tracking lost at {len(guessed)} frame(s) ({', '.join(map(str, guessed[:10]))}) and not relocalised: "
            f"their poses are {'the IMU' if run.tr.inertial else 'constant-velocity'} predictions and the "
            "trajectory after them may be offset"
        )
    moving = [r for r in run.frames if "parallax_px" in r]
    if moving and run.still == len(moving):
        warnings.append(
            f"the camera is at rest: image motion under {cfg.still_px} px over all {len(moving)} tracked frames"
        )
    if unreadable:
        warnings.append(f"{len(unreadable)} frame(s) could not be read and have no pose: {unreadable[0]}")
    missing = [k for k in idx if k not in run.rel]
    if missing:
        warnings.append(f"{len(missing)} frame(s) have no pose (no texture before tracking started): {missing[:10]}")
    elapsed = time.perf_counter() - t0
    report = {
        "method": "stereo VO: GFTT+KLT, PnP-RANSAC to keyframe landmarks, GTSAM windowed stereo BA"
        + (" with IMU preintegration (CombinedImuFactor)" if vio else "")
        + (", loop closure (GTSAM pose graph)" if loops else ""),
        "world": run.world_note,
        "frames": len(idx),
        "frames_estimated": int(len(run.rel)),
        "keyframes": [int(f) for f in tr.kf_frame],
        "tracking_losses": run.losses,  # with relocalised_to (a keyframe's frame) where ORB + PnP found the pose
        "unreadable": unreadable,
        "per_frame": run.frames,
        "still_frames": int(run.still),
        "bundle_adjustments": len(tr.ba),
        "ba_error": _ba_summary(tr.ba),
        "loops": loop_report,
        "gravity_alignments": run.alignments,
        "warnings": warnings,
        "time_s": round(elapsed, 3),
        "seconds_per_frame": round(elapsed / len(idx), 4),
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.__dict__.items()},
    }
    return OdometryResult(poses, report, list(tr.kf_frame))


def _inertial_setup(seq: StereoSequence, idx: list[int]) -> dict:
    from hawkstereo.mapping.inertial import imu_params, imu_problem

    problem = imu_problem(seq, idx)
    if problem:
        raise HawkStereoError(f"{problem} (use --poses vo)")
    # preintegration looks the frames up on the IMU's clock: the recording's declared time offset applied
    return {
        "imu": seq.imu,
        "params": imu_params(),
        "times": seq.imu_frame_times(),
        "T_body_camera": seq.T_body_camera,
    }


class _Run:
    """One pass over the frames: start, track, make keyframes, restart after a loss."""

    def __init__(self, seq, config, imu, loops):
        self.seq, self.cfg, self.imu = seq, config, imu
        self.tr = _Tracker(seq.calib, config)
        self.rel: dict[int, tuple[int, np.ndarray]] = {}  # frame -> (keyframe, keyframe-from-camera); -1: absolute
        self.frames, self.losses, self.notes = [], [], []
        self.last = self.before = None
        self.world_note = None
        self.max_stereo = 0
        self.still = 0
        self.detector = None
        self.prev_frame = None
        self.relevel_from, self.alignments = 0, []  # vio: gravity re-estimated as the heading turns
        self.gyro = None  # camera attitude per frame from the gyroscope (imu), to predict the turn
        self.order = list(MOTION_MODELS)  # constant-velocity models, the one that predicted best first
        if imu and seq.imu is not None:
            from hawkstereo.mapping.poses import imu_attitude

            try:
                self.gyro = imu_attitude(seq).poses
            except HawkStereoError as exc:
                self.notes.append(f"gyro not used to predict the motion: {exc}")
        from hawkstereo.mapping.loops import LoopDetector

        # keyframe descriptors serve relocalisation after a loss, and loop closure when asked
        self.detector = LoopDetector(seq.calib, search=loops, odometry=config)

    def step(self, k: int, left, right):
        row = {"frame": k, "tracked": 0, "inliers": 0, "keyframe": False}
        if self.tr.prev_left is None:
            self._restart(k, left, right, row)
        else:
            self._track(k, left, right, row)
        self.frames.append(row)
        self.prev_frame = k if k in self.rel else None

    def _keyframe(self, k, left, right, pose) -> int:
        n = self.tr.make_keyframe(k, left, right, pose)
        kf = len(self.tr.kf_frame) - 1
        if self.tr.inertial is not None:
            self._relevel(kf)
        if self.detector is not None:  # the keyframe's own stereo corners describe its place
            obs = self.tr.obs[kf]
            pixels = np.array([(ul, v) for _, ul, _, v in obs], np.float32).reshape(-1, 2)
            u_r = np.array([ur for _, _, ur, _ in obs])
            points = stereo_points(pixels, u_r, self.seq.calib)
            self.detector.add(kf, k, left, right, pixels=pixels, points=points, poses=self.tr.kf_pose)
        self.rel[k] = (kf, np.eye(4))
        self.before, self.last = self.last, self.tr.kf_pose[kf]
        self.tr.prev_left = left
        return n

    def _relevel(self, kf: int):
        """vio: once the heading has turned a quarter turn since the last time, gravity and the accelerometer
        bias are re-estimated over the last keyframes (`inertial.gravity_alignment`) and the whole state turned
        so the world's z is up again (a bias-tilted start otherwise stays tilted and the bias turns with the rig)."""
        from hawkstereo.mapping.inertial import RELEVEL_TURN_RAD, relevel

        tr = self.tr
        found = relevel(tr, self.relevel_from, kf, RELEVEL_TURN_RAD)
        if found is None:
            return
        R, info = found
        self.relevel_from = kf
        self.alignments.append({"frame": tr.kf_frame[kf], **info})
        if R is None:
            return
        turn = make_pose(R, np.zeros(3))
        self.last = turn @ self.last if self.last is not None else None
        self.before = turn @ self.before if self.before is not None else None
        self.rel = {f: ((kf_, turn @ T) if kf_ < 0 else (kf_, T)) for f, (kf_, T) in self.rel.items()}

    def _restart(self, k, left, right, row, reason: str | None = None):
        """A new keyframe from scratch: the start, or after tracking was lost (pose: constant velocity)."""
        cfg, tr = self.cfg, self.tr
        if self.last is None:
            pose, self.world_note = initial_pose(self.seq, k, self.imu)
        else:
            pose = self._guess(k)
        tr.pts, tr.ids = np.zeros((0, 2), np.float32), np.zeros(0, int)
        corners = detect_corners(left, cfg)
        u_r, ok = stereo_match(left, right, corners, self.seq.calib, cfg)
        n = int(ok.sum())
        self.max_stereo = max(self.max_stereo, n)
        row["stereo"] = n
        if self.last is not None and (reason or n < cfg.min_stereo_features):
            loss = {"frame": k, "reason": reason or f"{n} stereo corners (need {cfg.min_stereo_features})"}
            found = self._relocalise(k, left, corners[ok], u_r[ok]) if n >= cfg.min_stereo_features else None
            if found is not None:  # ORB matches to a recent keyframe span what KLT could not
                pose, loss["relocalised_to"], loss["inliers"] = found
            self.losses.append(loss)
        if n < cfg.min_stereo_features:
            row["status"] = "no texture"
            tr.prev_left = None
            if self.last is not None:  # keep the guess, flagged, so the map is not left with a hole
                self.rel[k] = (-1, pose)
                self.before, self.last = self.last, pose
                row["status"] = "no texture: constant-velocity guess"
            return
        if tr.inertial is None:  # with the IMU the window's inertial factors span the restart
            tr.segment_start = len(tr.kf_frame)
        self._keyframe(k, left, right, pose)
        row.update(keyframe=True, status="start" if reason is None and not self.losses else "restart")

    def _track(self, k, left, right, row):
        cfg, tr = self.cfg, self.tr
        guesses = self._guesses(k)
        world = np.array([tr.landmarks[i] for i in tr.ids]).reshape(-1, 3)
        best = None
        for name, guess, start, inside, levels, need in self._attempts(world, guesses):
            sel = np.flatnonzero(inside)
            p1, ok = track(
                tr.prev_left, left, tr.pts[sel], cfg, guess=None if start is None else start[sel], levels=levels
            )
            if start is not None and cfg.klt_levels > levels and not ok.all():
                # the tracks one level did not settle (a near point, whose prediction errs most) get the pyramid
                again = np.flatnonzero(~ok)
                p1[again], ok[again] = track(
                    tr.prev_left, left, tr.pts[sel[again]], cfg, guess=start[sel[again]], levels=cfg.klt_levels
                )
            sel = sel[ok]
            pose, inl = solve_pnp(world[sel], p1[ok], tr.K, guess, cfg.ransac_px)
            if best is None or inl.sum() > best[3].sum():
                best = (p1[ok], tr.ids[sel], pose, inl, f"{name}, {levels} levels")
            if pose is not None and inl.sum() >= max(cfg.min_inliers, need):
                break
        pts, ids, pose, inl, model = best
        if pose is not None:  # the model that predicted this frame best goes first next time
            err = {n: float(np.linalg.norm(g[:3, 3] - pose[:3, 3])) for n, g in guesses if n in MOTION_MODELS}
            self.order = sorted(self.order, key=lambda n: err.get(n, np.inf))
        row.update(tracked=int(len(ids)), inliers=int(inl.sum()), model=model)
        if pose is None or inl.sum() < cfg.min_inliers:
            reason = f"{int(inl.sum())} PnP inliers of {len(ids)} tracks (need {cfg.min_inliers})"
            self._restart(k, left, right, row, reason)
            return
        tr.pts, tr.ids = pts[inl], ids[inl]
        nan = np.full(2, np.nan, np.float32)
        ref = np.array([tr.kf_pts.get(int(i), nan) for i in tr.ids]).reshape(-1, 2)
        motion = np.linalg.norm(tr.pts - ref, axis=1)
        motion = motion[np.isfinite(motion)]
        parallax = float(np.median(motion)) if len(motion) else 0.0
        row["parallax_px"] = round(parallax, 2)
        if parallax < cfg.still_px:
            self.still += 1
        kf_now = len(tr.kf_frame) - 1
        if parallax > cfg.keyframe_parallax_px or len(tr.ids) < cfg.keyframe_track_ratio * max(1, len(tr.obs[kf_now])):
            row.update(keyframe=True, stereo=self._keyframe(k, left, right, pose))
            return
        self.rel[k] = (kf_now, invert(tr.kf_pose[kf_now]) @ pose)
        self.before, self.last = self.last, pose
        tr.prev_left = left

    def _attempts(self, world: np.ndarray, guesses: list):
        """The KLT searches to try, in turn, until one agrees with a pose (at least half the landmarks in view
        are PnP inliers); see the end for what each yields.

        First from where each guessed pose puts the landmarks, likeliest model first, on ``klt_levels_predicted``
        levels: a prediction is off by a few pixels, which one level reaches, and the coarse levels of a
        pyramid only add the chance to lock on to large shapes that moved otherwise (parallax under a fast
        turn: from the true pose of a 17 deg turn 93 of 257 landmarks tracked on 1 level, 55 on 3), the tracks
        it did not settle then again on ``klt_levels`` (``_track``); last, a search from zero motion on one
        level more than the stereo search (a fast turn moves the image farther than the pyramid reaches from
        zero). Under ``vio`` the search is as it was before the one-level start: the IMU's prediction (or,
        before the IMU's velocity is known, the car's constant velocity) on ``klt_levels`` for every track,
        then zero motion. Measured on the 7 rendered paths, the one-level start and the second motion model
        made ``vio`` worse on 4 (the dusk row 0.012 -> 0.026 m ATE, through its first frames), for a reason
        not found yet. Yields (model, PnP guess, start pixels | None, landmarks searched, pyramid levels,
        PnP inliers that settle it)."""
        cfg, every = self.cfg, np.ones(len(world), bool)
        vio = self.tr.inertial is not None  # as before this change: every track searched, half of them to agree
        tried = []
        for name, guess in guesses:
            start, inside = self._predict(world, guess)
            if any(np.percentile(np.linalg.norm(start - s, axis=1), 90) <= cfg.ransac_px for s in tried):
                continue  # this model puts the landmarks where one already tried did: the same answer
            tried.append(start)
            if vio:
                yield name, guess, start, every, cfg.klt_levels, len(world) // 2
            else:
                yield name, guess, start, inside, cfg.klt_levels_predicted, int(inside.sum()) // 2
        yield "zero motion", guesses[0][1], None, every, cfg.stereo_levels + 1, len(world) // 2 if vio else 0

    def _relocalise(self, k, left, pixels, u_r):
        """This frame's pose from ORB + PnP against the last few keyframes: (pose, keyframe's frame, inliers)."""
        cur = self.detector.describe(-1, k, left, pixels=pixels, points=stereo_points(pixels, u_r, self.seq.calib))
        found = self.detector.relocalise(cur)
        if found is None:
            return None
        kf, T, inliers = found
        return self.tr.kf_pose[kf] @ T, self.tr.kf_frame[kf], inliers

    def _guesses(self, k: int) -> list[tuple[str, np.ndarray]]:
        """Candidate poses of frame ``k``, likeliest first: with ``vio`` the IMU's prediction from the last
        keyframe's pose, velocity and bias alone; else the constant-velocity models (``_motion_models``), their turn
        the gyroscope's since the previous frame where there is one (``imu``), in the order that predicted the
        last frames best. Empty before the first pose."""
        predicted = self._imu_prediction(k)
        if predicted is not None:  # it models the motion (the world velocity, the gyro's turn): no other needed
            return [("imu", predicted)]
        turn = None
        if self.gyro is not None and self.prev_frame is not None:
            turn = (invert(self.gyro[self.prev_frame]) @ self.gyro[k])[:3, :3]  # camera rotation between the frames
        models = _motion_models(self.last, self.before, turn)
        if self.tr.inertial is not None:  # before the IMU's velocity is known (see _attempts)
            return [("body", models["body"])]
        return [(name, models[name]) for name in self.order if name in models]

    def _guess(self, k: int) -> np.ndarray | None:
        guesses = self._guesses(k)
        return guesses[0][1] if guesses else None

    def _imu_prediction(self, k: int) -> np.ndarray | None:
        tr = self.tr
        if tr.inertial is None or not tr.kf_frame or (len(tr.kf_frame) - 1) not in tr.kf_vel:
            return None
        import gtsam

        from hawkstereo.mapping.inertial import preintegrate

        kf = len(tr.kf_frame) - 1
        times = tr.inertial["times"]
        pim = preintegrate(tr.inertial["imu"], int(times[tr.kf_frame[kf]]), int(times[k]), tr.inertial["params"])
        T_bc = tr.inertial["T_body_camera"]
        state = gtsam.NavState(gtsam.Pose3(tr.kf_pose[kf] @ invert(T_bc)), np.asarray(tr.kf_vel[kf], float))
        return pim.predict(state, tr.kf_bias[kf]).pose().matrix() @ T_bc

    def _predict(self, world: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels of the landmarks under a pose, and which of them fall inside the image in front of the camera
        (the others cannot be tracked, so they are not searched for)."""
        cam = (world - pose[:3, 3]) @ pose[:3, :3]
        z = np.maximum(cam[:, 2], 1e-6)
        uv = np.stack(
            [self.tr.K[0, 0] * cam[:, 0] / z + self.tr.K[0, 2], self.tr.K[1, 1] * cam[:, 1] / z + self.tr.K[1, 2]], 1
        )
        h, w = self.tr.prev_left.shape
        good = (cam[:, 2] > 0.1) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        return np.where(good[:, None], uv, self.tr.pts).astype(np.float32), good


MOTION_MODELS = ("body", "world")


def _motion_models(last: np.ndarray | None, before: np.ndarray | None, turn: np.ndarray | None) -> dict:
    """Constant-velocity guesses of the next pose from the last two. The turn repeats (or is the gyroscope's);
    the displacement is ambiguous under a turn: a car's velocity turns with it ("body": the last step repeated
    in the camera frame), a UAV's or a holonomic robot's need not ("world": the last step repeated in the
    world). At 30 deg a frame the two differ by half the step, tens of pixels on near trees, so both are
    candidates."""
    if last is None:
        return {}
    step = np.eye(4) if before is None else invert(before) @ last  # one pose: at rest, but for the gyro's turn
    R = last[:3, :3] @ (step[:3, :3] if turn is None else turn)
    body = make_pose(R, last[:3, :3] @ step[:3, 3] + last[:3, 3])
    return {"body": body} if before is None else {"body": body, "world": make_pose(R, 2 * last[:3, 3] - before[:3, 3])}


def _ba_summary(ba: list[dict]) -> dict:
    if not ba:
        return {}
    initial = np.array([b["initial_error"] for b in ba])
    final = np.array([b["final_error"] for b in ba])
    return {"median_initial": float(np.median(initial)), "median_final": float(np.median(final))}


def _tick(progress):
    if progress is not None:
        progress()
