"""`hawkstereo bench odometry`: how good each pose source is, against truth or INS (docs/odometry.md).

Cases -> runs -> summary -> report:
- sequences: KIT Karlsruhe 2010_03_09_0023 (against its INS), EuRoC V1_01 micro (against its ground truth),
  and every rendered sequence found in ``--cache`` (``map_sequences/*`` with truth poses);
- sources: ``vo`` (loops on), ``vo`` without loops, and where there is an IMU ``vio`` with and without
  loops, ``imu`` (attitude, position held) and ``imu+icp``; and a frame-to-frame ORB + PnP-RANSAC odometry
  with no BA and no loops (the baseline the issue names, written here so it is measured on the same frames
  and metric);
- figures: ATE (translation RMSE after an SE(3) Umeyama alignment, evo; also as % of the true path), RPE
  frame to frame, time per frame, keyframes, tracking losses and loops.
The anchors' EuRoC figures are quoted as published, in their own rows, never as measured here.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import click
import numpy as np

from hawkstereo.bench import data_option, docs_option, out_option

REAL = (
    ("Karlsruhe 2010_03_09_0023", "karlsruhe_2010_03_09_drive_0023"),
    ("EuRoC V1_01 (micro)", "euroc_V1_01_easy_micro"),
)
# published, full EuRoC sequences (the figures): not measured here
ANCHORS = (
    ("ORB-SLAM3 stereo-inertial (published)", 0.036),
    ("Basalt VIO (published)", 0.063),
)
BASELINE_QUOTED = {"sequence": "Karlsruhe 2010_03_09_0023", "ate_m": 0.067, "path_m": 17.0}  # the figure


@dataclass(frozen=True)
class PathCase:
    """A rendered synthetic path of the benchmark (`synth sequence --path`), small enough for this machine: 320x200
    (`size_scale` 0.5 of 400p) at 8 spp, about 5 s a frame on its 2 shared cores (32 spp costs ~25 s at 640x400);
    the row a frame every 25 cm at 1 m/s, the 47.6 m loop every 40 cm at 4 spp (120 frames: 190 at 25 cm and 8 spp
    would take over half an hour a lighting; the gyro's prediction carries KLT through the U-turns' 15 deg a frame;
    the map rows, which need depth, are not run on it). The rows are rendered a second time at the camera's
    own 640x400 (``size_scale`` 1.0, under 3 minutes a row): the map targets are the OAK-D's, and at 320x200 the
    odometry's scale drifts 1.3 % on the noon row (0.15 m ahead after 11.6 m), which alone puts that map past
    1.5x the truth-pose map's error."""

    path: str  # turn | row | loop
    lighting: str
    frames: int
    spp: int = 8
    planting: str = "disorderly"
    seed: int = 7
    height_m: float = 1.0
    move_m: float = 0.0  # turn only
    length_m: float | None = None  # row: metres driven; loop: each aisle
    depth: bool = True  # true depth (the map rows); the loop has none
    size_scale: float = 0.5  # of 400p: 320x200; 1.0 is the OAK-D's 640x400

    @property
    def name(self) -> str:
        size = {0.5: "half", 1.0: "full"}.get(self.size_scale, f"x{self.size_scale:g}")
        return f"{self.path}_{self.planting}_{self.lighting}_h{self.height_m:g}_f{self.frames}_spp{self.spp}_{size}"


PATH_CASES = tuple(
    case
    for light in ("noon", "dusk")
    for case in (
        PathCase("turn", light, 24, height_m=1.2, move_m=4.0),
        PathCase("row", light, 48, length_m=12.0),
        # the row again at the camera's own 640x400: the map targets (vio within 1.5x the truth-pose map) are
        # the OAK-D's, and at 320x200 the stereo's depth precision, halved, drifts the scale (docs/odometry.md)
        PathCase("row", light, 48, length_m=12.0, size_scale=1.0),
        PathCase("loop", light, 120, spp=4, length_m=12.0, depth=False),  # 4 spp: tracking did not need 8 (spp_line)
    )
)
SPP_CASE = PathCase("turn", "noon", 24, spp=4, height_m=1.2, move_m=4.0)  # does tracking need 8 spp?
HALF_SIZE_ROWS = tuple(c for c in PATH_CASES if c.path == "row" and c.size_scale == 0.5)  # bench trunks, map-ground


def ensure_path_sequence(case: PathCase, cache: Path) -> Path:
    """The case rendered once into CACHE/odometry_sequences/NAME (resumable: frames on disk are kept)."""
    from hawkstereo.synth.sequence import rendered_once

    return rendered_once(Path(cache) / "odometry_sequences" / case.name, case, cache)


@dataclass(frozen=True)
class Row:
    sequence: str
    source: str
    frames: int
    size: str
    path_m: float
    ate_m: float | None  # translation RMSE after SE(3) alignment
    ate_pct: float | None  # of the true path
    ate_anchored_m: float | None  # translation RMSE with the first pose put on the truth's
    ate_anchored_deg: float | None
    start_offset_deg: float | None  # angle between the start-anchored estimate's travel and the truth's
    rpe_m: float | None  # frame to frame, translation RMSE
    rpe_rot_deg: float | None
    s_per_frame: float  # wall clock
    cpu_s_per_frame: float | None = None  # CPU time of the process (all its threads) per frame
    keyframes: int | None = None
    losses: int | None = None
    loops_accepted: int | None = None
    loops_rejected: int | None = None
    loops_true: int | None = None  # accepted loops whose measured pose is the truth's (LOOP_TRUE)
    note: str = ""


