"""Regression tests for issue 11: every bad input found by hand ends in one clear line and the documented
exit code, or in a correct result marked as such (docs/reliability.md)."""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import shifted_pair
from hawkstereo import checks
from hawkstereo.calib import StereoCalibration
from hawkstereo.calib_formats import load_calibration
from hawkstereo.cli import main
from hawkstereo.errors import HawkStereoError
from hawkstereo.imageio import read_pfm, write_image
from hawkstereo.outputs import MANIFEST, output_set
from hawkstereo.pipeline import run_pipeline

CALIB = StereoCalibration(fx=400, fy=400, cx=119.5, cy=59.5, baseline_m=0.1, max_disparity=32)
MIDDLEBURY = (
    "cam0=[999.421 0 294.182; 0 999.421 252.932; 0 0 1]\ncam1=[999.421 0 326.96; 0 999.421 252.932; 0 0 1]\n"
    "baseline=193.001\nwidth=741\nheight=497\n"
)
P_OK = "718 0 607 0 0 718 185 0 0 0 1 0"
P_RIGHT = "718 0 607 -386 0 718 185 0 0 0 1 0"


def run(args, capsys):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def depth_args(pair_dir, *extra):
    """`hawkstereo depth` on the test pair into pair_dir/o."""
    return [
        "depth",
        pair_dir / "im0.png",
        pair_dir / "im1.png",
        "--calib",
        pair_dir / "calib.txt",
        "--out",
        pair_dir / "o",
        *extra,
    ]


def one_line(err: str, prefix: str = "hawkstereo: error:") -> bool:
    return err.count("\n") == 1 and err.startswith(prefix) and "Traceback" not in err


@pytest.fixture()
def pair_dir(motorcycle_dir):
    return motorcycle_dir


# ---------------------------------------------------------------- tracebacks that were


@pytest.mark.parametrize("size", [(1, 1), (3, 5), (8, 8), (1, 2000), (2000, 1)])
def test_tiny_images_are_refused_in_one_line(tmp_path, capsys, size):
    image = tmp_path / "tiny.png"
    write_image(image, np.random.default_rng(0).integers(0, 255, size[::-1], dtype=np.uint8))
    (tmp_path / "c.txt").write_text("cam0=[100 0 1; 0 100 1; 0 0 1]\nbaseline=100\n")
    code, _, err = run(["depth", image, image, "--calib", tmp_path / "c.txt", "--out", tmp_path / "o"], capsys)
    assert code == 2 and one_line(err) and "16x16" in err
    assert not (tmp_path / "o").exists()


def test_too_small_for_the_range_names_the_smallest_size(tmp_path, capsys):
    left, right = shifted_pair(4, (40, 40))
    write_image(tmp_path / "l.png", left)
    write_image(tmp_path / "r.png", right)
    (tmp_path / "c.txt").write_text("cam0=[100 0 20; 0 100 20; 0 0 1]\nbaseline=100\nvmax=38\n")
    code, _, err = run(
        ["depth", tmp_path / "l.png", tmp_path / "r.png", "--calib", tmp_path / "c.txt", "--out", tmp_path / "o"],
        capsys,
    )
    assert code == 2 and one_line(err) and "too small" in err and "need at least 54x6 px" in err
    # and the matcher itself refuses before OpenCV would assert
    from hawkstereo.stereo.classic import match_sgbm

    with pytest.raises(HawkStereoError, match="too small"):
        match_sgbm(left, right, calib=CALIB.with_image_size(40, 40), params={"num_disparities": 38})


