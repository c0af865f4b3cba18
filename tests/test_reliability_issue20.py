"""Regression tests for issue 20, one section per failure class of the second bad-input probe
(docs/reliability.md): never a silent wrong unit, never an internal error for a bad value in a file,
never a rectification check that passes what it could not verify, never a file touched that is not ours,
warnings counted in each command's last line."""

import json
import re
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import shared, textured
from hawkstereo.calib import StereoCalibration, write_middlebury_calib
from hawkstereo.calib_checks import CalibrationWarning, check_calibration
from hawkstereo.calib_formats import load_calibration
from hawkstereo.cli import main
from hawkstereo.errors import HawkStereoError
from hawkstereo.imageio import read_grey, write_image, write_pfm

MIDDLEBURY = "cam0=[999.4 0 294.2; 0 999.4 252.9; 0 0 1]\ndoffs=32.8\nbaseline={b}\nwidth=741\nheight=497\n"
K = np.array([[400.0, 0, 159.5], [0, 400.0, 119.5], [0, 0, 1]])


def run(args, capsys):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def one_line(err: str, prefix: str = "hawkstereo: error:") -> bool:
    return err.count("\n") == 1 and err.startswith(prefix) and "Traceback" not in err


def opencv_yaml(path: Path, T=(-0.1, 0.0, 0.0), K1=K, width=320, height=240, **extra) -> Path:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for key, value in dict(K1=K1, D1=np.zeros(5), K2=K, D2=np.zeros(5), R=np.eye(3), T=np.array(T), **extra).items():
        fs.write(key, value)
    fs.write("image_width", width)
    fs.write("image_height", height)
    fs.release()
    return path


def calibration_warnings(load, *args) -> list[CalibrationWarning]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        load(*args)
    return [w.message for w in caught if isinstance(w.message, CalibrationWarning)]


# ---------------------------------------------------------------- class 2: silent wrong units and scales


def test_baseline_unit_mistakes_warn_in_every_format(tmp_path):
    """Each format's own unit mistake, each with the value and the likely unit (rectify._build and
    calib._calibration, the loaders' exit points, so no format can skip it)."""
    from hawkstereo.calib_formats import load_raw_calibration

    (tmp_path / "mb.txt").write_text(MIDDLEBURY.format(b=0.193))  # metres where Middlebury wants mm
    (tmp_path / "demo.json").write_text(json.dumps({"fx": 450, "cx0": 320, "cy": 240, "baseline_meters": 75}))
    (tmp_path / "kitti.txt").write_text(
        "P0: 718 0 607 0 0 718 185 0 0 0 1 0\nP1: 718 0 607 -387000 0 718 185 0 0 0 1 0\n"  # fx * B in mm
    )
    cases = [
        (load_calibration, tmp_path / "mb.txt", "baseline 0.193 mm .*metres given as millimetres.*19.3 cm"),
        (load_calibration, tmp_path / "demo.json", "baseline 75 m .*millimetres given as metres.*7.5 cm"),
        (load_calibration, tmp_path / "kitti.txt", "baseline 539 m .*millimetres given as metres.*53.9 cm"),
        (load_raw_calibration, opencv_yaml(tmp_path / "cv.yaml", T=(-120.0, 0, 0)), "baseline 120 m .*millimetres"),
    ]
    for load, path, words in cases:
        found = calibration_warnings(load, path)
        assert [w.check for w in found] == ["calibration-baseline"], (path, found)
        assert str(path) in str(found[0])
        assert re.search(words, str(found[0])), str(found[0])


def test_oakd_dump_in_metres_where_centimetres_are_expected(tmp_path):
    from hawkstereo.calib_formats import load_oakd_calibration
    from test_calib_formats import oakd_dump

    good = oakd_dump(tmp_path)
    assert calibration_warnings(load_oakd_calibration, good) == []
    values = json.loads(good.read_text())
    values["cameraData"][1][1]["extrinsics"]["translation"] = {"x": -0.075, "y": 0.0005, "z": 0.0002}
    good.write_text(json.dumps(values))
    found = calibration_warnings(load_oakd_calibration, good)
    assert len(found) == 1 and "metres given as centimetres? (that would be 7.5 cm)" in str(found[0])