def frame_to_frame_baseline(seq, indices) -> tuple[np.ndarray, float]:
    """ORB on the left image, depth by the odometry's row search, ORB matches to the next frame, PnP-RANSAC,
    chained: no keyframes, no BA, no loops (about the 60-line odometry the issue measured). Poses, s/frame."""
    import cv2

    from hawkstereo.mapping.tracking import OdometryConfig, camera_matrix, solve_pnp, stereo_match, stereo_points

    cfg, K = OdometryConfig(), camera_matrix(seq.calib)
    orb, bf = cv2.ORB_create(1500), cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
    poses = np.full((len(seq), 4, 4), np.nan)
    t0 = time.perf_counter()
    prev = None
    for k in indices:
        left, right = seq.read(k)
        kps, des = orb.detectAndCompute(left, None)
        pix = np.array([p.pt for p in kps], np.float32).reshape(-1, 2)
        if prev is None:
            poses[k] = seq.T_body_camera
        else:
            p_pix, p_xyz, p_des, p_pose = prev
            matches = bf.match(p_des, des) if des is not None and len(p_des) else []
            world = np.array([p_xyz[m.queryIdx] for m in matches]).reshape(-1, 3)
            T, inl = solve_pnp(world, pix[[m.trainIdx for m in matches]], K, None, cfg.ransac_px)
            poses[k] = p_pose @ T if T is not None and inl.sum() >= cfg.min_inliers else p_pose
        u_r, ok = stereo_match(left, right, pix, seq.calib, cfg)
        if des is not None:
            prev = (pix[ok], stereo_points(pix[ok], u_r[ok], seq.calib), des[ok], poses[k])
    return poses, (time.perf_counter() - t0) / len(indices)


def _errors(seq, indices, poses) -> dict:
    """Translation ATE after the best SE(3) alignment (Umeyama; alone it leaves the roll about a straight path
    or any rotation of a rig at rest free, so no rotation ATE from it) and translation and rotation ATE with
    the start anchored (the estimate moved so its first pose is the truth's, as `hawkstereo map` anchors)."""
    from hawkstereo.mapping.evaluate import pose_errors
    from hawkstereo.transforms import invert

    idx = np.asarray(indices)
    truth, est, times = seq.truth_poses[idx], poses[idx], seq.times_ns[idx]
    ok = np.flatnonzero(np.isfinite(truth).all(axis=(1, 2)) & np.isfinite(est).all(axis=(1, 2)))
    if len(ok) < 2:
        return {}
    aligned = pose_errors(times, truth, est, align=True)
    first = ok[0]
    start = truth[first] @ invert(est[first]) @ est
    anchored = pose_errors(times, truth, start)
    # the start's heading against the truth's: the angle between the two travel vectors (first to last frame),
    # on Karlsruhe the camera's unknown mounting on the INS; none for a rig that barely moves
    a, b = start[ok[-1], :3, 3] - start[first, :3, 3], truth[ok[-1], :3, 3] - truth[first, :3, 3]
    cos = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-12))
    offset = float(np.degrees(np.arccos(np.clip(cos, -1, 1)))) if np.linalg.norm(b) > 1.0 else None
    return {
        "start_offset_deg": offset,
        "ate_m": aligned["ate_translation_m"]["rmse"],
        "ate_anchored_m": anchored["ate_translation_m"]["rmse"],
        "ate_anchored_deg": anchored["ate_rotation_deg"]["rmse"],
        "rpe_m": aligned["rpe_translation_m"]["rmse"],
        "rpe_deg": aligned["rpe_rotation_deg"]["rmse"],
    }


LOOP_TRUE = (0.1, 1.0)  # m, deg: an accepted loop's measured relative pose this near the truth's is a true loop;
# the orchard's repeated rows give false ones 4 m off (docs/odometry.md), a revisit's own error is centimetres


def true_loops(seq, accepted: list[dict]) -> int | None:
    """How many accepted loops measured the true relative pose (within LOOP_TRUE), by the sequence's truth."""
    from scipy.spatial.transform import Rotation

    from hawkstereo.transforms import invert

    if seq.truth_poses is None:
        return None
    n = 0
    for x in accepted:
        a, b = seq.truth_poses[x["match_frame"]], seq.truth_poses[x["frame"]]
        if not (np.isfinite(a).all() and np.isfinite(b).all()) or "match_from_current" not in x:
            return None
        error = invert(invert(a) @ b) @ np.array(x["match_from_current"])
        deg = np.degrees(Rotation.from_matrix(error[:3, :3]).magnitude())
        n += int(np.linalg.norm(error[:3, 3]) <= LOOP_TRUE[0] and deg <= LOOP_TRUE[1])
    return n


def _path_m(seq, indices) -> float:
    t = seq.truth_poses[np.asarray(indices)]
    t = t[np.isfinite(t).all(axis=(1, 2))][:, :3, 3]
    return float(np.linalg.norm(np.diff(t, axis=0), axis=1).sum()) if len(t) > 1 else 0.0


def _row(name, seq, indices, source, poses, s_per_frame, report=None, note="", cpu=None) -> Row:
    err = _errors(seq, indices, poses)
    path = _path_m(seq, indices)
    ate = err.get("ate_m")
    extra = {}
    if report is not None:
        extra = {
            "keyframes": len(report["keyframes"]),
            "losses": len(report["tracking_losses"]),
            "loops_accepted": len(report["loops"]["accepted"]),
            "loops_rejected": len(report["loops"]["rejected"]),
            "loops_true": true_loops(seq, report["loops"]["accepted"]),
        }
        note = "; ".join([note, *report["warnings"]]).strip("; ")
    w, h = seq.calib.width, seq.calib.height
    if w is None:
        h, w = seq.read(indices[0])[0].shape
    return Row(
        sequence=name,
        source=source,
        frames=len(indices),
        size=f"{w}x{h}",
        path_m=round(path, 3),
        ate_m=ate,
        ate_pct=100 * ate / path if ate is not None and path > 0.05 else None,
        ate_anchored_m=err.get("ate_anchored_m"),
        ate_anchored_deg=err.get("ate_anchored_deg"),
        start_offset_deg=err.get("start_offset_deg"),
        rpe_m=err.get("rpe_m"),
        rpe_rot_deg=err.get("rpe_deg"),
        s_per_frame=round(s_per_frame, 4),
        cpu_s_per_frame=None if cpu is None else round(cpu, 4),
        note=note,
        **extra,
    )