@pytest.mark.parametrize(
    "name,text,needle",
    [
        ("nan.txt", MIDDLEBURY + "doffs=nan\n", "'doffs' must be a finite number"),
        ("ndisp0.txt", MIDDLEBURY + "ndisp=0\n", "'ndisp' must be a positive whole number"),
        ("ndispbig.txt", MIDDLEBURY + "ndisp=100000\n", "ndisp=100000 exceeds the image width 741"),
        ("vmax0.txt", MIDDLEBURY + "vmax=0\n", "must be positive"),
        ("vmaxbig.txt", MIDDLEBURY + "vmax=1e9\n", "exceeds the image width"),
        ("wabc.txt", MIDDLEBURY.replace("width=741", "width=abc"), "'width' holds 'abc'"),
        ("k0.txt", f"P0: {P_OK.replace('718 0 607 0', '0 0 607 0', 1)}\nP1: {P_RIGHT}\n", "'P0'"),
        ("k1.txt", f"P0: {P_OK}\nP1: {P_RIGHT.replace('718 0 607 -386', '0 0 607 -386')}\n", "'P1'"),
        ("kswap.txt", f"P0: {P_RIGHT}\nP1: {P_OK}\n", "swapped"),
        ("abc.json", '{"fx": "abc", "cx0": 1, "cy": 1, "baseline_meters": 0.1}', "'fx' must be a number"),
        ("null.json", '{"fx": null, "cx0": 1, "cy": 1, "baseline_meters": 0.1}', "'fx' must be a number, got null"),
        ("42.json", "42", "must hold a JSON object"),
        ("inf.json", '{"fx": 400, "cx0": 1, "cy": 1, "baseline_meters": 1e400}', "'baseline_m' must be a finite"),
    ],
)
def test_bad_calibration_values_name_the_file(tmp_path, name, text, needle):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(HawkStereoError) as info:
        load_calibration(path)
    message = str(info.value)
    assert needle in message and name in message and "\n" not in message


@pytest.mark.parametrize(
    "option",
    [
        ["--upscale", "onnx:"],
        ["--matcher", "onnx:"],
        ["--enhance", "he:foo"],
        ["--matcher", "sgbm:7"],
        ["--fovea", "0"],
        ["--fovea", "-3"],
        ["--fovea", "5", "--upscale", "none"],
        ["--fovea", "1e6", "--upscale", "bicubic"],
        ["--fovea", "nan", "--upscale", "bicubic"],
        ["--max-depth", "-1"],
        ["--max-megapixels", "0"],
    ],
)
def test_bad_stage_options_are_one_line(pair_dir, capsys, option):
    code, _, err = run(depth_args(pair_dir, *option), capsys)
    assert code == 2 and one_line(err), err
    assert not (pair_dir / "o").exists()


def test_eval_refuses_negative_far_threshold_and_bad_pfm(pair_dir, tmp_path, capsys):
    code, _, err = run(["eval", pair_dir, "--far-threshold", "-5", "--out", tmp_path / "e"], capsys)
    assert code == 2 and one_line(err) and "--far-threshold" in err
    bad = pair_dir / "disp0GT.pfm"
    bad.write_bytes(b"Pf\n-941 -490\n-1\n" + b"\0" * 64)
    with pytest.raises(HawkStereoError, match="bad header"):
        read_pfm(bad)
    code, _, err = run(["eval", pair_dir, "--out", tmp_path / "e"], capsys)
    assert code == 2 and "bad header" in err and "no pair could be evaluated" in err and "Traceback" not in err


def test_sr_export_on_garbage_checkpoint(tmp_path, capsys):
    pytest.importorskip("torch")
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"\x80\x04 definitely not a checkpoint")
    code, _, err = run(["sr", "export", "--checkpoint", garbage, "--out", tmp_path / "m.onnx"], capsys)
    assert code == 2 and one_line(err) and "garbage.pt" in err


def test_huge_pairs_are_refused_before_matching():
    from hawkstereo.stereo.classic import match_sgbm, match_sgbm_hh

    calib = StereoCalibration(fx=1000, fy=1000, cx=10000, cy=10000, baseline_m=0.1, max_disparity=256)
    # the 20000x20000 pair that ended in a segmentation fault: refused by the pixel limit, then by OpenCV's
    with pytest.raises(HawkStereoError, match="--max-megapixels 40"):
        checks.check_limits((20000, 20000), calib, "none", match_sgbm, None, None)
    with pytest.raises(HawkStereoError, match="overflows"):
        checks.check_limits((20000, 20000), calib, "none", match_sgbm, None, None, max_megapixels=None)
    # the memory estimate, with a small limit: 12000x8000 needs about 12.9 GB (measured 11.2)
    with pytest.raises(HawkStereoError, match=r"about 1\d\.\d GB of memory"):
        checks.check_limits(
            (8000, 12000), calib, "none", match_sgbm, None, None, max_megapixels=None, memory_limit_bytes=4e9
        )
    hh = checks.check_limits((1500, 2000), calib, "none", match_sgbm_hh, None, None, memory_limit_bytes=1e12)
    assert hh["estimated_bytes"] > 3e9  # HH keeps the whole cost volume (measured 2.6 GB extra at 256 px)
    with pytest.raises(HawkStereoError, match="after the x2 --upscale"):
        checks.check_limits((4000, 3000), calib, "bicubic", match_sgbm, None, None)


