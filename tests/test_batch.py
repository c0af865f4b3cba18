"""`hawkstereo batch`: folders, bags, videos, EuRoC; resume after a lost frame; a bad frame; Dask."""

import json

import numpy as np
import pytest

from bagtools import write_bag
from conftest import shared, shifted_pair
from hawkstereo.batch import read_manifest, run_batch
from hawkstereo.calib import StereoCalibration, write_middlebury_calib
from hawkstereo.cli import main
from hawkstereo.imageio import write_image
from hawkstereo.settings import PipelineSettings

PLAIN = ["--enhance", "none", "--upscale", "none"]  # quick stages; the default preset (hawk) is tested once
SETTINGS = PipelineSettings(preset=None, matcher="bm", check_rectification=False)


def folder_sequence(root, n=4, disparity=8, shape=(96, 160)):
    """left/ + right/ + calib.txt with shifted textured pairs (exact constant disparity)."""
    for k in range(n):
        left, right = shifted_pair(disparity, shape=shape, seed=k)
        write_image(root / "left" / f"{k:04d}.png", left)
        write_image(root / "right" / f"{k:04d}.png", right)
    write_middlebury_calib(
        StereoCalibration(
            200.0, 200.0, shape[1] / 2, shape[0] / 2, 0.1, width=shape[1], height=shape[0], max_disparity=32
        ),
        root / "calib.txt",
    )
    return root