def run_sequence(name: str, seq, log=print, icp: bool = True) -> list[Row]:
    """Every pose source that this sequence has what it needs for, scored against its truth."""
    from hawkstereo.mapping.odometry import estimate_trajectory

    indices = [int(k) for k in range(len(seq))]
    has_imu = seq.imu is not None
    rows = []
    from hawkstereo.mapping.inertial import imu_problem

    runs = [("vo", True, False), ("vo (no loops)", False, False)]
    if not imu_problem(seq):
        runs += [("vio", True, True), ("vio (no loops)", False, True)]
    for source, loops, vio in runs:
        t0, c0 = time.perf_counter(), time.process_time()
        vo = estimate_trajectory(seq, indices, imu=has_imu, loops=loops, vio=vio)
        wall, cpu = (time.perf_counter() - t0) / len(indices), (time.process_time() - c0) / len(indices)
        rows.append(_row(name, seq, indices, source, vo.poses, wall, vo.report, cpu=cpu))
        log(f"{name} {source}: {rows[-1]}")
    poses, spf = frame_to_frame_baseline(seq, indices)
    rows.append(_row(name, seq, indices, "frame-to-frame ORB+PnP (baseline)", poses, spf))
    log(f"{name} baseline: {rows[-1]}")
    if has_imu:
        from hawkstereo.mapping.build import MapConfig, build_map, prior_poses

        t0 = time.perf_counter()
        poses, _, _ = prior_poses(seq, "imu", indices)
        rows.append(_row(name, seq, indices, "imu", poses, (time.perf_counter() - t0) / len(indices)))
        if icp:  # the map's own ICP needs the depth of every frame: the fast preset keeps it cheap
            t0 = time.perf_counter()
            from hawkstereo.settings import PipelineSettings

            result = build_map(seq, MapConfig(pipeline=PipelineSettings(preset="fast"), poses="imu+icp"))
            spf = (time.perf_counter() - t0) / len(indices)
            rows.append(_row(name, seq, indices, "imu+icp", result.poses, spf, note="includes depth (fast preset)"))
        log(f"{name} imu: {rows[-2:]}")
    return rows


def map_rows(name: str, seq, log=print) -> list[dict]:
    """The map with each pose source on a sequence with true depth and trunks: median distance to the true
    surface and trunks matched (the fast preset's depth, the same for every source)."""
    from hawkstereo.bench.map import run_map
    from hawkstereo.mapping.evaluate import truth_cloud
    from hawkstereo.mapping.inertial import imu_problem

    if not seq.depth_paths or seq.truth_poses is None:
        return []
    truth = truth_cloud(seq, max_depth_m=15.0)
    sources = ["gt", "vo"] + (["vio"] if not imu_problem(seq) else []) + (["imu", "imu+icp"] if seq.imu else [])
    rows = []
    for poses in sources:
        _, summary, _ = run_map(
            seq, ("fast", "fast", None, None, None), poses, trunks=bool(seq.trunks_path), truth_xyz=truth
        )
        score = summary.get("trunks", {}).get("score") or {}
        surface = summary.get("surface_distance", {})
        rows.append(
            {
                "sequence": name,
                "poses": poses,
                "surface_median_m": surface.get("median_m"),
                "surface_p90_m": surface.get("p90_m"),
                "trunks_matched": score.get("matched"),
                "trunks_visible": score.get("truth_visible"),
                "ate_m": summary.get("pose_error", {}).get("ate_translation_m", {}).get("rmse"),
            }
        )
        log(f"{name} map with {poses}: {rows[-1]}")
    return rows


def rendered_sequences(cache: Path) -> list[Path]:
    root = Path(cache) / "map_sequences"
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if (p / "poses.csv").is_file() and (p / "left").is_dir())


MAP_ROWS_MAX_FRAMES = 60  # the map rows run the depth pipeline on every frame for five sources: not on the loops


def run_bench(
    out: Path,
    data_root: Path,
    cache: Path,
    docs: Path | None,
    *,
    icp: bool = True,
    extra=(),
    log=print,
    real: bool = True,
    paths=PATH_CASES,
    map_sequences: bool = False,
    keep: dict | None = None,
) -> dict:
    """Measure the chosen sequences; rows of sequences not measured now are kept from ``keep`` (the committed
    payload), each with the date it was measured, so one group can be rerun without the others."""
    from hawkstereo.report import environment, write_results
    from hawkstereo.sequences import open_sequence

    now = environment().get("date_utc")
    rows, missing, rendered, maps = [], [], {}, []
    for name, folder in REAL if real else ():
        path = Path(data_root) / folder
        if not path.exists():
            missing.append(str(path))
            continue
        rows += run_sequence(name, open_sequence(path), log, icp=icp)
    sequences = [(p, True) for p in (*(rendered_sequences(cache) if map_sequences else []), *map(Path, extra))]
    # the 4-spp check measures tracking only: no map rows
    sequences += [(ensure_path_sequence(case, cache), case != SPP_CASE) for case in paths]
    for path, with_maps in sequences:
        seq, name = open_sequence(path), f"rendered {Path(path).name}"
        rows += run_sequence(name, seq, log, icp=icp)
        rendered[name] = _render_settings(path)
        if with_maps and len(seq) <= MAP_ROWS_MAX_FRAMES:
            maps += map_rows(name, seq, log)
    rows = [{**asdict(r), "measured_utc": now} for r in rows]
    payload = merge(
        {"rows": rows, "missing": missing, "anchors": [list(a) for a in ANCHORS], "rendered": rendered, "maps": maps},
        keep,
        keep_sources=() if icp else ("imu+icp",),  # --no-icp: a remeasured sequence keeps its committed imu+icp
    )
    payload = {"environment": environment(), **payload}
    md = markdown(payload)
    write_results(out, "bench_odometry", payload, md)
    if docs is not None:  # the committed copy: docs/odometry.md is markdown(docs/bench_odometry.json)
        write_results(docs, "bench_odometry", payload, md)
        (Path(docs) / "bench_odometry.md").replace(Path(docs) / "odometry.md")
    return payload


