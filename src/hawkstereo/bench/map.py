"""`hawkstereo bench map`: how good the fused map is (docs/map.md).

Cases -> runs -> summary -> report:
- synthetic sequences (Mitsuba orchards with exact truth; the rig travels 4 m while it turns):
  orderly and disorderly planting, noon and mixed light, a 3 m UAV and a 1 m low pass under the
  crowns. Per method: distance from the map to the true surface, points, horizontal view of one
  frame and of the map, trunks against truth (the paper's Tables 6-7), time;
- pose sources on the synthetic sequences: truth, IMU attitude, IMU + ICP (evo ATE/RPE);
- EuRoC and Karlsruhe (default preset): consistency of each frame with the map before it, per pose source;
- scale (default preset): time and peak memory for 10, 30, 100 frames, each in its own process.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import click
import numpy as np

from hawkstereo.bench import data_option, out_option
from hawkstereo.errors import HawkStereoError
from hawkstereo.options import cache_option


@dataclass(frozen=True)
class SequenceCase:
    planting: str
    lighting: str
    height_m: float
    frames: int = 36
    move_m: float = 4.0
    seed: int = 1
    depth: bool = True
    # 32, not the renderer's 4: at 4 spp the Monte Carlo noise (different in the two views) dominated the
    # frames (Raw's median distance to the surface 6.5 cm against 2.6 cm at 32 spp; docs/map.md)
    spp: int = 32

    @property
    def name(self) -> str:
        return f"{self.planting}_{self.lighting}_h{self.height_m:g}_f{self.frames}_spp{self.spp}"


# the two heights alternate, so a run stopped part-way (a sequence costs about 15 minutes to render at 32 spp
# on 2 idle cores) has checkpointed both the UAV and the ground pass
SYNTHETIC = tuple(
    SequenceCase(p, light, h, seed=1 if h == 3.0 else 2)
    for p in ("orderly", "disorderly")
    for light in ("noon", "mixed")
    for h in (3.0, 1.0)
)
# the scale rows measure time and memory, not accuracy: 4 spp renders them in a fifth of the time
SCALE_CASE = SequenceCase("orderly", "noon", 3.0, frames=100, seed=0, depth=False, spp=4)
SCALE_FRAMES = (10, 30, 100)
METHODS = (  # (name, preset, enhance, upscale, fovea_px); matcher SGBM unless the preset says otherwise
    ("Raw", None, "none", "none", None),
    ("HEHDR+HESR", None, "hehdr", "hesr", None),
    ("HEHDR+HESR fovea", None, "hehdr", "hesr", 8.0),
    ("SR+HE", None, "he", "srresnet", None),
    ("hawk preset (default)", "hawk", None, None, None),
)
POSES = ("gt", "imu", "imu+icp", "vo", "vio")
REAL = (
    ("EuRoC V1_01 (micro)", "euroc_V1_01_easy_micro", ("gt", "imu", "imu+icp")),
    ("Karlsruhe 2010_03_09_0023", "karlsruhe_2010_03_09_drive_0023", ("gt", "gt+icp")),
)


def ensure_sequence(case: SequenceCase, cache: Path) -> Path:
    """The rendered sequence of a case, rendered once into CACHE/map_sequences/NAME."""
    from hawkstereo.synth.sequence import rendered_once

    return rendered_once(Path(cache) / "map_sequences" / case.name, case, cache)


def run_map(seq, method: tuple, poses: str, *, trunks: bool, truth_xyz, consistency: bool = False) -> tuple:
    from hawkstereo.mapping.build import MapConfig, build_map
    from hawkstereo.mapping.clouds import max_range_m
    from hawkstereo.mapping.report import map_summary
    from hawkstereo.settings import PipelineSettings

    name, preset, enhance, upscale, fovea = method
    stages = PipelineSettings(preset=preset, enhance=enhance, upscale=upscale, fovea_px=fovea)
    config = MapConfig(pipeline=stages, poses=poses, consistency=consistency)
    result = build_map(seq, config)
    native_reach = max_range_m(seq.calib, config.gate)  # Raw's reach: the common range of every method
    summary, found = map_summary(seq, result, trunks=trunks, truth_xyz=truth_xyz, common_range_m=native_reach)
    from hawkstereo.mapping.occupancy import occupancy_summary

    summary["occupancy"], _ = occupancy_summary(seq, result)
    return result, summary, found


def synthetic_row(case: SequenceCase, method: str, poses: str, summary: dict) -> dict:
    row = {
        "sequence": case.name,
        "planting": case.planting,
        "lighting": case.lighting,
        "height_m": case.height_m,
        "method": method,
        "poses": poses,
        "points": summary["points_in_map"],
        "points_per_frame": summary["points_per_frame"]["median"],
        "hfov_frame_deg": summary["hfov_deg"]["frame_measured"],
        "hfov_map_deg": summary["hfov_deg"]["map_measured"],
        "time_s": summary["timings_s"]["total"],
        "frames": summary["frames_used"],
    }
    surface = summary.get("surface_distance", {})
    common = summary.get("surface_distance_common", {})
    row.update(
        surface_median_m=surface.get("median_m"),
        surface_p90_m=surface.get("p90_m"),
        common_median_m=common.get("median_m"),
        common_p90_m=common.get("p90_m"),
        common_points=common.get("points"),
    )
    score = summary.get("trunks", {}).get("score")
    if score:
        row.update(
            trunks_visible=score["truth_visible"],
            trunks_matched=score["matched"],
            trunk_detection_rate=score["detection_rate"],
            trunk_false_positives=score["false_positives"],
            trunk_error_median_m=score["position_error_m"]["median"],
            trunk_error_p90_m=score["position_error_m"]["p90"],
        )
        targets = score.get("targets")
        if targets:  # issue 18's population and measures (`trunks.score_trunks`)
            row.update({f"trunk_target_{k}": v for k, v in targets.items() if k != "near_path_m"})
    occupancy = summary.get("occupancy", {}).get("score")
    if occupancy:  # the grid against the grid of the sequence's exact depth (occupancy.py; rows only: the tables
        # in docs/map.md are the report of the committed rows, which predate it)
        row.update(
            free_called_free=occupancy["free_called_free"],
            occupied_called_occupied=occupancy["occupied_called_occupied"],
            trunks_called_occupied=occupancy.get("trunks_called_occupied"),
        )
    pose = summary.get("pose_error")
    if pose:
        row.update(
            ate_m=pose["ate_translation_m"]["rmse"],
            ate_deg=pose["ate_rotation_deg"]["rmse"],
            rpe_m=pose["rpe_translation_m"]["rmse"],
            rpe_deg=pose["rpe_rotation_deg"]["rmse"],
        )
    return row


def consistency_row(name: str, poses: str, summary: dict) -> dict:
    values = [
        f["consistency"] for f in summary["frames"] if "consistency" in f and np.isfinite(f["consistency"]["median_m"])
    ]
    icp = [f["icp"]["accepted"] for f in summary["frames"] if "icp" in f]
    row = {
        "sequence": name,
        "poses": poses,
        "frames": summary["frames_used"],
        "points": summary["points_in_map"],
        "residual_median_m": float(np.median([v["median_m"] for v in values])) if values else None,
        "residual_p90_m": float(np.median([v["p90_m"] for v in values])) if values else None,
        "overlap": float(np.median([v["overlap"] for v in values])) if values else None,
        "icp_accepted": f"{sum(icp)}/{len(icp)}" if icp else "",
        "time_s": summary["timings_s"]["total"],
    }
    pose = summary.get("pose_error")
    if pose:
        row.update(ate_m=pose["ate_translation_m"]["rmse"], ate_deg=pose["ate_rotation_deg"]["rmse"])
    return row


def scale_row(sequence: Path, frames: int, out: Path) -> dict:
    """One `hawkstereo map` process over the first ``frames`` frames: its mapping time and peak memory."""
    target = out / f"scale_{frames}"
    cmd = [
        sys.executable,
        "-m",
        "hawkstereo.cli",
        "map",
        str(sequence),
        "--out",
        str(target),
        "--frames",
        f"0:{frames}",
        "--no-progress",
    ]
    start = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise HawkStereoError(f"scale run over {frames} frames failed: {done.stderr.strip()[-300:]}")
    summary = json.loads((target / "map.json").read_text())
    return {
        "frames": frames,
        "mapping_s": summary["timings_s"]["total"],
        "process_s": wall,
        "per_frame_s": summary["timings_s"]["total"] / frames,
        "peak_memory_mb": summary["peak_memory_mb"],
        "map_mb": summary["map_bytes"] / 2**20,
        "points": summary["points_in_map"],
        "voxels_total": summary["voxels_total"],
    }


# ---------------------------------------------------------------- summary and report


METHOD_COLUMNS = (  # (row key, table header): one list, so header and cells cannot drift apart
    ("sequence", "sequence"),
    ("method", "method"),
    ("points", "map points"),
    ("points_per_frame", "points/frame"),
    ("hfov_frame_deg", "HFOV frame"),
    ("hfov_map_deg", "HFOV map"),
    ("surface_median_m", "to surface median (m)"),
    ("surface_p90_m", "p90 (m)"),
    ("common_median_m", "common range median (m)"),
    ("common_p90_m", "p90 (m)"),
    ("trunks_matched", "trunks matched"),
    ("trunks_visible", "of visible"),
    ("trunk_error_median_m", "trunk error median (m)"),
    ("trunk_error_p90_m", "p90 (m)"),
    ("trunk_false_positives", "false trunks"),
    ("time_s", "time (s)"),
)
MEAN_KEYS = (
    "surface_median_m",
    "surface_p90_m",
    "common_median_m",
    "common_p90_m",
    "points",
    "hfov_map_deg",
    "trunk_detection_rate",
    "trunk_error_median_m",
    "time_s",
)
POSE_KEYS = ("sequence", "poses", "ate_m", "ate_deg", "rpe_m", "rpe_deg", "surface_median_m", "surface_p90_m")
POSE_TRUNK_KEYS = ("trunks_matched", "trunks_visible")  # rows before 2026-12-17 scored no trunks off truth poses
REAL_KEYS = (
    "sequence",
    "poses",
    "frames",
    "points",
    "residual_median_m",
    "residual_p90_m",
    "overlap",
    "icp_accepted",
    "ate_m",
    "ate_deg",
    "time_s",
)
SCALE_KEYS = ("frames", "mapping_s", "process_s", "per_frame_s", "peak_memory_mb", "map_mb", "points", "voxels_total")
TRUNK_RANGE_M = 8.0  # the paper's Tables 6-7 list the trunks within about this distance of the start point


def methods_table(rows: list[dict]) -> str:
    from hawkstereo.report import markdown_table

    return markdown_table(rows, [k for k, _ in METHOD_COLUMNS], [h for _, h in METHOD_COLUMNS], digits=3)


def method_means(rows: list[dict]) -> list[dict]:
    """Per method, the mean over sequences of each number (None where no sequence has one)."""
    out = []
    for method in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in rows if r["method"] == method]
        mean = {"method": method, "sequences": len(mine)}
        for k in MEAN_KEYS:
            vals = [r[k] for r in mine if r.get(k) is not None]
            mean[k] = float(np.mean(vals)) if vals else None
        out.append(mean)
    return out


def _trunk_cell(tree: dict) -> str:
    if tree["measured_distance_m"] is None:
        return "missed"
    return f"{tree['measured_distance_m']:.2f} ({tree['error_m']:+.2f}, {tree['error_pct']:.1f} %)"


def trunk_distance_table(tables_6_7: dict, within_m: float = TRUNK_RANGE_M) -> str:
    """Tables 6-7 side by side: per trunk within ``within_m`` of the start point (nearest first), each method's
    measured distance (error m, |error| %); then per method how many it measured, median and largest |error| %.
    ``tables_6_7``: "sequence, method" -> trunk score (`mapping.trunks`), all of one sequence."""
    from hawkstereo.report import markdown_table

    methods = {key.split(", ", 1)[-1]: {t["id"]: t for t in score["trees"]} for key, score in tables_6_7.items()}
    truth = {i: t["true_distance_m"] for trees in methods.values() for i, t in trees.items()}
    near = sorted((i for i, d in truth.items() if d <= within_m), key=lambda i: truth[i])
    headers = ["tree", "true distance (m)", *(f"{m} (m, %)" for m in methods)]
    rows = [
        dict(zip(headers, [i, f"{truth[i]:.2f}", *(_trunk_cell(trees[i]) for trees in methods.values())])) for i in near
    ]
    lines = []
    for m, trees in methods.items():
        errors = [abs(trees[i]["error_pct"]) for i in near if trees[i]["measured_distance_m"] is not None]
        stats = f", median |error| {np.median(errors):.1f} %, max {max(errors):.1f} %" if errors else ""
        lines.append(f"- {m}: {len(errors)} of {len(near)} trunks within {within_m:g} m measured{stats}")
    return markdown_table(rows, headers) + "\n" + "\n".join(lines) + "\n"


# issue 18's trunk targets (`trunks.NEAR_PATH_M`: the visible trunks within 10 m of the path) and the occupancy
# scores, per sequence and method: a table only where the rows carry them (rows before 2026-12-17 do not)
TARGET_COLUMNS = (
    ("sequence", "sequence"),
    ("method", "method"),
    ("trunk_target_visible", "trunks visible within 10 m"),
    ("trunk_target_matched", "matched"),
    ("trunk_target_recall", "recall (>= 0.6)"),
    ("trunk_target_precision", "precision (>= 0.9)"),
    ("trunk_target_position_error_median_m", "position error median m (<= 0.05)"),
    ("trunk_target_radius_error_median_m", "radius error median m (<= 0.02)"),
    ("free_called_free", "free called free"),
    ("occupied_called_occupied", "occupied called occupied"),
)


def targets_table(rows: list[dict]) -> str | None:
    from hawkstereo.report import markdown_table

    mine = [r for r in rows if "trunk_target_recall" in r]
    if not mine:
        return None
    return markdown_table(mine, [k for k, _ in TARGET_COLUMNS], [h for _, h in TARGET_COLUMNS], digits=3)


def pose_keys(rows: list[dict]) -> list[str]:
    return list(POSE_KEYS) + [k for k in POSE_TRUNK_KEYS if rows and all(k in r for r in rows)]


def report_markdown(payload: dict) -> str:
    from hawkstereo.mapping.trunks import trunks_markdown
    from hawkstereo.report import markdown_table

    md = [
        "# Map benchmark\n",
        "## Methods (truth poses)\n",
        methods_table(payload["methods"]),
        "\nMeans over sequences:\n",
        markdown_table(method_means(payload["methods"]), ["method", "sequences", *MEAN_KEYS], digits=3),
        "\n## Pose sources (Raw)\n",
        markdown_table(payload["poses"], pose_keys(payload["poses"]), digits=3),
    ]
    targets = targets_table(payload["methods"])
    if targets:
        md += ["\n## Trunk and occupancy targets (truth poses)\n", targets]
    if payload.get("tables_6_7"):
        sequence = next(iter(payload["tables_6_7"])).split(", ", 1)[0]
        md += [
            f"\n## Trunk distances from the start point within {TRUNK_RANGE_M:g} m, {sequence}\n",
            trunk_distance_table(payload["tables_6_7"]),
        ]
    for title, score in payload.get("tables_6_7", {}).items():
        md += [f"\n## Trunk distances from the start point, {title}\n", trunks_markdown(score)]
    if payload.get("real"):
        md += [
            "\n## Real sequences: consistency of each frame with the map before it\n",
            markdown_table(payload["real"], list(REAL_KEYS), digits=3),
        ]
    if payload.get("scale"):
        md += ["\n## Scale\n", markdown_table(payload["scale"], list(SCALE_KEYS))]
    return "\n".join(md)


def _synthetic_runs(payload: dict, case: SequenceCase, cache: Path, methods, shown, out: Path, log) -> None:
    """Every method with truth poses, then the other pose sources with the first method, on one sequence."""
    from hawkstereo.mapping.evaluate import truth_cloud
    from hawkstereo.mapping.report import write_map_outputs
    from hawkstereo.outputs import output_set
    from hawkstereo.sequences import open_sequence

    seq = open_sequence(ensure_sequence(case, cache))
    truth = truth_cloud(seq, max_depth_m=15.0)
    for method in methods:
        result, summary, found = run_map(seq, method, "gt", trunks=True, truth_xyz=truth)
        payload["methods"].append(synthetic_row(case, method[0], "gt", summary))
        log(f"{case.name} {method[0]}: {payload['methods'][-1]}")
        score = summary.get("trunks", {}).get("score")
        if case == shown[1] and score:
            payload["tables_6_7"][f"{case.name}, {method[0]}"] = score
        if method[0] in ("Raw", METHODS[-1][0]) and case in shown:
            slug = re.sub(r"[^A-Za-z0-9+]+", "_", method[0]).strip("_")
            # published whole, as `hawkstereo map` does: a stopped run's folder is replaced, not refused by rosbags
            with output_set(out / "maps" / f"{case.name}_{slug}") as staging:
                write_map_outputs(staging, seq, result, summary, found)
    for poses in POSES[1:]:
        _, summary, _ = run_map(seq, methods[0], poses, trunks=True, truth_xyz=truth)
        payload["poses"].append(synthetic_row(case, methods[0][0], poses, summary))
        log(f"{case.name} poses {poses}: {payload['poses'][-1]}")
    payload["poses"].append(next(r for r in payload["methods"] if r["sequence"] == case.name))


def _real_runs(data_root: Path, log) -> list[dict]:
    from hawkstereo.sequences import open_sequence

    rows = []
    for title, folder, sources in REAL:
        if not (data_root / folder).is_dir():
            log(f"skipped {title}: {data_root / folder} is absent")
            continue
        seq = open_sequence(data_root / folder)
        for poses in sources:
            _, summary, _ = run_map(seq, METHODS[-1], poses, trunks=False, truth_xyz=None, consistency=True)
            rows.append(consistency_row(title, poses, summary))
            log(f"{title} {poses}: {rows[-1]}")
    return rows


def source_hash() -> str:
    """A hash of the package's Python sources: rows made by other code are not resumed (`run_bench`)."""
    import hashlib

    import hawkstereo

    root = Path(hawkstereo.__file__).parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()[:16]