def test_focal_lengths_and_principal_point():
    found = check_calibration(StereoCalibration(fx=1e300, fy=225, cx=160, cy=120, baseline_m=0.1), "x")
    assert [w.check for w in found] == ["calibration-focal"] and "fx 1e+300 and fy 225" in str(found[0])
    outside = StereoCalibration(fx=400, fy=400, cx=640, cy=400, baseline_m=0.1, width=640, height=400)
    found = check_calibration(outside, "x")
    assert [w.check for w in found] == ["calibration-principal-point"] and "larger images" in str(found[0])
    fine = StereoCalibration(fx=400, fy=401, cx=319.5, cy=199.5, baseline_m=0.075, width=640, height=400)
    assert check_calibration(fine, "x") == []


def test_real_calibrations_give_no_warning():
    """Every calibration of ../shared/data (Middlebury, ETH3D, Karlsruhe, stereodemo, EuRoC): no false alarm."""
    from hawkstereo.calib_formats import load_raw_calibration
    from hawkstereo.rectify import make_rectifier

    root = shared()
    paths = sorted(root.glob("*/calib.txt")) + sorted(root.glob("*/*/calib.txt"))
    paths += sorted(root.glob("oakd_stereodemo/*.json"))
    assert len(paths) >= 15
    with warnings.catch_warnings():
        warnings.simplefilter("error", CalibrationWarning)
        for path in paths:
            load_calibration(path)
        if (root / "euroc_V1_01_easy_micro").is_dir():
            make_rectifier(load_raw_calibration(root / "euroc_V1_01_easy_micro"))


def test_cli_warns_once_with_the_unit_and_strict_refuses(tmp_path, capsys, motorcycle):
    write_image(tmp_path / "l.png", motorcycle.left)
    write_image(tmp_path / "r.png", motorcycle.right)
    h, w = motorcycle.left.shape
    (tmp_path / "calib.txt").write_text(
        f"cam0=[{motorcycle.calib.fx} 0 {motorcycle.calib.cx}; 0 {motorcycle.calib.fy} {motorcycle.calib.cy}; 0 0 1]\n"
        f"doffs={motorcycle.calib.doffs}\nbaseline={motorcycle.calib.baseline_m}\nwidth={w}\nheight={h}\n"
    )
    args = ["depth", tmp_path / "l.png", tmp_path / "r.png", "--calib", tmp_path / "calib.txt", "--preset", "fast"]
    code, out, err = run([*args, "--out", tmp_path / "o"], capsys)
    assert code == 0, err
    lines = err.splitlines()
    assert sum("metres given as millimetres" in line for line in lines) == 1, err
    assert lines[-1].startswith("hawkstereo: ") and "1 calibration-baseline" in lines[-1], err
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["median_depth_m"] < 0.1  # the wrong unit, 1000x too near: what the warning is for
    code, _, err = run([*args, "--out", tmp_path / "s", "--strict"], capsys)
    assert code == 2 and one_line(err) and "millimetres" in err and not (tmp_path / "s").exists(), err


def test_principal_point_outside_the_image_when_the_calibration_has_no_size(motorcycle):
    from hawkstereo.pipeline import run_pipeline

    left, right = motorcycle.left[:, :300], motorcycle.right[:, :300]
    calib = StereoCalibration(fx=1000, fy=1000, cx=600, cy=250, baseline_m=0.19)  # of the 741 px wide view
    result = run_pipeline(left, right, calib, matcher="bm", verify=False)
    assert [w["check"] for w in result.warnings][:1] == ["calibration-principal-point"], result.warnings


# ---------------------------------------------------------------- class 4: bad values in the files read


def folder_sequence(root: Path, frames=3, disparity=4) -> Path:
    (root / "left").mkdir(parents=True)
    (root / "right").mkdir()
    image = textured((60, 120))
    for i in range(frames):
        write_image(root / "left" / f"{i:03d}.png", image)
        write_image(root / "right" / f"{i:03d}.png", np.roll(image, -disparity, axis=1))
    write_middlebury_calib(
        StereoCalibration(fx=100, fy=100, cx=59.5, cy=29.5, baseline_m=0.1, width=120, height=60, max_disparity=16),
        root / "calib.txt",
    )
    return root