def merge(new: dict, old: dict | None, keep_sources=()) -> dict:
    """``new`` with the rows, maps and render notes of every sequence it did not measure taken from ``old``
    (their ``measured_utc`` kept, or ``old``'s date for rows from before the field); the order: old
    sequences first, in their order, a remeasured one in its old place. ``keep_sources``: pose sources
    skipped this time (``--no-icp``): a remeasured sequence keeps its old rows of them, with their date."""
    if not old:
        return new
    date = old.get("environment", {}).get("date_utc")
    fresh = {r["sequence"] for r in new["rows"]}
    measured = {(r["sequence"], r["source"]) for r in new["rows"]}
    rows, placed = [], set()
    for r in old.get("rows", []):
        if r["sequence"] in fresh:
            if r["sequence"] not in placed:
                rows += [x for x in new["rows"] if x["sequence"] == r["sequence"]]
                placed.add(r["sequence"])
            if r["source"] not in keep_sources or (r["sequence"], r["source"]) in measured:
                continue
        rows.append({**r, "measured_utc": r.get("measured_utc") or date})
    rows += [x for x in new["rows"] if x["sequence"] not in placed]
    mapped = {m["sequence"] for m in new["maps"]}
    maps = [m for m in old.get("maps", []) if m["sequence"] not in fresh and m["sequence"] not in mapped]
    rendered = {k: v for k, v in old.get("rendered", {}).items() if k not in fresh}
    return {**new, "rows": rows, "maps": maps + new["maps"], "rendered": {**rendered, **new["rendered"]}}


def _render_settings(path: Path) -> dict:
    """What a rendered sequence is (from its sequence.json), for the report."""
    import json

    info_path = Path(path) / "sequence.json"
    if not info_path.is_file():
        return {}
    info = json.loads(info_path.read_text())
    keep = ("frames", "duration_s", "size", "spp", "lighting", "planting", "seed")
    return {
        **{k: info[k] for k in keep if k in info},
        "path": info.get("path", "turn"),  # the hover turn's sequence.json has no path field
        "trajectory": info.get("trajectory", {}),
    }


# ---------------------------------------------------------------- report (a pure function of the payload)

COLUMNS = [
    ("sequence", "sequence"),
    ("source", "pose source"),
    ("frames", "frames"),
    ("size", "size"),
    ("path_m", "path m"),
    ("ate_m", "ATE m (SE3)"),
    ("ate_pct", "ATE % path"),
    ("ate_anchored_m", "ATE m (start)"),
    ("ate_anchored_deg", "ATE deg (start)"),
    ("start_offset_deg", "start offset deg"),
    ("rpe_m", "RPE m/frame"),
    ("rpe_rot_deg", "RPE deg/frame"),
    ("s_per_frame", "s/frame"),
    ("cpu_s_per_frame", "CPU s/frame"),
    ("keyframes", "keyframes"),
    ("losses", "losses"),
    ("loops_accepted", "loops acc."),
    ("loops_rejected", "loops rej."),
    ("loops_true", "loops true"),
    ("measured_utc", "measured"),
]
PATH_SOURCES = ("imu", "imu+icp", "vo (no loops)", "vo", "vio (no loops)", "vio")
TARGET_PCT = {"loops": 0.5, "no loops": 1.0}  # the targets on the synthetic paths, % of the distance
TARGET_TURN_M = 0.04  # on the hover-turn-and-move sequences
TARGET_MAP_RATIO, TARGET_MAP_TRUNKS = 1.5, 0.8  # the map with vio poses: median surface distance, trunks matched


def path_table(payload: dict) -> list[dict]:
    """One row per rendered path case: ATE m and % of the path for each pose source."""
    out = []
    for name, info in payload.get("rendered", {}).items():
        got = {r["source"]: r for r in payload["rows"] if r["sequence"] == name}
        if not got:
            continue
        first = next(iter(got.values()))
        row = {
            "sequence": name,
            "path": info.get("path", "turn"),
            "lighting": info.get("lighting"),
            "frames": first["frames"],
            "path_m": first["path_m"],
        }
        for source in PATH_SOURCES:
            r = got.get(source)
            row[source] = (
                "n/a"
                if r is None or r["ate_m"] is None
                else f"{r['ate_m']:.3f} ({r['ate_pct']:.2f} %)"
                if r["ate_pct"] is not None
                else f"{r['ate_m']:.3f}"
            )
        speeds = [got[s]["s_per_frame"] for s in ("vo (no loops)", "vio (no loops)") if s in got]
        row["s_per_frame"] = max(speeds) if speeds else None
        out.append(row)
    return out


def spp_line(payload: dict) -> str:
    """The noon turn at 4 and at 8 spp (one render each): the no-loops odometries' ATE."""
    a, b = f"rendered {SPP_CASE.name}", f"rendered {PATH_CASES[0].name}"
    got = {(r["sequence"], r["source"]): r["ate_m"] for r in payload["rows"]}
    parts = [
        f"{src} {got[(a, src)]:.3f} m at 4 spp against {got[(b, src)]:.3f} m at 8 spp"
        for src in ("vo (no loops)", "vio (no loops)")
        if got.get((a, src)) is not None and got.get((b, src)) is not None
    ]
    return "on the noon turn (one render each) " + ", ".join(parts) if parts else "not measured"


def path_verdicts(payload: dict) -> str:
    """Each rendered path against the issue's targets: with loop closure (vo, vio) at most 0.5 % of the distance,
    without (the no-loops rows) 1 %; the hover turn at most 0.04 m."""
    lines = []
    for name, info in payload.get("rendered", {}).items():
        got = {r["sequence"]: r for r in payload["rows"] if r["sequence"] == name}
        if not got:
            continue
        for source in ("vo", "vio", "vo (no loops)", "vio (no loops)"):
            r = next((x for x in payload["rows"] if x["sequence"] == name and x["source"] == source), None)
            if r is None or r["ate_m"] is None:
                continue
            if info.get("path", "turn") == "turn":
                ok, target = r["ate_m"] <= TARGET_TURN_M, f"{TARGET_TURN_M} m"
            else:
                limit = TARGET_PCT["no loops" if "no loops" in source else "loops"]
                ok, target = r["ate_pct"] is not None and r["ate_pct"] <= limit, f"{limit} % of the distance"
            pct = f" = {r['ate_pct']:.2f} %" if r["ate_pct"] is not None else ""
            # a with-loops row meets its target whether or not a loop was closed: say how many were
            loops = f", {r['loops_accepted']} loop(s) accepted" if r.get("loops_accepted") is not None else ""
            lines.append(
                f"- {name}, {source}: ATE {r['ate_m']:.3f} m{pct} of {r['path_m']:.1f} m: "
                f"{'meets' if ok else 'misses'} the target ({target}{loops if 'no loops' not in source else ''})"
            )
    return "\n".join(lines)