def _resumed(out: Path, log) -> dict | None:
    """The checkpoint in ``out`` (map.json, written after each sequence), if the same code made it."""
    import json

    from hawkstereo.errors import HawkStereoError

    saved = out / "map.json"
    if not saved.is_file():
        return None
    payload = json.loads(saved.read_text())
    made_by, now = payload.get("source_hash"), source_hash()
    if made_by != now:
        raise HawkStereoError(
            f"--resume: {saved} was made by other code (source hash {made_by}, now {now}); "
            "its rows would mix with this code's: run without --resume"
        )
    payload.pop("environment", None)
    log(f"resumed {saved}: {len(payload['real'])} real rows, {len(payload.get('cases', []))} sequences")
    return payload


def run_bench(
    out: Path,
    cache: Path,
    data_root: Path,
    *,
    cases=SYNTHETIC,
    methods=METHODS,
    scale: bool = True,
    resume: bool = False,
    log=print,
) -> dict:
    """Every table; with ``resume``, the real rows and sequences already in ``out``'s checkpoint are kept (only
    when the same code made them: `source_hash`), so a stopped run (hours of 32-spp renders) goes on."""
    from hawkstereo.report import write_results

    out = Path(out)
    payload = (_resumed(out, log) if resume else None) or {
        "methods": [],
        "poses": [],
        "real": [],
        "scale": [],
        "tables_6_7": {},
    }
    payload["source_hash"] = source_hash()
    shown = [cases[0], next((c for c in cases if c.height_m < 2), cases[-1])]  # maps and Tables 6-7 kept for these
    if not payload["real"]:
        payload["real"] = _real_runs(data_root, log)  # first: it needs no rendering
        write_results(out, "map", payload, report_markdown(payload))
    for case in cases:
        if any(r["sequence"] == case.name for r in payload["methods"]):
            continue  # resumed
        _synthetic_runs(payload, case, cache, methods, shown, out, log)
        payload["cases"] = [asdict(c) for c in cases if any(r["sequence"] == c.name for r in payload["methods"])]
        write_results(out, "map", payload, report_markdown(payload))  # checkpoint after each sequence
    if scale and not payload.get("scale"):
        path = ensure_sequence(SCALE_CASE, cache)
        payload["scale"] = [scale_row(path, n, out) for n in SCALE_FRAMES]
        log(f"scale: {payload['scale']}")
    write_results(out, "map", payload, report_markdown(payload))
    return payload


