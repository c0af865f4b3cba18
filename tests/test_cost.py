"""Issue 19 items 4 and 6: disparity without a calibration, outputs chosen by the user, a PLY written
without Open3D, and a `depth --preset fast` run that loads neither Open3D, matplotlib nor onnxruntime."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hawkstereo.cli import main
from hawkstereo.imageio import read_pfm

SRC = Path(__file__).resolve().parents[1] / "src"


@pytest.fixture()
def pair(motorcycle_dir):
    return motorcycle_dir


def _depth(pair, out, *extra, capsys):
    code = main(["depth", str(pair / "im0.png"), str(pair / "im1.png"), "--out", str(pair / out), *extra])
    _, err = capsys.readouterr()
    return code, err


def test_disparity_without_a_calibration_equals_the_calibrated_one(pair, motorcycle, capsys):
    """The matchers and checks read only the image size and the disparity range from a calibration, so
    with the calibration's range (70 px) the disparity is the same to the bit: tolerance 0."""
    assert motorcycle.calib.max_disparity == 70
    code, err = _depth(pair, "cal", "--preset", "fast", "--calib", str(pair / "calib.txt"), capsys=capsys)
    assert code == 0, err
    code, err = _depth(pair, "nocal", "--preset", "fast", "--max-disparity", "70", capsys=capsys)
    assert code == 0, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "depth and point clouds need a calibration" in lines[0]
    files = sorted(p.name for p in (pair / "nocal").iterdir())
    assert files == sorted(
        ["disparity.pfm", "disparity.png", "uncertainty_px.npy", "uncertainty_px.png", "summary.json", "manifest.json"]
    )
    with_calib, without = read_pfm(pair / "cal" / "disparity.pfm"), read_pfm(pair / "nocal" / "disparity.pfm")
    assert np.isfinite(without).mean() > 0.5
    np.testing.assert_array_equal(without, with_calib)
    summary = json.loads((pair / "nocal" / "summary.json").read_text())
    assert summary["calibration"] is None and summary["median_depth_m"] is None and summary["points"] is None
    assert "need a calibration" in summary["disparity_only"]
    sigma = np.load(pair / "nocal" / "uncertainty_px.npy")
    finite = np.isfinite(without)
    assert np.array_equal(np.isfinite(sigma), finite) and (sigma[finite] > 0).all()
    # --ndisp is the same option
    code, _ = _depth(pair, "ndisp", "--preset", "fast", "--ndisp", "70", capsys=capsys)
    assert code == 0
    np.testing.assert_array_equal(read_pfm(pair / "ndisp" / "disparity.pfm"), with_calib)