def map_verdicts(payload: dict) -> str:
    """Each map with the odometry's poses against the issue's target: its median distance to the true surface at
    most 1.5x the truth-pose map's, and at least 80 % of the truth-pose map's matched trunks (asked of vio; vo
    is held to the same)."""
    maps = payload.get("maps", [])
    truth = {m["sequence"]: m for m in maps if m["poses"] == "gt" and m.get("surface_median_m")}
    lines = []
    for m in maps:
        gt = truth.get(m["sequence"])
        if gt is None or m["poses"] not in ("vo", "vio") or m.get("surface_median_m") is None:
            continue
        ratio = m["surface_median_m"] / gt["surface_median_m"]
        trunks_ok = (
            not gt.get("trunks_matched") or (m.get("trunks_matched") or 0) >= TARGET_MAP_TRUNKS * gt["trunks_matched"]
        )
        ok = ratio <= TARGET_MAP_RATIO and trunks_ok
        lines.append(
            f"- {m['sequence']}, {m['poses']}: surface median {ratio:.2f}x the truth-pose map's, trunks "
            f"{m.get('trunks_matched')} of its {gt.get('trunks_matched')}: {'meets' if ok else 'misses'} the target "
            f"({TARGET_MAP_RATIO:g}x, {TARGET_MAP_TRUNKS:.0%} of the trunks)"
        )
    return "\n".join(lines)


