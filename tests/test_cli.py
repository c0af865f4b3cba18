import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import shared
from hawkstereo.cli import main
from hawkstereo.imageio import read_disparity, write_image


def run(args, capsys):
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


def test_depth_writes_every_output(motorcycle_dir, tmp_path, capsys):
    out = tmp_path / "out"
    code, text, _ = run(
        [
            "depth",
            str(motorcycle_dir / "im0.png"),
            str(motorcycle_dir / "im1.png"),
            "--calib",
            str(motorcycle_dir / "calib.txt"),
            "--out",
            str(out),
            "--param",
            "block_size=7",
        ],
        capsys,
    )
    assert code == 0 and "points" in text
    for name in ("disparity.pfm", "disparity.png", "depth_mm.png", "depth.npy", "cloud.ply", "summary.json"):
        assert (out / name).is_file(), name
    disp = read_disparity(out / "disparity.pfm")
    depth = np.load(out / "depth.npy")
    summary = json.loads((out / "summary.json").read_text())
    import open3d as o3d

    cloud = o3d.io.read_point_cloud(str(out / "cloud.ply"))
    assert len(cloud.points) == summary["points"] == int(np.isfinite(depth).sum())
    assert 0.7 * disp.size < len(cloud.points) < disp.size
    # Motorcycle stands about 2-3 m from the rig
    assert 1.5 < np.nanmedian(depth) < 3.5
    import cv2

    mm = cv2.imread(str(out / "depth_mm.png"), cv2.IMREAD_UNCHANGED)
    assert mm.dtype == np.uint16 and abs(np.median(mm[mm > 0]) / 1000 - np.nanmedian(depth)) < 0.01


def test_bad_input_is_one_line_and_exit_2(motorcycle_dir, tmp_path, capsys):
    im0, im1, calib = (str(motorcycle_dir / n) for n in ("im0.png", "im1.png", "calib.txt"))
    (tmp_path / "text.png").write_text("not an image")
    (tmp_path / "nobase.txt").write_text("cam0=[1 0 1; 0 1 1; 0 0 1]\n")
    small = tmp_path / "small.png"
    write_image(small, np.zeros((10, 10), np.uint8))
    cases = [
        [im0, str(tmp_path / "missing.png"), "--calib", calib],
        [im0, str(tmp_path / "text.png"), "--calib", calib],
        [im0, str(small), "--calib", calib],
        [im0, im1, "--calib", str(tmp_path / "nobase.txt")],
        [im0, im1, "--calib", calib, "--matcher", "nope"],
        [im0, im1, "--calib", calib, "--param", "block_size"],
    ]
    for args in cases:
        code, _, err = run(["depth", *args, "--out", str(tmp_path / "o")], capsys)
        assert code == 2, args
        assert err.count("\n") == 1 and err.startswith("hawkstereo: error:") and "Traceback" not in err


def test_unrectified_pair_refused(motorcycle_dir, tmp_path, capsys):
    from hawkstereo.imageio import read_grey

    shifted = tmp_path / "shifted.png"
    write_image(shifted, np.roll(read_grey(motorcycle_dir / "im1.png"), 9, axis=0))
    code, _, err = run(
        [
            "depth",
            str(motorcycle_dir / "im0.png"),
            str(shifted),
            "--calib",
            str(motorcycle_dir / "calib.txt"),
            "--out",
            str(tmp_path / "o"),
        ],
        capsys,
    )
    assert code == 2 and "rectified" in err


def test_eval_folder_of_folders_reports_bad_folder_and_goes_on(motorcycle_dir, tmp_path, capsys):
    root = motorcycle_dir.parent
    broken = root / "Broken"
    broken.mkdir()
    (broken / "im0.png").write_text("junk")
    (broken / "im1.png").write_text("junk")
    out = tmp_path / "eval"
    code, text, err = run(["eval", str(root), "--upscale", "none,bicubic", "--out", str(out)], capsys)
    assert code == 0 and "Broken" in err
    result = json.loads((out / "eval.json").read_text())
    assert [r["upscale"] for r in result["rows"]] == ["none", "bicubic"]
    assert result["rows"][0]["bad3"] < 22 and "environment" in result
    assert (out / "eval.md").read_text().startswith("| pair |")
    assert list((out / "images").glob("*_error.png"))


@pytest.mark.slow
def test_demo_runs_on_bundled_pair(tmp_path, capsys):
    code, text, _ = run(["demo", "--out", str(tmp_path / "demo")], capsys)
    assert code == 0
    rows = json.loads((tmp_path / "demo" / "demo.json").read_text())["rows"]
    configs = {(r["enhance"], r["upscale"]) for r in rows}
    assert {("none", "none"), ("he", "none"), ("none", "bicubic")} <= configs
    assert (tmp_path / "demo" / "sgbm" / "cloud.ply").is_file()


def test_help_on_every_command():
    for args in (
        ["--help"],
        ["depth", "--help"],
        ["eval", "--help"],
        ["demo", "--help"],
        ["params"],
        ["bench", "--help"],
        ["sr", "--help"],
        ["synth", "--help"],
    ):
        proc = subprocess.run([sys.executable, "-m", "hawkstereo.cli", *args], capture_output=True, text=True)
        assert proc.returncode == 0, (args, proc.stderr)
        assert "Traceback" not in proc.stderr


def test_depth_on_real_pairs(tmp_path, capsys):
    import open3d as o3d

    adk = shared("middeval3_trainingQ", "Adirondack")
    oak = shared("oakd_stereodemo")
    cases = {
        "adk": [str(adk / "im0.png"), str(adk / "im1.png"), "--calib", str(adk / "calib.txt")],
        "oak": [
            str(oak / "desk_left.png"),
            str(oak / "desk_right.png"),
            "--calib",
            str(oak / "stereodemo_calibration.json"),
        ],
    }
    for name, args in cases.items():
        code, _, err = run(["depth", *args, "--out", str(tmp_path / name)], capsys)
        assert code == 0, err
        n = len(o3d.io.read_point_cloud(str(tmp_path / name / "cloud.ply")).points)
        depth = np.load(tmp_path / name / "depth.npy")
        assert 0.4 * depth.size < n <= depth.size
        assert 0.5 < np.nanmedian(depth) < 5.0  # indoor scenes, metres


def test_eval_on_shared_data(tmp_path, capsys):
    root = shared()
    code, _, _ = run(["eval", str(root), "--no-images", "--out", str(tmp_path / "e")], capsys)
    assert code == 0
    rows = {r["pair"]: r for r in json.loads((tmp_path / "e" / "eval.json").read_text())["rows"]}
    assert {"Motorcycle-skimage", "Adirondack", "AdirondackE", "Teddy-2003", "ETH3D-playground"} <= set(rows)
    # the exposure change in AdirondackE really costs raw SGBM accuracy
    assert rows["AdirondackE"]["bad3"] > rows["Adirondack"]["bad3"] + 5


def test_matcher_docs_are_generated_from_the_parameter_tables():
    from pathlib import Path

    from hawkstereo.stereo.classic import params_markdown

    doc = (Path(__file__).resolve().parents[1] / "docs" / "matchers.md").read_text()
    assert params_markdown() in doc, "docs/matchers.md is stale: regenerate it with `hawkstereo params`"
