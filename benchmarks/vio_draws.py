"""`--poses vio` over fresh draws of each rendered sequence's IMU noise: one render, several IMUs.

    python benchmarks/vio_draws.py CACHE OUT_DIR [DRAWS] [--compare OTHER.json]

Why: the odometry's result on a path moves with small changes (a 0.3 % change of one prior's sigma moved the
dusk loop's ATE 59 -> 86 mm), so one run per sequence cannot tell two versions of `vio` apart. Every sequence
under CACHE/map_sequences and CACHE/odometry_sequences that has its noise-free IMU (`imu_truth.csv`) and its
noise model (`sequence.json` "imu_noise") gets DRAWS (default 3) new `imu.csv`s drawn from that model as
`synth.sequence.measured_imu` draws them (seeds 101, 102, ...), in a temporary folder beside links to its
frames; `vio` with loop closure runs on each (the bench's settings). Writes OUT_DIR/vio_draws.json and .md:
SE(3) ATE and start-anchored ATE per sequence and draw. With --compare (a vio_draws.json of another version of
the code, run on the same cache), the .md also says in how many runs this one is better and the median ratio.
"""

import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from hawkstereo.bench.odometry import _errors
from hawkstereo.mapping.odometry import estimate_trajectory
from hawkstereo.report import environment, markdown_table
from hawkstereo.sequences import open_sequence
from hawkstereo.synth.paths import ImuNoise
from hawkstereo.synth.sequence import imu_csv_text, measured_imu


def sequences(cache: Path) -> list[Path]:
    roots = [cache / "map_sequences", cache / "odometry_sequences"]
    return sorted(
        p for r in roots if r.is_dir() for p in r.iterdir() if (p / "imu_truth.csv").is_file() and (p / "left").is_dir()
    )


def draw_imu(source: Path, target: Path, seed: int) -> None:
    """``target``: links to ``source``'s files, with an imu.csv drawn anew from its noise model (the generator's
    own `measured_imu`)."""
    noise = ImuNoise(**json.loads((source / "sequence.json").read_text())["imu_noise"])
    truth = np.loadtxt(source / "imu_truth.csv", delimiter=",", skiprows=1)
    target.mkdir(parents=True)
    for f in source.iterdir():
        if f.name != "imu.csv":
            (target / f.name).symlink_to(f.resolve())
    imu = measured_imu(truth[:, 1:4], truth[:, 4:7], noise, np.random.default_rng(seed))
    (target / "imu.csv").write_text(imu_csv_text(truth[:, 0], imu["gyro"], imu["accel"]))


def run(cache: Path, draws: int) -> list[dict]:
    rows = []
    work = Path(tempfile.mkdtemp(prefix="vio_draws_"))
    try:
        for source in sequences(cache):
            for d in range(draws):
                folder = work / f"{source.name}_draw{d + 1}"
                draw_imu(source, folder, 101 + d)
                seq = open_sequence(folder)
                result = estimate_trajectory(seq, imu=True, vio=True, loops=True)
                e = _errors(seq, list(range(len(seq))), result.poses)
                rows.append(
                    {"sequence": source.name, "draw": d + 1, "ate_m": e["ate_m"], "ate_anchored_m": e["ate_anchored_m"]}
                )
                print(rows[-1], flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return rows


def comparison(rows: list[dict], other: list[dict]) -> str:
    theirs = {(r["sequence"], r["draw"]): r for r in other}
    pairs = [(r, theirs[r["sequence"], r["draw"]]) for r in rows if (r["sequence"], r["draw"]) in theirs]
    if not pairs:
        return "No run in common with the compared file."
    lines = []
    for key, name in (("ate_m", "SE(3) ATE"), ("ate_anchored_m", "start-anchored ATE")):
        ratio = np.array([a[key] / b[key] for a, b in pairs])
        lines.append(
            f"- {name}: this version better in {int((ratio < 1).sum())} of {len(pairs)} runs, median ratio "
            f"{np.median(ratio):.2f} (this / the other)"
        )
    return "\n".join(lines)


def main(cache: Path, out: Path, draws: int, compare: Path | None) -> None:
    rows = run(cache, draws)
    payload = {"environment": environment(), "draws": draws, "rows": rows}
    out.mkdir(parents=True, exist_ok=True)
    (out / "vio_draws.json").write_text(json.dumps(payload, indent=1))
    table = markdown_table(
        rows,
        ["sequence", "draw", "ate_m", "ate_anchored_m"],
        ["sequence", "draw", "SE(3) ATE m", "start-anchored ATE m"],
        digits=4,
    )
    extra = "" if compare is None else "\n\n" + comparison(rows, json.loads(compare.read_text())["rows"])
    (out / "vio_draws.md").write_text(
        f"# vio over {draws} draws of each sequence's IMU noise\n\n"
        f"`python benchmarks/vio_draws.py {cache} {out} {draws}`"
        f"{'' if compare is None else f' --compare {compare}'}; measured {payload['environment'].get('date_utc')}.\n\n"
        f"{table}{extra}\n"
    )
    print(f"wrote {out / 'vio_draws.json'} and .md")


if __name__ == "__main__":
    args = sys.argv[1:]
    other = None
    if "--compare" in args:
        i = args.index("--compare")
        other = Path(args[i + 1])
        del args[i : i + 2]
    if len(args) < 2:
        raise SystemExit(__doc__)
    main(Path(args[0]), Path(args[1]), int(args[2]) if len(args) > 2 else 3, other)