def markdown(payload: dict) -> str:
    from hawkstereo.report import markdown_table

    rows = payload["rows"]
    env = payload.get("environment", {})
    table = markdown_table(rows, [c for c, _ in COLUMNS], [h for _, h in COLUMNS], digits=3)
    anchors = markdown_table(
        [{"system": n, "ate": a} for n, a in payload["anchors"]],
        ["system", "ate"],
        ["system (published figure, full EuRoC sequences, NOT measured here)", "mean ATE m"],
        digits=3,
    )
    notes = "\n".join(f"- {r['sequence']}, {r['source']}: {r['note']}" for r in rows if r.get("note"))
    renders = "\n".join(
        f"- {name}: {info.get('frames')} frames over {info.get('duration_s')} s, {info.get('size')} px, "
        f"{info.get('spp')} spp, {info.get('planting')} planting, {info.get('lighting')}, seed {info.get('seed')}, "
        f"path {info.get('trajectory', {})}"
        for name, info in payload.get("rendered", {}).items()
    )
    verdict = _verdicts(rows)
    paths = markdown_table(
        path_table(payload),
        ["sequence", "path", "lighting", "frames", "path_m", *PATH_SOURCES, "s_per_frame"],
        ["sequence", "path", "lighting", "frames", "path m", *(f"{s} ATE m (%)" for s in PATH_SOURCES), "s/frame"],
        digits=3,
    )
    maps = markdown_table(
        payload.get("maps", []),
        ["sequence", "poses", "ate_m", "surface_median_m", "surface_p90_m", "trunks_matched", "trunks_visible"],
        [
            "sequence",
            "poses",
            "ATE m (start)",
            "map to true surface, median m",
            "p90 m",
            "trunks matched",
            "of visible",
        ],
        digits=3,
    )
    return f"""# Visual odometry: poses from the cameras themselves

Written by `hawkstereo bench odometry` from docs/bench_odometry.json (do not edit the tables by hand).
Machine: {env.get("processor", "?")}, {env.get("cpu_count", "?")} cores, shared with other jobs while measured
(times are upper bounds); measured {env.get("date_utc", "?")}.

## What `--poses vo` and `--poses vio` do

`mapping/odometry.py`: GFTT corners (sub-pixel) on the left image spread over an 8x5 grid, tracked frame to
frame by pyramidal KLT with a forward-backward check (1 px), each KLT started where the predicted pose puts the
landmark; each new landmark's depth from a KLT search into the right image on the same rectified row (within
1 px, positive disparity, forward-backward again); each frame's pose by `cv2.solvePnPRansac` (2 px) against the
landmarks' world points, refined by LM on the inliers; a keyframe when the median image motion since the last
one passes 25 px or fewer than 60 % of its landmarks are still tracked; at each keyframe a bundle adjustment
over the last 6 keyframes in GTSAM (`GenericStereoFactor3D`, Huber, Levenberg-Marquardt, the oldest keyframe
held). Frames between keyframes keep their pose relative to their keyframe, so later corrections carry to them.
Lost tracking (fewer than 15 PnP inliers) first tries a relocalisation by ORB + PnP against the last three
keyframes, else the frame takes a predicted pose (the IMU's under `vio`; constant velocity, with the gyro's
turn when there is an IMU, under `vo`) and a fresh keyframe; both are reported in `map.json`
(`odometry.tracking_losses`, `warnings`). No frame with texture enough to start: one line, exit 2.
`mapping/loops.py`: per keyframe its stereo corners, upright ORB descriptors at them, its image and a 40x24
"tiny image"; candidates are older keyframes (not the last 8) that the odometry can put at the same place
(predicted distance less 3 sigma of the chain's propagated uncertainty within half their median depth: the
orchard's rows repeat, and keyframes 4 m apart along an aisle verify as well as a revisit) and whose tiny
image correlates best (over horizontal shifts up to a fifth of the view) above 0.5; verified by guided
matching: from the pose of ORB matches (ratio 0.8, PnP-RANSAC) or the odometry's prediction, the candidate's
landmarks projected into the current image and tracked there by KLT from the candidate's image
(forward-backward checked), PnP-RANSAC on them, accepted when a fifth of the candidate's landmarks (at
least 20) are re-found; the pose refined by a two-keyframe stereo BA whose GTSAM marginal covariance (x4,
plus a floor) weights the loop in a GTSAM pose graph (`BetweenFactorPose3`); a loop that disagrees with the
odometry's prediction (under both covariances) or that the graph's solution cannot agree with (chi-square
99.9 %, 6 dof) is rejected and reported. "loops true": accepted loops whose measured relative pose is within
10 cm and 1 deg of the truth's. The world: the first true pose when the sequence has one
(`hawkstereo map`, so maps are scored in the truth's frame); else levelled by the accelerometer's gravity
where there is an IMU; else the first body frame. Here the ATE is after an SE(3) Umeyama alignment (evo), so
the start does not count.
With an IMU (`--poses vio`, what `auto` picks without truth when the IMU covers the frames at 50-5000 Hz) the
window also holds GTSAM `CombinedImuFactor`s between consecutive keyframes (`mapping/inertial.py`: preintegration
with the IMU's body as the navigation frame, the stereo factors seeing the camera through `T_body_camera`,
velocities and biases estimated, priors on the held keyframe), the IMU predicts every frame's pose, and its
factors span a tracking loss (the window is not cut there). Each time the heading has turned a quarter turn,
gravity and the accelerometer bias are re-estimated by a linear alignment of the last 60 keyframes' poses with the
IMU between them (`inertial.gravity_alignment`, as VINS-Mono initialises, the scale known from stereo) and the
whole state is turned level: the start is levelled by the accelerometer's mean, bias included, and a bias only
separates from a tilt once the rig turns (`odometry.gravity_alignments` in `map.json`). `vo` with an IMU uses it only to
level the start and to predict the gyroscope's turn.
A camera-IMU time offset the recording declares (`timeshift_cam_imu`, Kalibr's sign: IMU time = camera time +
offset, in `sequence.json` or a Kalibr `*camchain*.yaml`; EuRoC folders too) shifts every IMU look-up.
Bad input (`inertial.imu_problem`, `build.choose_poses`): where the IMU cannot serve `vio` (none, stamps that go
back, which the readers now answer by leaving the IMU out with the reason, a rate outside 50-5000 Hz, frame times
that go back, samples that do not cover the frames) `auto` takes `vo` and `map.json` says why; where no frame has
texture enough to track, `auto` takes the IMU's attitude (position held) with a warning, and with no IMU either
stops with one line (exit 2). Asked for by name, `vio` or `vo` refuses with that line instead.

## Measured

{table}
ATE (SE3): translation RMSE after the best SE(3) alignment (Umeyama, evo), the usual odometry figure; "% path"
of the true path length over the same frames. ATE (start): translation and rotation RMSE with the estimate's
first pose put on the truth's (what a map anchored at the start inherits; the SE(3) fit alone leaves the roll
about a straight drive, or every rotation of a rig at rest, free, so it gives no rotation figure).
"start offset": the angle between the start-anchored estimate's travel (first to last frame) and the
truth's, given when the rig moved over 1 m; on Karlsruhe it is mostly the camera's mounting on the INS,
which is not published (the reader assumes the camera looks along the INS heading), so there the
start-anchored figures and the RPE measure that assumption as much as the odometry.
RPE: frame to frame. `imu`: gyro attitude with position held (mapping/poses.py); `imu+icp`: the map's
translation-only ICP on that attitude, its time includes the depth of every frame (fast preset).
The baseline row is a frame-to-frame ORB + PnP-RANSAC odometry written in the benchmark (no keyframes, no BA,
no loops), measured on the same frames and metric; the issue quotes {BASELINE_QUOTED["ate_m"]} m for such an
odometry over {BASELINE_QUOTED["path_m"]:g} m of Karlsruhe.

{notes}

Rendered sequences (`hawkstereo synth sequence`, Mitsuba): the benchmark's synthetic paths (`PATH_CASES`,
rendered once into `CACHE/odometry_sequences/` by `ensure_path_sequence`, resumable) at 320x200 (`--scale 0.5`
of 400p) and 8 spp (a quarter of the pixels and of the samples docs/synth.md asks for depth), the loops at 4 spp
and without depth (they have no map rows), and the two rows again at the OAK-D's own 640x400 (`_full`), so that
all eight render within the hour of this shared 2-core machine that the issue allows (the 640x400 rows took under
3 minutes each on 2026-12-18's cores, a 320x200 one 42 s). Why the rows at 640x400: the map targets are the
camera's, and at 320x200 the odometry's scale drifts with the halved stereo precision: on the noon row 1.3 % (the
start-anchored position 0.15 m ahead after 11.6 m, along the travel; with the true disparity put in for the stereo
matches the same, without the bundle adjustment 0.07 m ahead; on the dusk row 0.06 m ahead with it and 0.12 m
behind without: a random walk of the scale, not a bias of one step; 2026-12-18, scratch), which alone takes that
map past 1.5x.
Does tracking need 8 spp? {spp_line(payload)}. Rows measured before the paths existed
name their sequence as given:
{renders or "- none found"}

## Synthetic paths

The hover turn (`--path turn`: a full yaw turn while moving 4 m, 1.2 m up), a ground robot along 12 m of one row
(`row`) and round the 47.6 m loop up one aisle, across the headland, back down the next and 3 m on past the
start (`loop`), each at noon and at dusk, moving at the first frame, with a BMI270-class IMU (docs/synth.md).
ATE after SE(3) alignment, and in % of the distance driven:

{paths}
{path_verdicts(payload) or "- no path measured"}
{_unmeasured(payload)}
The map with each pose source (`hawkstereo map`'s pipeline, fast preset for every source; the ATE here is the
map's own, start-anchored, as `map.json` reports it; "visible": true trunks with true surface seen within 15 m,
as `hawkstereo bench map` counts them):

{maps}
{map_verdicts(payload) or "- no map measured"}

Across sizes compare the ratios, not the medians: the truth-pose map of the noon row at 640x400 holds 185k
points at a median 0.066 m from the true surface (0.061 m within 2 m of the path, 0.073 m at 2-4 m), at
320x200 47k points at 0.035 m (91 % of them within 2 m of the path; 2026-12-18, scratch): the larger frames
reach farther and keep more of the 8-spp render's noisy foliage (docs/synth.md asks 32 spp for depth; why the
near points are worse too is not established). What the odometry adds is the difference (noon row, this run):
+0.002 m at 640x400 (vo and vio), +0.024 / +0.026 m at 320x200, with start-anchored ATE 0.024 / 0.039 m against
0.108 / 0.119 m. The trunk counts on the rows are a few trees (1-3 at 320x200): one tree is the dusk row's vio
miss.

{verdict}
## Anchors (quoted, not measured)

{anchors}
These are the systems' published figures over the full EuRoC sequences (minutes of flight); the micro cut
here is 1.5 s of a MAV that barely moves, so its row is no comparison with them.
{_missing(payload)}
## The IMU's body as the navigation frame (2026-12-18, scratch; not this page's run)

Until 2026-12-18 `vio`'s navigation frame was the camera, the IMU in it through GTSAM's `body_P_sensor`. From
the true state, a preintegrated 0.33 s step of the noise-free IMU of the disorderly mixed 1 m pass (a 0.1 m
lever arm) landed 1.1 mm and 6.5 mm/s off the truth; with the body as the navigation frame 0.01 mm and 0.08
mm/s: GTSAM's `body_P_sensor` carries the lever arm's centripetal acceleration, not its velocity (omega x r).
Against IMU factors weighted to under a millimetre a step, that pulled `vio` off `vo`'s track: with the
noise-free IMU its start-anchored RMSE there was 14.3 mm against `vo`'s 4.1 mm (9.9 mm with the body). Since
then the pose variables of an inertial window are the body's and its stereo factors see the camera through
`T_body_camera` (`tracking.bundle_adjust`; tests/test_odometry.py has the analytic case: 7.9 cm off in 1 s
with a 0.3 m arm the old way, 0.5 mm now). Measured with `benchmarks/vio_draws.py` (docs/vio_draws.md): every
rendered sequence of the cache with three fresh draws of its own IMU noise model on its `imu_truth.csv` (`vio`
with loops, SE(3) ATE): better in 28 of 45 runs, median ratio 0.87; the four 1 m passes 12 of 12 (disorderly
mixed 6.6 / 8.6 / 6.2 -> 4.5 / 6.3 / 4.3 mm), the two 3 m passes 1 of 6 (within 1 mm either way), the turns 6
of 9, the rows 8 of 12, the loops 1 of 6 (noon 47-56 -> 59-69 mm; all within their targets). An earlier form of
the script, drawing the noise in another order, gave 23 of the 39 runs without the 3 m passes (median 0.94).
This page's `vio` rows are the new form's.
- Tried and not kept: the held keyframe's bias prior at the sensor's zero offsets (20 mg, 0.5 deg/s) until a
  window has estimated it and 1 mg, 0.06 deg/s after: better in 27 of 39 at a median 0.79, but the early
  estimate stays (two tests fail: the blackout and the re-levelling of a tilted start); 0.4 mg and 0.024 deg/s
  after lost the loops (0.26-0.48 m); the accelerometer's alone, 24 of 39; each window's prior from the last
  window's GTSAM marginals: better on the rows and turns, worse on the 1 m passes and the loops (one draw,
  start-anchored, no loop closure).
  The gap left: with the noise-free IMU `vio` is still 2.4x `vo`'s start-anchored error on that pass. The held
  keyframe's prior is re-centred each window without marginalisation; a fixed-lag smoother that marginalises
  (GTSAM's `IncrementalFixedLagSmoother`) is the field's answer and the next thing to build.

## What the odometry's time is made of (cProfile, 2026-12-18, scratch; not this page's run)

On the renders nearly every frame is a keyframe: the paths are rendered at 2-10 frames a second, so the image
moves more than `keyframe_parallax_px` (25 px) between frames (the 36-frame 640x400 pass of `bench map`: 29
keyframes; the 120-frame loop: 120). A keyframe costs its windowed BA (GTSAM's optimize 40-51 ms for 6
keyframes and about 400 landmarks, 1300 stereo factors, plus 21 ms of building the graph), new corners (12 ms),
a stereo search (14 ms) and its loop-closure description (15 ms, 6 of them its PNG encode); every
frame its KLT searches (31 ms a frame with the stereo search's) and PnP-RANSAC. On the quiet machine:
114-129 ms a frame on the 640x400 pass (7.8-8.8 frames/s, 147-163 CPU ms),
98-124 ms on the 320x200 paths; on EuRoC's 20 Hz frames (1 keyframe in 30) 22 CPU ms a frame, 45 frames per
CPU-second (a MAV that barely moves). So the 10 frames/s target held where few frames are keyframes, not on
these sparse renders, on those cores (SGBM 3-way took 43 ms on the 640x480 OAK-D `desk` pair then, docs/cost.md of
05:49). On 2026-12-18 the same code on this machine's cores, quicker that morning (SGBM 3-way 21 ms on `desk`),
took 45-60 ms a frame on the 640x400 pass with 29 keyframes in 36 frames (17-22 frames/s, 58-76 CPU ms; `vio`
51-63 ms, 16-20 frames/s; three scratch runs at 06:55 and three of `benchmarks/odometry_speed.py` at 08:09-08:19,
2.1-3.6x SGBM 3-way's time on the pass's first frame): the target is met on those cores.
- GTSAM's optimize is single-threaded and holds the GIL (two BAs on two threads take as long as in turn), so the
  BA cannot overlap the next frame's tracking; 3 LM iterations instead of 5 converge the error as far (median
  181.3 against 181.2) but moved ATE by up to 2x on 3 of 5 vo paths (10 -> 18 mm on the noon turn) for -4 to
  +7 ms a frame (within the machine's noise): not taken.
- A bundle adjustment every second keyframe (`OdometryConfig.ba_every=2`, API only; the keyframes between keep
  their PnP pose until the next window, the last one is adjusted at the end), 2026-12-18, scratch: on the
  640x400 pass 128 against 148 ms a frame (0.86x, medians of 3 interleaved runs on a machine other sessions
  loaded), ATE 1.7 against 1.6 mm; on the five 320x200 paths above, vo / vio ATE in mm noon turn 17.4 / 13.6
  against 10.2 / 10.6, noon row 45.1 / 42.1 against 41.2 / 49.0, dusk row 12.3 / 11.8 against 10.0 / 17.9,
  noon loop 61.3 / 60.5 against 71.3 / 53.1, dusk turn 18.9 / 5.7 against 14.4 / 7.9: worse on 6 of 10, all
  within the targets. It does not reach 10 frames/s on the renders either; the default stays 1 (every keyframe),
  `ba_every=2` is there for a slow onboard computer that needs the frames more than the millimetres. A window of
  4 keyframes instead of 6 lost more (noon turn vo 10.2 -> 48.7 mm), and so did a BA over only the 200 landmarks
  seen most often in the window (about half; noon turn vo 918 mm, dusk turn vio 55.6 mm).
- Keyframe images stay PNG in memory for guided loop matching: as arrays they saved 9 ms a keyframe to encode
  and 4 to decode, but a long recording keeps every keyframe's image and PNG holds them in 0.44-0.57 of the raw
  bytes on real views (Karlsruhe, EuRoC, OAK-D; 0.70 on the renders). The reach gate of the loop search now
  takes each keyframe's median depth computed once and one batched eigvalsh: poses and reports identical
  (scratch A/B, 3 sequences x vo/vio).

## Not built yet

- `vio` starts from a gravity-levelled first pose and the keyframe velocities of its first steps; there is
  no separate visual-inertial initialisation (scale is known from stereo; a rig moving at the first frame
  levels on its mean specific force over the first 0.25 s, its accelerometer bias included, until the first
  quarter turn re-estimates gravity and the bias); the held keyframe's bias prior is re-centred each window
  (no marginalisation); a camera-IMU time offset is applied
  when the recording declares one (`timeshift_cam_imu`), never estimated; the frames of a blackout before the
  second keyframe keep constant-velocity guesses.
- `--poses auto` falls back to `imu` (with a warning in `map.json`) when the odometry finds no texture, never
  to `icp` (on frames with no texture the depth, and so ICP, has nothing either).
- Place recognition is a tiny image (no vocabulary) inside the odometry's reach: a loop after a drift larger
  than the chain's modelled uncertainty (2 % of each step, 3 mrad a step) is not looked for, and a revisit
  in the opposite direction is not recognised; a bag of words would choose among more candidates.
"""