def test_unclear_range_messages_now_say_where_the_range_came_from(tmp_path, capsys):
    wide = tmp_path / "wide.png"
    write_image(wide, np.random.default_rng(0).integers(0, 255, (64, 12000), dtype=np.uint8))
    (tmp_path / "c.txt").write_text("cam0=[1000 0 6000; 0 1000 32; 0 0 1]\nbaseline=100\n")
    code, _, err = run(["depth", wide, wide, "--calib", tmp_path / "c.txt", "--out", tmp_path / "o"], capsys)
    assert code == 2 and one_line(err)
    assert "image width 12000 / 8" in err and "vmax/ndisp" in err and "num_disparities=N" in err


# ---------------------------------------------------------------- silent wrong answers that were


@pytest.mark.parametrize("matcher", ["sgbm", "bm", "sgbm-hh"])
@pytest.mark.parametrize("value", [0, 255])
def test_flat_pairs_give_no_depth(matcher, value):
    flat = np.full((120, 240), value, np.uint8)
    result = run_pipeline(flat, flat, CALIB, matcher=matcher)
    assert result.disparity.density == 0.0
    assert {"textureless", "identical-views"} <= {w["check"] for w in result.warnings}


def test_learned_matcher_output_is_checked_against_the_views(tmp_path):
    from hawkstereo.stereo import MATCHERS
    from test_learned import _tiny_model

    path = tmp_path / "constant.onnx"
    _tiny_model(path, "stacked")  # answers disparity 2 (x width/32) everywhere, whatever it is shown
    rng = np.random.default_rng(0)
    noise_l, noise_r = (rng.integers(0, 256, (96, 192), dtype=np.uint8) for _ in range(2))
    assert np.isfinite(MATCHERS.get(f"onnx:{path}")(noise_l, noise_r)).all()  # the raw network: 100 %
    result = run_pipeline(noise_l, noise_r, CALIB, matcher=f"onnx:{path}")
    assert result.disparity.density == 0.0 and "views-disagree" in {w["check"] for w in result.warnings}
    black = np.zeros((96, 192), np.uint8)
    assert run_pipeline(black, black, CALIB, matcher=f"onnx:{path}").disparity.density == 0.0
    # a real pair whose true disparity is what the network says still passes
    left, right = shifted_pair(12, (96, 192))
    assert run_pipeline(left, right, CALIB, matcher=f"onnx:{path}").disparity.density > 0.9


def test_swapped_and_identical_views_warn_and_strict_refuses(pair_dir, capsys):
    im0, im1, calib = pair_dir / "im0.png", pair_dir / "im1.png", pair_dir / "calib.txt"
    for name, (a, b), check in (("swap", (im1, im0), "swapped"), ("same", (im0, im0), "identical")):
        code, _, err = run(["depth", a, b, "--calib", calib, "--out", pair_dir / name], capsys)
        assert code == 0 and err.startswith("hawkstereo: warning:") and check in err
        summary = json.loads((pair_dir / name / "summary.json").read_text())
        assert any(check in w["check"] for w in summary["warnings"])
        code, _, err = run(["depth", a, b, "--calib", calib, "--out", pair_dir / f"{name}-strict", "--strict"], capsys)
        assert code == 2 and one_line(err) and "--strict" in err
        assert not (pair_dir / f"{name}-strict").exists()
    # the right order gives no warning
    code, _, err = run(["depth", im0, im1, "--calib", calib, "--out", pair_dir / "ok", "--strict"], capsys)
    assert code == 0 and err == ""