def _part(run, write, out_dir: Path, stem: str, command: str, **kwargs) -> None:
    """One part of the map benchmark with its own page (--nav, --dask, --fuse-cost): run, write, say where."""
    write(out_dir, run(log=lambda m: click.echo(m, err=True), **kwargs), command)
    click.echo(f"wrote {out_dir}/{stem}.json and .md")


@click.command("map")
@out_option("bench_map", dest="out_dir")
@cache_option("rendered sequences are kept here")
@data_option("folder holding the EuRoC and Karlsruhe sequences", "data_root")
@click.option("--quick", is_flag=True, help="one synthetic sequence, Raw and the fovea only, no scale runs")
@click.option("--no-scale", is_flag=True, help="skip the 10/30/100-frame runs")
@click.option(
    "--fuse-cost",
    "fuse_cost_voxels",
    type=float,
    default=None,
    metavar="VOXELS",
    help="only the per-frame fusion cost curve up to this many voxels (e.g. 1e7): map_fuse_cost.json/.md/.png",
)
@click.option("--nav", is_flag=True, help="only the engines, occupancy and real-recording checks: map_nav.json/.md")
@click.option("--dask", is_flag=True, help="only the map's depth in-process and on 1 and 2 Dask workers: map_dask.json")
@click.option(
    "--resume",
    is_flag=True,
    help="keep the rows of OUT/map.json (written after each sequence) if the same code made them; go on from there",
)
def bench_map_command(out_dir, cache_dir, data_root, quick, no_scale, fuse_cost_voxels, nav, dask, resume):
    """Map accuracy, trunks, pose sources, real-sequence consistency and scale (docs/map.md)."""
    if nav:
        from hawkstereo.bench.map_nav import run_nav, write_nav

        command = f"hawkstereo bench map --nav --data {data_root} --out {out_dir}"
        return _part(run_nav, write_nav, out_dir, "map_nav", command, data_root=data_root)
    if dask:
        from hawkstereo.bench.map_dask import run_dask, write_dask

        command = f"hawkstereo bench map --dask --data {data_root} --out {out_dir}"
        return _part(run_dask, write_dask, out_dir, "map_dask", command, data_root=data_root)
    if fuse_cost_voxels:
        from hawkstereo.bench.fuse_cost import run_fuse_cost, write_fuse_cost

        command = f"hawkstereo bench map --fuse-cost {fuse_cost_voxels:g} --out {out_dir}"
        return _part(
            run_fuse_cost, write_fuse_cost, out_dir, "map_fuse_cost", command, target_voxels=int(fuse_cost_voxels)
        )
    cases = SYNTHETIC[4:5] if quick else SYNTHETIC
    methods = (METHODS[0], METHODS[-1]) if quick else METHODS
    payload = run_bench(
        out_dir,
        cache_dir,
        data_root,
        cases=cases,
        methods=methods,
        scale=not (quick or no_scale),
        resume=resume,
        log=lambda m: click.echo(m, err=True),
    )
    click.echo(report_markdown(payload))
    click.echo(f"wrote {out_dir}/map.json and map.md")