def _verdicts(rows: list[dict]) -> str:
    lines = ["## Against the issue's targets", ""]
    for r in rows:
        if r["source"] not in ("vo (no loops)", "vio (no loops)") or r["ate_pct"] is None:
            continue
        lines.append(
            f"- {r['sequence']}, {r['source']}: ATE {r['ate_m']:.3f} m = {r['ate_pct']:.2f} % of {r['path_m']:.1f} m "
            f"(target without loops: 1 %{', Karlsruhe: 0.5 %' if 'Karlsruhe' in r['sequence'] else ''}); "
            f"{1 / r['s_per_frame']:.1f} frames/s at {r['size']} on this shared machine, "
            f"{1 / r['cpu_s_per_frame']:.1f} per CPU-second (target 10 frames/s at 640x400)"
        )
    base = {r["sequence"]: r for r in rows if r["source"].startswith("frame-to-frame")}
    for r in rows:
        b = base.get(r["sequence"])
        if r["source"] == "vo" and "Karlsruhe" in r["sequence"] and r["ate_m"] is not None:
            quoted = BASELINE_QUOTED["ate_m"]
            lines.append(
                f"- {r['sequence']}: vo {r['ate_m']:.3f} m is {'under' if r['ate_m'] < quoted else 'over'} the "
                f"issue's quoted {quoted} m of a frame-to-frame ORB + PnP odometry (its own metric, not re-measured)"
            )
        if r["source"] in ("vo", "vio") and r["ate_pct"] is not None and b is not None and b["ate_m"] is not None:
            better = "beats" if r["ate_m"] < b["ate_m"] else "does not beat"
            lines.append(
                f"- {r['sequence']}: {r['source']} {r['ate_m']:.3f} m {better} the frame-to-frame baseline "
                f"{b['ate_m']:.3f} m"
            )
    return "\n".join(lines) + "\n"


