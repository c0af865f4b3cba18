"""Hypothesis over the classes of issue 20: arbitrary values in the files a sequence folder and a batch
folder hold, arbitrary calibration numbers, arbitrary YAML: only a one-line HawkStereoError escapes, an
implausible calibration always warns, a plausible one never does."""

import json
import math
import tempfile
import warnings
from pathlib import Path

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from conftest import fuzz_settings, json_values
from hawkstereo.calib import StereoCalibration
from hawkstereo.calib_checks import MAX_BASELINE_M, MAX_FOCAL_RATIO, MIN_BASELINE_M, problems
from hawkstereo.errors import HawkStereoError
from hawkstereo.imageio import write_image

FUZZ = fuzz_settings()
JSON = json_values(max_leaves=24, max_list=5)
FIELDS = st.sampled_from(["T_body_camera", "frame_times_s", "trajectory"])


def _only_our_error(fn, *args, **kwargs):
    try:
        return fn(*args, **kwargs)
    except HawkStereoError as exc:
        assert "\n" not in str(exc)
        return None


def _folder(root: Path) -> Path:
    (root / "left").mkdir(parents=True)
    (root / "right").mkdir()
    image = np.random.default_rng(0).integers(0, 255, (40, 64), dtype=np.uint8)
    for i in range(3):
        write_image(root / "left" / f"{i}.png", image)
        write_image(root / "right" / f"{i}.png", image)
    (root / "calib.txt").write_text("cam0=[60 0 31.5; 0 60 19.5; 0 0 1]\nbaseline=100\nwidth=64\nheight=40\n")
    return root


@FUZZ
@given(info=JSON, field=FIELDS, value=JSON, text=st.text(max_size=40))
def test_sequence_json_values(info, field, value, text):
    from hawkstereo.sequences import open_sequence

    with tempfile.TemporaryDirectory() as tmp:
        root = _folder(Path(tmp) / "seq")
        content = {field: value} if isinstance(info, dict) else info
        (root / "sequence.json").write_text(json.dumps(content) if not text else json.dumps(content) + text)
        _only_our_error(open_sequence, root)


@FUZZ
@given(rows=st.lists(st.lists(st.floats() | st.integers(), min_size=8, max_size=9), min_size=1, max_size=4))
def test_poses_csv_values(rows):
    from hawkstereo.sequences import open_sequence

    with tempfile.TemporaryDirectory() as tmp:
        root = _folder(Path(tmp) / "seq")
        (root / "poses.csv").write_text("\n".join(",".join(repr(v) for v in r) for r in rows) + "\n")
        seq = _only_our_error(open_sequence, root)
        if seq is not None:
            assert seq.times_ns.dtype == np.int64


@FUZZ
@given(dtype=st.sampled_from(["f4", "f8", "i2", "u1", "c8", "O", "U3", "?"]), ndim=st.integers(0, 3))
def test_true_depth_arrays(dtype, ndim):
    from hawkstereo.sequences import open_sequence

    with tempfile.TemporaryDirectory() as tmp:
        root = _folder(Path(tmp) / "seq")
        (root / "depth").mkdir()
        shape = (40, 64, 2)[:ndim] if ndim != 2 else (40, 64)
        array = np.zeros(shape, dtype=dtype)
        for i in range(3):
            np.save(root / "depth" / f"{i}.npy", array, allow_pickle=True)
        seq = open_sequence(root)
        depth = _only_our_error(seq.true_depth, 0)
        if depth is not None:
            assert depth.shape == (40, 64) and depth.dtype == np.float32


@FUZZ
@given(lines=st.lists(JSON.map(json.dumps) | st.text(max_size=30), max_size=6))
def test_manifest_lines(lines):
    from hawkstereo.batch import read_manifest

    with tempfile.TemporaryDirectory() as tmp:
        text = "\n".join(lines).replace("NaN", "Infinity")
        (Path(tmp) / "manifest.jsonl").write_text(text)
        records = read_manifest(Path(tmp))
        assert all(isinstance(k, int) for k in records)


@FUZZ
@given(spec=st.text(alphabet="0123456789:-x ", max_size=8))
def test_frames_option(spec):
    from hawkstereo.options import parse_frames

    found = _only_our_error(parse_frames, spec)
    if found is not None:
        list(range(10))[found]  # a usable slice, never 'slice step cannot be zero'


@FUZZ
@given(text=st.text(alphabet="ab&*:[], \n-{}x", max_size=120))
def test_yaml_aliases_are_refused_and_nothing_else_changes(text):
    import yaml

    from hawkstereo.fields import load_yaml

    try:
        events = list(yaml.parse(text))
    except yaml.YAMLError:
        return  # a syntax error: the readers report it as before
    has_alias = any(isinstance(e, yaml.AliasEvent) for e in events)
    try:
        value = load_yaml(text, Path("f.yaml"))
    except HawkStereoError as exc:
        assert has_alias and "\n" not in str(exc)
        return
    except yaml.YAMLError:
        assert not has_alias  # e.g. a duplicate anchor: still the reader's syntax message
        return
    assert not has_alias and value == yaml.safe_load(text)


POSITIVE = st.floats(min_value=1e-6, max_value=1e6, allow_nan=False)


@FUZZ
@given(fx=POSITIVE, fy=POSITIVE, baseline=st.floats(min_value=1e-6, max_value=1e4), cx=st.floats(-2000, 2000))
def test_calibration_warnings_exactly_when_implausible(fx, fy, baseline, cx):
    calib = StereoCalibration(fx=fx, fy=fy, cx=cx, cy=100, baseline_m=baseline, width=640, height=400)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        found = {check for check, _ in problems(fx, fy, cx, 100, baseline, 640, 400)}
    assert ("calibration-baseline" in found) == (not MIN_BASELINE_M <= baseline <= MAX_BASELINE_M)
    assert ("calibration-focal" in found) == (max(fx, fy) / min(fx, fy) > MAX_FOCAL_RATIO)
    assert ("calibration-principal-point" in found) == (not -0.5 <= cx <= 639.5)
    assert math.isfinite(calib.baseline_m)