def test_views_that_do_not_belong_together_are_flagged_and_a_brighter_view_is_not(motorcycle):
    """The swap check's equalised copy: Motorcycle as given, or with its right view exposed 0.4x or 2.5x, has
    disparities of one sign (no warning); with its right view turned upside down, mirrored or moved 40 rows
    (views of another scene, or of this one at another moment) half of them point the wrong way, and the
    pipeline says so; the swapped pair is still called swapped."""
    from hawkstereo.bench.relight import exposure

    left, right, calib = motorcycle.left, motorcycle.right, motorcycle.calib

    def found(b):
        return [w["check"] for w in checks.view_warnings(left, b, calib)]

    for b in (right, exposure(right, 0.4), exposure(right, 2.5)):
        assert checks.swap_fraction(left, b, calib) < 0.05 and found(b) == []
    for b in (right[::-1].copy(), right[:, ::-1].copy(), np.roll(right, 40, 0)):
        assert checks.MISMATCH_MIN_FRACTION < checks.swap_fraction(left, b, calib) < checks.SWAP_MIN_FRACTION
        assert found(b) == ["mismatched-views"]
    assert [w["check"] for w in checks.view_warnings(right, left, calib)] == ["swapped-views"]
    result = run_pipeline(left, right[::-1].copy(), calib, preset="fast")
    assert "mismatched-views" in [w["check"] for w in result.warnings]


def test_the_cheaper_checks_keep_real_noise_and_swapped_pairs_apart(motorcycle):
    """The agreement at half resolution and the swap check on a 160 px copy (a quarter of the work each,
    docs/verify.md) say what the full forms say: a real pair agrees and is not swapped, its swap is, and a
    dense map on unrelated noise does not agree."""
    left, right, calib = motorcycle.left, motorcycle.right, motorcycle.calib
    d = run_pipeline(left, right, calib, preset="fast").disparity.values
    full, half = checks.agreement(left, right, d, half=False), checks.agreement(left, right, d)
    assert full > 0.9 and half > 0.9 and abs(full - half) < 0.05
    assert checks.swap_fraction(left, right, calib) < 0.05 and checks.swap_fraction(right, left, calib) > 0.9
    rng = np.random.default_rng(1)
    noise_l, noise_r = (rng.integers(0, 256, (240, 320), dtype=np.uint8) for _ in range(2))
    dense = np.full((240, 320), 8.0, np.float32)  # what a network answers on anything
    assert checks.agreement(noise_l, noise_r, dense) < checks.AGREEMENT_MIN_FRACTION / 2
    assert checks.agreement(noise_l, noise_r, dense, half=False) < checks.AGREEMENT_MIN_FRACTION / 2


def test_checks_do_not_move_the_measured_numbers(motorcycle):
    from hawkstereo.metrics import disparity_metrics

    result = run_pipeline(motorcycle.left, motorcycle.right, motorcycle.calib)
    m = disparity_metrics(result.disparity.values, motorcycle.gt)
    # measured without the checks: bad-3 20.169, density 84.41 (the texture gate: +0.017 / -0.02)
    assert abs(m["bad3"] - 20.169) < 0.05 and abs(m["density"] - 84.41) < 0.05
    assert result.warnings == []


# ---------------------------------------------------------------- outputs


@pytest.mark.parametrize("case", ["max-depth", "doffs"])
def test_empty_cloud_is_a_result(pair_dir, capsys, case):
    import open3d as o3d

    calib = pair_dir / "calib.txt"
    extra = []
    if case == "max-depth":
        extra = ["--max-depth", "0.5"]
    else:
        calib.write_text(
            "".join(
                line if not line.startswith("doffs") else "doffs=-1000\n"
                for line in calib.read_text().splitlines(keepends=True)
            )
        )
    out = pair_dir / "o"
    code, text, err = run(
        ["depth", pair_dir / "im0.png", pair_dir / "im1.png", "--calib", calib, "--out", out, *extra], capsys
    )
    assert code == 0 and "0 points" in text and "0 points" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["points"] == 0 and summary["warnings"][-1]["check"] == "empty-cloud"
    manifest = json.loads((out / MANIFEST).read_text())
    assert set(manifest["files"]) == {
        "disparity.pfm",
        "disparity.png",
        "depth_mm.png",
        "depth.npy",
        "cloud.ply",
        "uncertainty_m.npy",
        "uncertainty.png",
        "summary.json",
    }
    assert (out / "cloud.ply").read_bytes().startswith(b"ply\nformat binary_little_endian 1.0\n")
    assert len(o3d.io.read_point_cloud(str(out / "cloud.ply")).points) == 0


def _writer(out_dir, run_id, n_files=5, size=20000, pause=0.0):
    with output_set(out_dir) as staging:
        for i in range(n_files):
            (staging / f"f{i}.bin").write_bytes(run_id.encode() * size)
            time.sleep(pause)