def _unmeasured(payload: dict) -> str:
    """The benchmark's path cases with no rows in this payload (a render or a run not done yet)."""
    left = [c.name for c in (*PATH_CASES, SPP_CASE) if f"rendered {c.name}" not in payload.get("rendered", {})]
    return f"\nPath cases not measured yet: {', '.join(left)}.\n" if left else ""


def _missing(payload: dict) -> str:
    if not payload.get("missing"):
        return ""
    return "\nNot found (rows left out): " + ", ".join(payload["missing"]) + "\n"


CASES_BY_NAME = {c.name: c for c in (*PATH_CASES, SPP_CASE)}


@click.command("odometry")
@data_option("folder holding the Karlsruhe and EuRoC sequences", "data_root")
@click.option(
    "--cache",
    "cache_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path(".hawkstereo_cache"),
    show_default=True,
    help="the synthetic paths are rendered into CACHE/odometry_sequences/ once (about an hour in all)",
)
@out_option("bench_odometry")
@docs_option("docs", "also write bench_odometry.json and odometry.md here")
@click.option("--no-icp", is_flag=True, help="skip imu+icp (it needs the depth of every frame)")
@click.option(
    "--sequence",
    "extra",
    multiple=True,
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="another sequence with truth poses (repeatable), e.g. one of `hawkstereo synth sequence`",
)
@click.option("--no-real", is_flag=True, help="skip Karlsruhe and EuRoC (their committed rows are kept)")
@click.option(
    "--case",
    "cases",
    multiple=True,
    type=click.Choice(sorted(CASES_BY_NAME)),
    help="measure only these synthetic cases (repeatable; default: every path case and the 4-spp check)",
)
@click.option("--no-paths", is_flag=True, help="skip the synthetic paths (their committed rows are kept)")
@click.option("--map-sequences", is_flag=True, help="also measure every sequence in CACHE/map_sequences/")
@click.option("--fresh", is_flag=True, help="do not keep the committed rows of sequences not measured now")
def bench_odometry_command(
    data_root, cache_dir, out, docs, no_icp, extra, no_real, cases, no_paths, map_sequences, fresh
):
    """ATE/RPE of imu, imu+icp, vo, vio (each with and without loops) and a frame-to-frame baseline on Karlsruhe,
    EuRoC and the synthetic paths (docs/odometry.md)."""
    import json

    paths = () if no_paths else tuple(CASES_BY_NAME[c] for c in cases) or (*PATH_CASES, SPP_CASE)
    committed = None if docs is None else Path(docs) / "bench_odometry.json"
    keep = json.loads(committed.read_text()) if committed is not None and committed.is_file() and not fresh else None
    payload = run_bench(
        out,
        data_root,
        cache_dir,
        docs,
        icp=not no_icp,
        extra=extra,
        log=lambda m: click.echo(m, err=True),
        real=not no_real,
        paths=paths,
        map_sequences=map_sequences,
        keep=keep,
    )
    click.echo(markdown(payload))