def test_max_disparity_sets_the_searched_range(pair, capsys):
    """Without a calibration and without --max-disparity the range is the image width / 8 (741 / 8 -> 96 px
    searched); --max-disparity 32 searches 32 px: nothing beyond it, and over a calibration it wins."""
    code, _ = _depth(pair, "r32", "--preset", "fast", "--max-disparity", "32", capsys=capsys)
    assert code == 0
    narrow = read_pfm(pair / "r32" / "disparity.pfm")
    assert np.nanmax(np.where(np.isfinite(narrow), narrow, np.nan)) < 32
    code, _ = _depth(pair, "c32", "--preset", "fast", "--max-disparity", "32", "--calib", str(pair / "calib.txt"),
                     capsys=capsys)  # fmt: skip
    assert code == 0
    np.testing.assert_array_equal(read_pfm(pair / "c32" / "disparity.pfm"), narrow)
    code, _ = _depth(pair, "default", "--preset", "fast", capsys=capsys)
    wide = read_pfm(pair / "default" / "disparity.pfm")
    assert code == 0 and np.nanmax(np.where(np.isfinite(wide), wide, np.nan)) > 70  # the bike's front is ~ 75 px


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--max-disparity", "741"], "--max-disparity 741 px is not below the image width 741 px"),
        (["--ndisp", "5000"], "--max-disparity 5000 px is not below the image width 741 px"),
        (["--outputs", "disparity,cloud"], "--outputs cloud needs a calibration"),
        (["--max-depth", "10"], "--max-depth needs a calibration"),
        (["--outputs", "disparity,mesh"], "unknown: mesh"),
    ],
)
def test_bad_ranges_and_outputs_are_one_line_exit_2(pair, capsys, extra, words):
    code, err = _depth(pair, "bad", *extra, capsys=capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and words in err, err
    assert not (pair / "bad").exists()


def test_a_calibrated_range_wider_than_the_image_is_one_line(pair, capsys):
    code, err = _depth(pair, "bad", "--calib", str(pair / "calib.txt"), "--max-disparity", "900", capsys=capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "not below the image width" in err


def test_outputs_choose_the_files(pair, capsys):
    code, _ = _depth(pair, "some", "--preset", "fast", "--calib", str(pair / "calib.txt"), "--outputs",
                     "disparity,depth", capsys=capsys)  # fmt: skip
    assert code == 0
    files = sorted(p.name for p in (pair / "some").iterdir())
    assert files == ["depth.npy", "depth_mm.png", "disparity.pfm", "manifest.json", "summary.json"]
    summary = json.loads((pair / "some" / "summary.json").read_text())
    assert summary["points"] is None and summary["median_depth_m"] > 1


def test_ply_without_open3d_reads_back_as_open3d_writes_it(tmp_path):
    import open3d as o3d

    from hawkstereo.geometry import PointCloud, write_cloud, write_ply

    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(500, 3)).astype(np.float32)
    colours = np.concatenate([rng.random((497, 3)), [[0.5, 0.1, 1.0], [0.002, 0.998, 0.5], [0, 1, 0.3]]])
    colours = colours.astype(np.float32)
    write_ply(tmp_path / "ours.ply", PointCloud(xyz, colours, np.zeros((500, 2), np.int32)))
    write_cloud(tmp_path / "open3d.ply", xyz, colours)
    ours, theirs = (o3d.io.read_point_cloud(str(tmp_path / f"{n}.ply")) for n in ("ours", "open3d"))
    np.testing.assert_array_equal(np.asarray(ours.points), np.asarray(theirs.points))
    np.testing.assert_array_equal(np.asarray(ours.colors), np.asarray(theirs.colors))
    assert (tmp_path / "ours.ply").stat().st_size == (tmp_path / "open3d.ply").stat().st_size - len("Open3D") + len(
        "hawkstereo"
    )


def test_the_outputs_quick_paths_write_the_same_bytes():
    """batch's writer builds the PLY straight from the pixels and the colour previews from OpenCV's BGR: the same
    bytes as the PointCloud route and `colourise` + `write_image`, on the bundled Motorcycle pair (grey and
    colour image, far pixels and holes), a float image (the general route) and an all-invalid map."""
    import cv2

    from hawkstereo.datasets import motorcycle_skimage
    from hawkstereo.geometry import cloud_ply_bytes, ply_bytes, point_cloud
    from hawkstereo.outputs import _colour_bgr, colourise
    from hawkstereo.pipeline import run_pipeline

    pair = motorcycle_skimage()
    result = run_pipeline(pair.left, pair.right, pair.calib, preset="fast")
    disparity = result.disparity
    assert 0.3 < disparity.density < 1  # holes and valid pixels both
    for image in (pair.left, pair.left_rgb, pair.left.astype(np.float32) / 255, None):
        data, n = cloud_ply_bytes(disparity, pair.calib, image)
        cloud = point_cloud(disparity, pair.calib, image)
        assert bytes(data) == ply_bytes(cloud) and n == len(cloud) > 1000
    empty = type(disparity)(np.full(disparity.shape, np.nan, np.float32), disparity.eta)
    assert cloud_ply_bytes(empty, pair.calib, pair.left) == (ply_bytes(point_cloud(empty, pair.calib)), 0)
    for values in (disparity.values, result.depth_sigma_m, empty.values):
        assert np.array_equal(cv2.cvtColor(_colour_bgr(values), cv2.COLOR_BGR2RGB), colourise(values))


HEAVY = ("open3d", "matplotlib", "onnxruntime")


def test_a_fast_depth_call_loads_no_heavy_library(pair):
    """A whole `depth --preset fast` run with every default output (PLY and PNG included), in a fresh
    interpreter: Open3D, matplotlib and onnxruntime are never imported."""
    code = (
        "import sys; from hawkstereo.cli import main; "
        f"rc = main(['depth', {str(pair / 'im0.png')!r}, {str(pair / 'im1.png')!r}, '--calib', "
        f"{str(pair / 'calib.txt')!r}, '--out', {str(pair / 'sub')!r}, '--preset', 'fast']); "
        f"print(rc, [m for m in {HEAVY!r} if m in sys.modules])"
    )
    env = {"PYTHONPATH": str(SRC), "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.strip().splitlines()[-1] == "0 []", out.stdout + out.stderr
    assert (pair / "sub" / "cloud.ply").is_file() and (pair / "sub" / "disparity.png").is_file()


def test_batch_writes_the_chosen_outputs_off_the_matching_thread(tmp_path, monkeypatch):
    """--outputs disparity: each frame folder holds disparity.pfm and frame.json only; a write that fails
    fails its frame (named in the summary) and the others are written; asking for more outputs redoes the
    frames (the outputs are in the settings hash)."""
    import threading

    import hawkstereo.outputs
    from hawkstereo.batch import run_batch
    from hawkstereo.settings import PipelineSettings, parse_outputs
    from test_batch import folder_sequence

    src = folder_sequence(tmp_path / "seq", n=5)
    settings = PipelineSettings(preset=None, matcher="bm", check_rectification=False)
    real, threads = hawkstereo.outputs.write_depth_outputs, set()

    def writer(out_dir, result, image, **kw):
        threads.add(threading.current_thread().name)
        if out_dir.name.startswith(".000003.staging-"):  # frame 3's staging folder (`outputs.output_set`)
            raise OSError(28, "No space left on device")
        return real(out_dir, result, image, **kw)

    monkeypatch.setattr(hawkstereo.outputs, "write_depth_outputs", writer)
    out = tmp_path / "out"
    summary = run_batch(src, out, settings, progress=False, outputs=parse_outputs("disparity"))
    assert (summary["done"], summary["failed"]) == (4, 1)
    assert summary["failures"][0]["index"] == 3 and "No space left" in summary["failures"][0]["error"]
    assert [r["index"] for r in summary["per_frame"]] == [0, 1, 2, 3, 4]
    assert threads and all(name.startswith("hawkstereo-writer") for name in threads)
    assert sorted(p.name for p in (out / "frames" / "000001").iterdir()) == [
        "disparity.pfm",
        "frame.json",
        "manifest.json",
    ]
    assert not (out / "frames" / "000003").exists()  # a failed write leaves no partial folder
    monkeypatch.undo()
    again = run_batch(src, out, settings, progress=False)  # every output now: every frame redone
    assert again["done"] == 5 and (out / "frames" / "000001" / "cloud.ply").is_file()


# ---------------------------------------------------------------- bench cost: summaries and the committed run


def test_cost_summaries_on_hand_written_rows():
    from hawkstereo.bench.cost import BatchRow, ProcessRow, StageRow, batch_rows, headline, verdict_summary

    rows = [
        {"view": "a", "kind": "rectified", "quick": "pass", "quick_stands": True, "quick_s": 0.02, "full": "pass",
         "full_s": 0.2},
        {"view": "b", "kind": "rectified", "quick": "unverified", "quick_stands": False, "quick_s": 0.04,
         "full": "pass", "full_s": 0.4},
        {"view": "a shifted +2 px", "kind": "shifted", "quick": "refused", "quick_stands": False, "quick_s": 0.03},
        {"view": "v", "kind": "raw", "quick": "pass", "quick_stands": True, "quick_s": 0.01, "full": "unverified",
         "full_s": 0.1},
    ]  # fmt: skip
    summary = verdict_summary(rows)
    assert summary["views"] == 4 and summary["by_kind"] == {"rectified": 2, "shifted": 1, "raw": 1}
    assert (summary["quick_stands"], summary["quick_stands_rectified"], summary["quick_stands_on_bad_variants"]) == (
        2,
        1,
        0,
    )
    assert summary["disagreements"] == ["v"]  # the quick look passed what the full check could not judge
    assert summary["verdicts"] == {
        "rectified": {"pass": 2},
        "shifted": {"to the full check": 1},
        "raw": {"pass": 1},
    }
    assert summary["rectified_quick_ms_median"] == pytest.approx(30.0)
    assert summary["rectified_full_ms_median"] == pytest.approx(300.0)
    stages = [
        StageRow("OpenCV SGBM 3-way compute", 40.0, 1.0),
        StageRow("fast pipeline, no check (a batch frame)", 90.0, 2.25),
        StageRow("hawk pipeline, no check", 100.0, 2.5),
        StageRow("rectification check (quick look first)", 10.0, 0.25),
        StageRow("rectification check, full 640 px (before)", 410.0, 10.25),
    ]
    processes = [ProcessRow("plain OpenCV script", 0.5, 1.0), ProcessRow("depth --preset fast", 0.9, 1.8)]
    batches = batch_rows({"pipeline alone (read + run_pipeline)": 10.0, "batch --preset fast (every output)": 8.0})
    assert batches[1] == BatchRow("batch --preset fast (every output)", 8.0, 0.8)
    assert headline(stages, processes, batches) == {
        "fast_process_vs_plain": 1.8,
        "hawk_vs_sgbm3way": 2.5,
        "batch_vs_pipeline": 0.8,
        "check_share": 0.1,
        "check_share_before": 410.0 / 500.0,
    }


def test_cost_page_and_readme_are_the_committed_run():
    from hawkstereo.bench.cost import markdown

    root = Path(__file__).resolve().parents[1]
    payload = json.loads((root / "docs" / "bench_cost.json").read_text())
    assert markdown(payload) == (root / "docs" / "cost.md").read_text()
    h, v = payload["headline"], payload["verdicts"]
    assert v["disagreements"] == [] and v["quick_stands_on_bad_variants"] == 0
    readme = " ".join((root / "README.md").read_text().split())
    assert (
        f"`depth --preset fast` takes {h['fast_process_vs_plain']:.2f}x the whole-process time of a plain OpenCV "
        f"SGBM 3-way script" in readme
    )
    lean = next(r for r in payload["processes"] if r["label"] == "depth --preset fast --outputs disparity,png")
    assert f"{lean['ratio_to_plain']:.2f}x with `--outputs disparity,png`" in readme
    assert f"the rectification check {100 * h['check_share']:.0f} % of a `fast` call's pipeline" in readme
    assert f"(before: {100 * h['check_share_before']:.0f} %)" in readme
    assert f"`batch --preset fast` {h['batch_vs_pipeline']:.2f}x the pipeline's frames/s" in readme
    assert f"`hawk` {h['hawk_vs_sgbm3way']:.2f}x SGBM 3-way in one process" in readme


def test_the_timed_processes_cache_their_bytecode_as_an_install_does(tmp_path, monkeypatch):
    from hawkstereo.bench.cost import process_env

    monkeypatch.setenv("PYTHONDONTWRITEBYTECODE", "1")
    env = process_env(tmp_path / "pycache")
    assert "PYTHONDONTWRITEBYTECODE" not in env and env["PYTHONPYCACHEPREFIX"] == str(tmp_path / "pycache")
    assert Path(env["PYTHONPATH"], "hawkstereo", "cli.py").is_file()  # this source tree
    subprocess.run([sys.executable, "-c", "import hawkstereo.presets"], check=True, env=env)
    assert list((tmp_path / "pycache").rglob("presets*.pyc"))  # written once, read by every later run