POSES = "t_ns,px,py,pz,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n1,0,0,0.1,1,0,0,0\n2,0,0,0.2,1,0,0,0\n"


def _depth_files(arrays):
    def write(root):
        (root / "poses.csv").write_text(POSES)
        (root / "depth").mkdir()
        for i in range(3):
            np.save(root / "depth" / f"{i:03d}.npy", arrays, allow_pickle=True)

    return write


def _writes(name: str, text: str):
    return lambda root: (root / name).write_text(text)


BAD_FILES = {  # case: (what breaks the folder, what the one-line error must say)
    "sequence.json is a list": (_writes("sequence.json", "[1, 2]"), "must hold an object"),
    "T_body_camera a string": (
        _writes("sequence.json", '{"T_body_camera": "abc"}'),
        "field 'T_body_camera' must be numbers",
    ),
    "T_body_camera rows of text": (
        _writes("sequence.json", '{"T_body_camera": ["abcd", "efgh", "ijkl", "mnop"]}'),
        "field 'T_body_camera' must be numbers",
    ),
    "T_body_camera 3x3": (
        _writes("sequence.json", json.dumps({"T_body_camera": np.eye(3).tolist()})),
        r"must have shape \(4, 4\)",
    ),
    "frame times with text": (
        _writes("sequence.json", '{"frame_times_s": [0, "x", 2]}'),
        "field 'frame_times_s' must be numbers",
    ),
    "NaN in sequence.json": (
        _writes("sequence.json", '{"frame_times_s": [NaN, 1, 2]}'),
        "NaN is not a number JSON allows",
    ),
    "poses.csv time beyond int64": (_writes("poses.csv", POSES.replace("\n1,", "\n1e30,")), "beyond the int64"),
    "depth/*.npy object arrays": (_depth_files(np.array([{"a": 1}], dtype=object)), "not a numeric .npy"),
    "depth/*.npy 3-D": (_depth_files(np.ones((3, 3, 3))), "must be a 2-D array of numbers"),
    "depth/*.npy of another size": (_depth_files(np.ones((10, 10))), r"is \(10, 10\), the images \(60, 120\)"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_sequence_files_are_one_line_naming_file_and_field(tmp_path, capsys, case):
    make, words = BAD_FILES[case]
    root = folder_sequence(tmp_path / "seq")
    make(root)
    code, _, err = run(["map", root, "--out", tmp_path / "out", "--no-progress", "--preset", "fast"], capsys)
    assert code == 2 and one_line(err), err
    assert str(root) in err and re.search(words, err), err


def test_manifest_line_with_infinity_and_a_zero_step(tmp_path, capsys):
    from hawkstereo.batch import read_manifest

    (tmp_path / "manifest.jsonl").write_text(
        '{"index": Infinity, "status": "done"}\n{"index": 1, "input_hash": NaN}\n{"index": 2, "status": "done"}\n'
        '{"index": true}\n[3]\n{"index": 4, "sta'
    )
    assert list(read_manifest(tmp_path)) == [2]  # every other line is redone, none is an error
    root = folder_sequence(tmp_path / "seq")
    code, _, err = run(["batch", root, "--out", tmp_path / "b", "--frames", "0:4:0"], capsys)
    assert code == 2 and one_line(err) and "STEP must be a positive" in err, err


OPENCV_BAD = {
    "K1 a string": ("K1", 'K1: "abc"\n', "'K1' must be numbers"),
    "K1 a word": ("K1", "K1: abc\n", "'K1' must be numbers"),
    "image_width a word": ("image_width", "image_width: abc\n", "'image_width' must be numbers"),
    "image_width NaN": ("image_width", "image_width: .nan\n", "'image_width' must be a whole number >= 1, got NaN"),
    "image_height inf": ("image_height", "image_height: .inf\n", "'image_height' must be a whole number"),
    "cut in half": (None, None, "is not an OpenCV YAML/XML file"),
}


@pytest.mark.parametrize("case", sorted(OPENCV_BAD))
def test_bad_opencv_yaml_is_one_line(tmp_path, capsys, case):
    key, line, words = OPENCV_BAD[case]
    text = opencv_yaml(tmp_path / "good.yaml").read_text()
    if key is None:
        text = text[: len(text) // 2]
    else:
        start = text.index(f"{key}:")
        end = text.index("\n", start) + 1 if not text[start:].split("\n", 1)[0].endswith("opencv-matrix") else None
        end = end or text.index("D1:", start)
        text = text[:start] + line + text[end:]
    (tmp_path / "bad.yaml").write_text(text)
    image = tmp_path / "l.png"
    write_image(image, textured((240, 320)))
    for option in ("--rectify", "--calib"):  # raw, and the rectified OpenCV reader
        args = ["depth", image, image, option, tmp_path / "bad.yaml", "--out", tmp_path / "o"]
        code, _, err = run(args, capsys)
        assert code == 2 and one_line(err) and words in err, (option, err)


# ---------------------------------------------------------------- class 6: a check that passes what it could not verify


def test_unverifiable_rectification_is_a_warning_never_a_pass(tmp_path, capsys):
    from hawkstereo.pipeline import check_rectified
    from hawkstereo.rectcheck import row_check

    flat = np.full((200, 300), 128, np.uint8)
    found = check_rectified(flat, np.roll(flat, 5, axis=0))
    assert [w["check"] for w in found] == ["rectification-unverified"]
    assert "cannot verify rectification" in found[0]["message"]
    # texture on one strip only: enough matches, but they cannot show a roll or a vertical scale
    strip = flat.copy()
    strip[90:110] = textured((20, 300), seed=3)
    check = row_check(strip, np.roll(strip, -3, axis=1))
    assert check.inliers >= 20 and not check.judged and check.spread[1] < 0.15, check
    assert "span only" in check_rectified(strip, np.roll(strip, -3, axis=1))[0]["message"]
    # a well textured rectified pair: judged, no warning
    good = textured((200, 300), seed=4)
    assert check_rectified(good, np.roll(good, -3, axis=1)) == []


def test_vineyard_pairs_with_a_made_up_calibration_are_never_passed_silently(tmp_path, capsys):
    """../shared/data/ardvo_vineyard_olive_examples: every pair is refused or 'cannot verify', and
    `depth` says so on stderr (exit 0) or exits 2 under --strict."""
    from hawkstereo.pipeline import check_rectified

    folder = shared("ardvo_vineyard_olive_examples")
    lefts = sorted(folder.glob("*_left.jpg"))
    assert len(lefts) == 6
    unverified = []
    for left in lefts:
        right = left.with_name(left.name.replace("_left", "_right"))
        try:
            found = check_rectified(read_grey(left), read_grey(right))
        except HawkStereoError as exc:
            assert "does not look rectified" in str(exc)
            continue
        assert [w["check"] for w in found] == ["rectification-unverified"], left.name
        unverified.append(left)
    assert unverified
    left = unverified[0]
    right = left.with_name(left.name.replace("_left", "_right"))
    h, w = read_grey(left).shape
    (tmp_path / "calib.json").write_text(
        json.dumps({"fx": 600, "cx0": (w - 1) / 2, "cy": (h - 1) / 2, "baseline_meters": 0.12, "width": w, "height": h})
    )
    args = ["depth", left, right, "--calib", tmp_path / "calib.json", "--preset", "fast"]
    code, _, err = run([*args, "--out", tmp_path / "o"], capsys)
    assert code == 0 and "warning: cannot verify rectification" in err, err
    assert "rectification-unverified" in err.splitlines()[-1]
    code, _, err = run([*args, "--out", tmp_path / "s", "--strict"], capsys)
    assert code == 2 and one_line(err) and "cannot verify rectification" in err, err


# ---------------------------------------------------------------- class 1: never write into or delete what is not ours

FAST = ["--preset", "fast", "--matcher", "bm"]


def test_batch_refuses_a_folder_of_the_users_and_another_recordings_batch(tmp_path, capsys):
    a, b = folder_sequence(tmp_path / "a", frames=3), folder_sequence(tmp_path / "b", frames=2)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "summary.json").write_text("my own numbers\n")
    code, _, err = run(["batch", a, "--out", mine, *FAST], capsys)
    assert code == 2 and one_line(err) and "did not write (e.g. 'summary.json')" in err, err
    assert sorted(p.name for p in mine.iterdir()) == ["summary.json"]
    assert (mine / "summary.json").read_text() == "my own numbers\n"
    out = tmp_path / "out"
    assert run(["batch", a, "--out", out, *FAST], capsys)[0] == 0
    assert json.loads((out / "manifest.jsonl").read_text().splitlines()[0])["source"] == str(a.resolve())
    assert run(["batch", a, "--out", out, *FAST], capsys)[0] == 0  # the same recording again: resumed
    code, _, err = run(["batch", b, "--out", out, *FAST], capsys)
    assert code == 2 and one_line(err) and f"holds the batch of {a.resolve()}, not of {b.resolve()}" in err, err
    assert len(list((out / "frames").iterdir())) == 3


def test_batch_folder_from_before_the_header_is_still_resumed(tmp_path, capsys):
    from hawkstereo.outputs import claim_batch_folder

    a, b = folder_sequence(tmp_path / "a", frames=2), folder_sequence(tmp_path / "b", frames=2)
    out = tmp_path / "out"
    assert run(["batch", a, "--out", out, *FAST], capsys)[0] == 0
    journal = out / "manifest.jsonl"
    journal.write_text("\n".join(journal.read_text().splitlines()[1:]) + "\n")  # as written before issue 20
    claim_batch_folder(out, a)
    with pytest.raises(HawkStereoError, match="holds the batch of"):
        claim_batch_folder(out, b)  # summary.json names the source
    journal.write_text('{"some": "other tool"}\n')
    with pytest.raises(HawkStereoError, match="no hawkstereo batch journal"):
        claim_batch_folder(out, a)


def test_output_sets_delete_only_what_the_tool_recorded(tmp_path, capsys):
    from hawkstereo.outputs import DEPTH_FILES, output_set

    out = tmp_path / "map"
    out.mkdir()
    (out / ".notes.tmp").write_text("a user's hidden file")  # looked like a temporary name before issue 20
    with pytest.raises(HawkStereoError, match="did not write"):
        with output_set(out) as staging:
            (staging / "map.json").write_text("{}")
    assert (out / ".notes.tmp").read_text() == "a user's hidden file"
    # a folder of the tool's own files from before manifests, with a killed writer's temporary file: replaced
    legacy = tmp_path / "legacy"
    legacy.mkdir()
    (legacy / "depth.npy").write_bytes(b"old")
    (legacy / ".summary.json.k3j_a9z2.tmp").write_text("{")
    (legacy / ".cloud.abcd1234.tmp.ply").write_text("ply")
    with output_set(legacy, legacy_names=DEPTH_FILES) as staging:
        (staging / "depth.npy").write_bytes(b"new")
    assert sorted(p.name for p in legacy.iterdir()) == ["depth.npy", "manifest.json"]
    # a set with a file its manifest does not list (added by the user): not replaced, the file kept
    (legacy / "my_notes.txt").write_text("keep me")
    with pytest.raises(HawkStereoError, match="does not list .*'my_notes.txt'"):
        with output_set(legacy) as staging:
            (staging / "depth.npy").write_bytes(b"newer")
    assert (legacy / "my_notes.txt").read_text() == "keep me" and (legacy / "depth.npy").read_bytes() == b"new"
    # beside the folder: a dead run's leftovers are removed, a user's look-alike names are not
    (tmp_path / ".legacy.old-0123456789ab").mkdir()
    (tmp_path / ".legacy.old-mine").write_text("mine")
    (tmp_path / ".legacy.staging-my-notes.lock").write_text("mine")
    (legacy / "my_notes.txt").unlink()
    with output_set(legacy) as staging:
        (staging / "depth.npy").write_bytes(b"newer")
    assert not (tmp_path / ".legacy.old-0123456789ab").exists()
    assert (tmp_path / ".legacy.old-mine").read_text() == "mine"
    assert (tmp_path / ".legacy.staging-my-notes.lock").read_text() == "mine"


def test_map_refuses_a_folder_with_a_users_file(tmp_path, capsys):
    root = folder_sequence(tmp_path / "seq")
    out = tmp_path / "out"
    out.mkdir()
    (out / ".map.json.tmp").write_text("mine")
    code, _, err = run(["map", root, "--out", out, "--no-progress", *FAST], capsys)
    assert code == 2 and one_line(err) and "did not write" in err, err
    assert (out / ".map.json.tmp").read_text() == "mine"


# ---------------------------------------------------------------- class 5: resource attacks and noise

BOMB = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{chr(98 + i)}: &{chr(98 + i)} [{', '.join(['*' + chr(97 + i)] * 9)}]\n" for i in range(8)
)


def test_yaml_alias_bomb_and_oversized_files_are_refused_before_parsing(tmp_path, capsys):
    import time

    from hawkstereo.calib_formats import load_ros_camera_yaml
    from hawkstereo.rectify import load_kalibr_pair

    ros = tmp_path / "left.yaml"
    ros.write_text("image_width: 640\nimage_height: 480\ncamera_matrix: {data: [1]}\nprojection_matrix: []\n" + BOMB)
    start = time.perf_counter()
    with pytest.raises(HawkStereoError, match=r"uses a YAML alias \(\*a, line"):
        load_ros_camera_yaml(ros)
    kalibr = tmp_path / "sensor.yaml"
    kalibr.write_text(BOMB)
    with pytest.raises(HawkStereoError, match="uses a YAML alias"):
        load_kalibr_pair(kalibr, kalibr)
    write_image(tmp_path / "l.png", textured((480, 640)))
    image = tmp_path / "l.png"
    code, _, err = run(["depth", image, image, "--calib", f"{ros},{ros}", "--out", tmp_path / "o"], capsys)
    assert code == 2 and one_line(err) and "YAML alias" in err, err
    assert time.perf_counter() - start < 10  # 9^9 expanded items took 40 s and ended in 'out of memory'
    big = tmp_path / "calib.txt"
    big.write_text("cam0=[100 0 50; 0 100 50; 0 0 1]\nbaseline=100\n" + "#" * (2 << 20))
    with pytest.raises(HawkStereoError, match=r"is 2.1 MB, more than a calibration file holds \(1.0 MB at most\)"):
        load_calibration(big)


@pytest.mark.parametrize("value", ["inf", "1e-30", "nan", "-1", "20"])
def test_voxel_outside_its_range_is_refused_up_front(tmp_path, capsys, value):
    root = folder_sequence(tmp_path / "seq")
    code, _, err = run(["map", root, "--out", tmp_path / "o", "--voxel", value, "--no-progress"], capsys)
    assert code == 2 and one_line(err) and "outside the allowed range 0.001 .. 10 m" in err, err
    assert not (tmp_path / "o").exists()


def test_map_number_options_refuse_infinity(tmp_path, capsys):
    root = folder_sequence(tmp_path / "seq")
    for option in ("--max-relative-sigma", "--sigma-d", "--max-depth"):
        code, _, err = run(["map", root, "--out", tmp_path / "o", option, "inf", "--no-progress"], capsys)
        assert code == 2 and one_line(err) and option in err and "'inf' is not a positive number" in err, err


def test_a_full_disk_is_one_line_not_thousands(tmp_path, monkeypatch, capfd):
    """/dev/full fails every write with ENOSPC, as a full disk does: Open3D printed one 'RPly: Failed
    writing' line per failed write (4,073 in the probe) and returned True, publishing a cut PLY."""
    import hawkstereo.imageio
    from hawkstereo.geometry import write_cloud

    if not Path("/dev/full").exists():
        pytest.skip("needs /dev/full (Linux)")
    link = tmp_path / "full.ply"
    link.symlink_to("/dev/full")
    monkeypatch.setattr(hawkstereo.imageio, "write_atomically", lambda path, write: write(str(link)))
    xyz = np.random.default_rng(0).random((50_000, 3))
    with pytest.raises(HawkStereoError) as caught:
        write_cloud(tmp_path / "cloud.ply", xyz, xyz)
    message = str(caught.value)
    assert "\n" not in message and "cannot write point cloud" in message and "RPly: Failed writing" in message
    _, err = capfd.readouterr()
    assert "RPly" not in err, err[:300]
    monkeypatch.undo()
    write_cloud(tmp_path / "fine.ply", xyz[:10], xyz[:10])  # a normal write: silent, and still written
    assert (tmp_path / "fine.ply").stat().st_size > 0 and "RPly" not in capfd.readouterr()[1]


def test_field_of_view_is_measured_in_the_world_of_the_poses_used():
    from hawkstereo.mapping.evaluate import horizontal_fov_deg, world_up
    from hawkstereo.sequences.base import StereoSequence
    from hawkstereo.transforms import body_from_camera

    # a 17 deg wide view 10 m ahead, in the camera frame (x right, y down, z forward): ICP's world
    rng = np.random.default_rng(0)
    azimuth = np.radians(rng.uniform(-8.5, 8.5, 5000))
    height = rng.uniform(-1, 1, 5000)
    camera = np.stack([10 * np.sin(azimuth), height, 10 * np.cos(azimuth)], axis=1)
    seq = StereoSequence.__new__(StereoSequence)
    object.__setattr__(seq, "T_body_camera", body_from_camera())
    up = world_up(seq, "icp")
    assert np.allclose(up, [0, -1, 0])
    assert horizontal_fov_deg(camera, np.zeros(3), up=up) == pytest.approx(17, abs=1)
    assert horizontal_fov_deg(camera, np.zeros(3)) > 300  # about the optical axis: what map.json said
    # truth / IMU worlds are z up: the same view turned into that frame gives the same 17 deg
    world = camera @ body_from_camera()[:3, :3].T
    assert np.allclose(world_up(seq, "gt"), [0, 0, 1])
    assert horizontal_fov_deg(world, np.zeros(3), up=world_up(seq, "gt")) == pytest.approx(17, abs=1)


def test_map_json_field_of_view_under_icp_poses(tmp_path, capsys):
    root = folder_sequence(tmp_path / "seq", frames=4, disparity=12)
    out = tmp_path / "o"
    code, _, err = run(["map", root, "--out", out, "--no-progress", *FAST, "--poses", "icp"], capsys)
    assert code == 0, err
    fov = json.loads((out / "map.json").read_text())["hfov_deg"]
    assert 0 < fov["frame_measured"] <= fov["frame_nominal"] + 2, fov  # was 308 deg for this 62 deg view


# ---------------------------------------------------------------- class 3: warnings that stayed in JSON


def test_count_line_in_one_function():
    from hawkstereo.warnlog import count_line

    found = [{"check": c, "message": "m"} for c in ("textureless", "swapped-views", "textureless")]
    assert count_line(found) == "3 warnings: 2 textureless, 1 swapped-views"
    assert count_line([]) is None


def test_batch_and_map_count_their_warnings_and_map_json_carries_them(tmp_path, capsys):
    root = folder_sequence(tmp_path / "seq", frames=3, disparity=12)
    black = np.zeros((60, 120), np.uint8)
    for i in range(3):
        write_image(root / "left" / f"{i:03d}.png", black)
        write_image(root / "right" / f"{i:03d}.png", black)
    code, _, err = run(["batch", root, "--out", tmp_path / "b", *FAST], capsys)
    assert code == 0, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("hawkstereo: ") and "3 textureless" in last, err
    assert sum("no texture" in line and "warning: frame 0" in line for line in err.splitlines()) == 1, err
    assert not any("warning: frame 1" in line for line in err.splitlines()), err  # the first of each kind only
    code, _, err = run(["map", root, "--out", tmp_path / "m", "--no-progress", *FAST, "--poses", "icp"], capsys)
    assert code == 0, err
    summary = json.loads((tmp_path / "m" / "map.json").read_text())
    assert all(any(w["check"] == "textureless" for w in f["warnings"]) for f in summary["frames"])
    assert summary["warnings"][-1]["check"] == "empty-map" and "0 points" in summary["warnings"][-1]["message"]
    assert "1 empty-map" in err.strip().splitlines()[-1] and "textureless" in err.strip().splitlines()[-1], err


def test_depth_warnings_are_counted_last(tmp_path, capsys):
    image = textured((96, 160))
    write_image(tmp_path / "l.png", image)
    write_image(tmp_path / "r.png", image)  # identical views
    (tmp_path / "c.txt").write_text("cam0=[200 0 79.5; 0 200 47.5; 0 0 1]\nbaseline=100\nwidth=160\nheight=96\n")
    args = ["depth", tmp_path / "l.png", tmp_path / "r.png", "--calib", tmp_path / "c.txt", "--out", tmp_path / "o"]
    code, _, err = run([*args, *FAST, "--no-check-rectified"], capsys)
    assert code == 0 and "identical-views" in err.strip().splitlines()[-1], err


# ---------------------------------------------------------------- class 7: checkpoints never run pickled code


class _Payload:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (Path.write_text, (Path(self.marker), "ran"))


def test_checkpoints_are_loaded_weights_only(tmp_path):
    torch = pytest.importorskip("torch")
    from hawkstereo.sr.export import load_generator
    from hawkstereo.sr.srgan_init import generator_from_srgan

    marker = tmp_path / "marker"
    bad = tmp_path / "latest.pt"
    torch.save({"gen_config": {}, "gen": {}, "step": 1, "x": _Payload(str(marker))}, bad)
    for load in (load_generator, generator_from_srgan):
        with pytest.raises(HawkStereoError, match="cannot load"):
            load(bad)
        assert not marker.exists(), load.__name__


def test_eval_counts_its_warnings_and_depth_summary_keeps_the_calibrations(tmp_path, capsys):
    image = textured((96, 160))
    pair = tmp_path / "set" / "flat"
    pair.mkdir(parents=True)
    write_image(pair / "im0.png", image)
    write_image(pair / "im1.png", image)  # identical views
    write_pfm(pair / "disp0.pfm", np.full((96, 160), 5.0, np.float32))
    (pair / "calib.txt").write_text("cam0=[200 0 79.5; 0 200 47.5; 0 0 1]\nbaseline=0.1\nwidth=160\nheight=96\n")
    code, _, err = run(["eval", pair, "--out", tmp_path / "e", "--matcher", "bm", "--no-images"], capsys)
    assert code == 0, err
    last = err.strip().splitlines()[-1]
    assert "identical-views" in last and "1 calibration-baseline" in last, err
    args = ["depth", pair / "im0.png", pair / "im1.png", "--calib", pair / "calib.txt", "--out", tmp_path / "d"]
    assert run([*args, *FAST, "--no-check-rectified"], capsys)[0] == 0
    kept = json.loads((tmp_path / "d" / "summary.json").read_text())["calibration_warnings"]
    assert [w["check"] for w in kept] == ["calibration-baseline"]
    assert "metres given as millimetres" in kept[0]["message"]


def test_output_files_replace_only_their_own(tmp_path, capsys):
    """calibrate --out and map --rerun name a file: a user's file there is refused before any work."""
    mine = tmp_path / "notes.yaml"
    mine.write_text("my notes\n")
    left = shared("opencv_chessboard_stereo")
    args = ["calibrate", str(left / "left*.jpg"), str(left / "right*.jpg"), "--board", "9x6", "--out"]
    code, _, err = run([*args, mine], capsys)
    assert code == 2 and one_line(err) and "not one hawkstereo wrote" in err and mine.read_text() == "my notes\n", err
    root = folder_sequence(tmp_path / "seq")
    video = tmp_path / "holiday.rrd"
    video.write_bytes(b"not a recording")
    code, _, err = run(["map", root, "--out", tmp_path / "m", "--rerun", video, "--no-progress"], capsys)
    assert code == 2 and one_line(err) and "--rerun" in err and video.read_bytes() == b"not a recording", err
    assert not (tmp_path / "m").exists()