def test_output_set_is_complete_or_absent(tmp_path):
    out = tmp_path / "set"
    with pytest.raises(RuntimeError):
        with output_set(out) as staging:
            (staging / "a.txt").write_text("half")
            raise RuntimeError("killed halfway")
    assert not out.exists() and os.listdir(tmp_path) == []
    _writer(out, "A")
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["complete"] and set(manifest["files"]) == {f"f{i}.bin" for i in range(5)}
    _writer(out, "B", n_files=2)  # a new set replaces the old one whole
    assert sorted(os.listdir(out)) == ["f0.bin", "f1.bin", MANIFEST]
    assert os.listdir(tmp_path) == ["set"]
    # a folder hawkstereo did not write is never replaced
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("precious")
    with pytest.raises(HawkStereoError, match="did not write"):
        _writer(mine, "C")
    assert (mine / "thesis.tex").read_text() == "precious"


def test_concurrent_runs_into_one_folder_never_mix(tmp_path):
    out = tmp_path / "set"
    errors = []

    def worker(run_id):
        try:
            _writer(out, run_id, pause=0.002)
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=worker, args=(chr(65 + i),)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    contents = {(out / f"f{i}.bin").read_bytes()[:1] for i in range(5)}
    assert len(contents) == 1  # every file from one run
    assert sorted(os.listdir(tmp_path)) == ["set"]  # no staging folder or lock left


def test_killed_runs_leave_nothing_half_written_and_are_cleaned_up(tmp_path):
    out = tmp_path / "set"
    script = (
        "import sys, time; from hawkstereo.outputs import output_set\n"
        "with output_set(sys.argv[1]) as s:\n"
        "    for i in range(100):\n"
        "        (s / f'f{i}.bin').write_bytes(b'x' * 1000); time.sleep(0.01)\n"
    )

    def staging() -> set:
        return {p.name for p in tmp_path.iterdir() if p.name.startswith(".set.staging-") and p.is_dir()}

    for delay in (0.05, 0.5):  # after the run's own staging folder appears: early and late in its writing
        before = staging()  # a new run deletes the dead runs' folders first: wait for a new name
        proc = subprocess.Popen([sys.executable, "-c", script, str(out)])
        deadline = time.time() + 60  # the import alone can take seconds on a loaded machine
        while not staging() - before and time.time() < deadline:
            time.sleep(0.01)
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        assert not out.exists()  # never a partial set
        assert staging() - before  # the dead run's folder stays until the next run
    _writer(out, "A")  # the next run deletes the dead runs' staging folders and locks
    assert sorted(os.listdir(tmp_path)) == ["set"]


def test_write_ply_uses_unique_temporaries(tmp_path):
    from hawkstereo.geometry import PointCloud, write_ply

    path = tmp_path / "cloud.ply"
    errors = []

    def worker(n):
        try:
            xyz = np.full((1000 * (n + 1), 3), n, np.float32)
            write_ply(path, PointCloud(xyz, np.zeros_like(xyz), np.zeros((len(xyz), 2), np.int32)))
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=worker, args=(n,)) for n in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == [] and os.listdir(tmp_path) == ["cloud.ply"]
    import open3d as o3d

    points = np.asarray(o3d.io.read_point_cloud(str(path)).points)
    n = int(points[0, 0])
    assert len(points) == 1000 * (n + 1) and (points == n).all()  # one writer's cloud, whole


# ---------------------------------------------------------------- the error boundary


def test_internal_error_is_one_line_exit_1_with_a_log(pair_dir, capsys, monkeypatch):
    import hawkstereo.pipeline

    def broken(*args, **kwargs):
        return 1 / 0

    monkeypatch.setattr(hawkstereo.pipeline, "run_pipeline", broken)
    args = depth_args(pair_dir)
    code, _, err = run(args, capsys)
    assert code == 1 and one_line(err, "hawkstereo: internal error: ZeroDivisionError")
    log = Path(err.split("the traceback is in ")[1].split(" ")[0])
    assert "Traceback" in log.read_text() and "ZeroDivisionError" in log.read_text()
    log.unlink()
    code, _, err = run(["--debug", *args], capsys)
    assert code == 1 and "Traceback" in err and err.strip().splitlines()[-1].startswith("hawkstereo: internal error")


def test_click_usage_errors_are_one_line(capsys):
    for args in (["depth"], ["nope"], ["eval", "x", "--images", "maybe"], ["depth", "a", "b", "--out"]):
        code, _, err = run(args, capsys)
        assert code == 2 and one_line(err), (args, err)