def test_batch_resumes_only_the_missing_frame_and_reports_a_bad_one(tmp_path, capsys):
    import shutil

    src = folder_sequence(tmp_path / "seq")
    out = tmp_path / "out"
    assert main(["batch", str(src), "--out", str(out), *PLAIN, "--matcher", "bm"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["done"] == 4 and summary["failed"] == 0 and summary["hawkstereo_version"]
    assert summary["source"] == str(src.resolve()) and (out / "summary.md").is_file()
    depth = np.load(out / "frames" / "000001" / "depth.npy")
    assert np.nanmedian(depth) == pytest.approx(200 * 0.1 / 8, rel=0.02)  # fx B / d
    kept = (out / "frames" / "000000" / "depth.npy").stat().st_mtime_ns
    shutil.rmtree(out / "frames" / "000002")  # as if the run had died before this frame
    assert main(["batch", str(src), "--out", str(out), *PLAIN, "--matcher", "bm"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["done"], summary["skipped"]) == (1, 3)
    assert [r["index"] for r in summary["per_frame"] if r["status"] == "done"] == [2]
    assert (out / "frames" / "000000" / "depth.npy").stat().st_mtime_ns == kept
    # other settings redo every frame; a changed input redoes that frame
    assert main(["batch", str(src), "--out", str(out), *PLAIN, "--matcher", "sgbm"]) == 0
    assert json.loads((out / "summary.json").read_text())["done"] == 4
    # a corrupt PNG: reported, the batch goes on, exit 2 with one line
    (src / "left" / "0003.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    capsys.readouterr()
    assert main(["batch", str(src), "--out", str(out), *PLAIN, "--matcher", "sgbm"]) == 2
    err = capsys.readouterr().err
    assert "1 of 4 frames failed" in err and "0003.png" in err and err.strip().count("\n") == 0
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["done"], summary["skipped"], summary["failed"]) == (0, 3, 1)  # only frame 3 changed
    assert "0003.png" in (out / "summary.md").read_text()


def test_manifest_line_cut_by_a_kill_is_ignored(tmp_path):
    src = folder_sequence(tmp_path / "seq", n=2)
    out = tmp_path / "out"
    run_batch(src, out, SETTINGS, progress=False)
    with open(out / "manifest.jsonl", "a") as handle:
        handle.write('{"index": 1, "status": "do')  # half a line
    assert set(read_manifest(out)) == {0, 1}
    assert run_batch(src, out, SETTINGS, progress=False)["skipped"] == 2


def test_batch_of_a_bag_and_a_video(tmp_path):
    import cv2

    bag = write_bag(tmp_path / "flight.bag", "ros1")
    summary = run_batch(bag, tmp_path / "out_bag", SETTINGS, progress=False)
    assert summary["done"] == 4 and summary["layout"] == "rosbag"
    assert run_batch(bag, tmp_path / "out_bag", SETTINGS, progress=False)["skipped"] == 4  # message hashes match
    frames = [shifted_pair(8, shape=(96, 160), seed=k) for k in range(3)]
    video = tmp_path / "v.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (320, 96))
    for left, right in frames:
        writer.write(cv2.cvtColor(np.hstack([left, right]), cv2.COLOR_GRAY2BGR))
    writer.release()
    write_middlebury_calib(StereoCalibration(200.0, 200.0, 80, 48, 0.1, width=160, height=96), tmp_path / "v.calib.txt")
    summary = run_batch(video, tmp_path / "out_video", SETTINGS, progress=False)
    assert summary["done"] == 3 and summary["failed"] == 0


def test_batch_of_euroc_and_karlsruhe(tmp_path):
    euroc = shared("euroc_V1_01_easy_micro")
    summary = run_batch(euroc, tmp_path / "euroc", SETTINGS, progress=False, frames=slice(0, 2))
    assert summary["layout"] == "euroc" and summary["done"] == 2
    kit = shared("karlsruhe_2010_03_09_drive_0023")
    summary = run_batch(kit, tmp_path / "kit", SETTINGS, progress=False, frames=slice(0, 2))
    assert summary["layout"] == "karlsruhe" and summary["done"] == 2


@pytest.mark.slow
def test_dask_local_cluster_of_two_workers(tmp_path):
    pytest.importorskip("distributed")
    src = folder_sequence(tmp_path / "seq", n=4)
    summary = run_batch(src, tmp_path / "out", SETTINGS, scheduler="processes", workers=2, progress=False)
    assert summary["done"] == 4 and "2 worker processes" in summary["scheduler"]
    local = run_batch(src, tmp_path / "out_local", SETTINGS, progress=False)
    for k in range(4):  # the same numbers whichever process ran the frame
        a = np.load(tmp_path / "out" / "frames" / f"{k:06d}" / "depth.npy")
        b = np.load(tmp_path / "out_local" / "frames" / f"{k:06d}" / "depth.npy")
        np.testing.assert_array_equal(a, b)
    assert local["done"] == 4


def test_bad_scheduler_and_source_are_one_line(tmp_path, capsys):
    src = folder_sequence(tmp_path / "seq", n=1)
    assert main(["batch", str(src), "--out", str(tmp_path / "o"), "--scheduler", "spark"]) == 2
    assert "--scheduler 'spark'" in capsys.readouterr().err
    assert main(["batch", str(tmp_path / "nothing"), "--out", str(tmp_path / "o")]) == 2
    assert "sequence not found" in capsys.readouterr().err


def test_restart_after_a_kill_redoes_no_finished_frame(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    src = folder_sequence(tmp_path / "seq", n=30, shape=(120, 200))
    out = tmp_path / "out"
    command = [
        sys.executable,
        "-m",
        "hawkstereo.cli",
        "batch",
        str(src),
        "--out",
        str(out),
        *PLAIN,
        "--matcher",
        "sgbm",
    ]
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if len(read_manifest(out)) >= 3:
            os.kill(proc.pid, signal.SIGKILL)  # no clean-up: as a power cut or the OOM killer would
            break
        time.sleep(0.01)
    proc.wait()
    finished = set(read_manifest(out))
    assert len(finished) >= 3
    assert main(command[3:]) == 0  # the same command again
    summary = json.loads((out / "summary.json").read_text())
    assert summary["skipped"] == len(finished) and summary["done"] == 30 - len(finished)
    assert all((out / "frames" / f"{k:06d}" / "manifest.json").is_file() for k in range(30))


def test_default_preset_and_a_bad_one(tmp_path, capsys):
    src = folder_sequence(tmp_path / "seq", n=1)
    assert main(["batch", str(src), "--out", str(tmp_path / "o")]) == 0
    settings = json.loads((tmp_path / "o" / "summary.json").read_text())["settings"]
    assert settings["preset"] == "hawk" and settings["enhance"] == "auto"  # resolved, so the hash covers it
    assert main(["batch", str(src), "--out", str(tmp_path / "o"), "--preset", "nope"]) == 2
    assert "unknown preset 'nope'" in capsys.readouterr().err
