"""Fuzz suite (issue 11): every reader and option parser, fed arbitrary and near-valid input, either
answers or raises `HawkStereoError` with a one-line message; nothing else escapes and nothing hangs.

Each case runs under a wall-clock limit (SIGALRM) on top of hypothesis' deadline; the examples per
test are few so the file stays under a minute (it runs in CI with the rest of the suite).
"""

import json
import signal
import string
from contextlib import contextmanager

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import shifted_pair
from hawkstereo.errors import HawkStereoError

FUZZ = settings(
    max_examples=100,
    deadline=None,  # no timing in tests: a loaded machine made single examples take 2.7 s
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    derandomize=True,
)
CASE_LIMIT_S = 20


@contextmanager
def time_limit(seconds=CASE_LIMIT_S):
    def handler(signum, frame):
        raise TimeoutError(f"a fuzz case ran for more than {seconds} s")

    previous = signal.signal(signal.SIGALRM, handler)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def answers_or_refuses(fn, *args, **kwargs):
    """Call ``fn``; only the project's error may escape, and its message is one line."""
    with time_limit():
        try:
            return fn(*args, **kwargs)
        except HawkStereoError as exc:
            assert "\n" not in str(exc) and str(exc).strip(), repr(str(exc))
            return None


# Tokens a careless or hostile file holds where a number belongs.
NUMBERISH = st.one_of(
    st.sampled_from(
        [
            "nan",
            "NaN",
            "inf",
            "-inf",
            "1e400",
            "-0",
            "0",
            "abc",
            "",
            "1,5",
            "0x10",
            "[]",
            "null",
            "1e-320",
            "999999999999",
            "-1",
            "3.5.1",
            "∞",
        ]
    ),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**12), 10**12).map(str),
)
KEYS = ["cam0", "cam1", "doffs", "baseline", "width", "height", "ndisp", "vmin", "vmax"]


def _rows(draw_list):
    return st.lists(NUMBERISH, min_size=0, max_size=13).map(" ".join)


@FUZZ
@given(fields=st.dictionaries(st.sampled_from(KEYS), _rows(None), max_size=9), base=st.booleans())
def test_middlebury_calib_text(tmp_path_factory, fields, base):
    from hawkstereo.calib_formats import load_calibration

    lines = ["cam0=[1000 0 300; 0 1000 200; 0 0 1]", "baseline=100", "width=640", "height=480"] if base else []
    lines += [f"{k}=[{v}]" if k.startswith("cam") else f"{k}={v}" for k, v in fields.items()]
    path = tmp_path_factory.mktemp("mb") / "calib.txt"
    path.write_text("\n".join(lines) + "\n")
    calib = answers_or_refuses(load_calibration, path)
    if base and not fields:  # the well-formed file loads (a loader refusing everything would fail here)
        assert calib is not None and calib.fx == 1000 and calib.baseline_m == 0.1
    if calib is not None:  # whatever loads is finite and in range
        assert all(np.isfinite(v) for v in (calib.fx, calib.fy, calib.cx, calib.cy, calib.baseline_m, calib.doffs))
        assert calib.fx > 0 and calib.baseline_m > 0
        assert calib.max_disparity is None or 0 < calib.max_disparity <= (calib.width or np.inf)


@FUZZ
@given(
    p0=st.lists(NUMBERISH, min_size=10, max_size=13),
    p1=st.lists(NUMBERISH, min_size=10, max_size=13),
    keys=st.sampled_from([("P0", "P1"), ("P1_roi", "P2_roi"), ("P2", "P3")]),
)
def test_kitti_and_karlsruhe_calib_text(tmp_path_factory, p0, p1, keys):
    from hawkstereo.calib_formats import load_calibration

    path = tmp_path_factory.mktemp("kitti") / "calib.txt"
    path.write_text(f"{keys[0]}: {' '.join(p0)}\n{keys[1]}: {' '.join(p1)}\n")
    answers_or_refuses(load_calibration, path)


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.floats(allow_nan=False) | st.integers(-(10**20), 10**20) | st.text(max_size=8),
    lambda children: st.lists(children, max_size=3) | st.dictionaries(st.text(max_size=5), children, max_size=3),
    max_leaves=8,
)


@FUZZ
@given(
    fields=st.dictionaries(
        st.sampled_from(["fx", "fy", "cx0", "cx1", "cy", "baseline_meters", "width", "height", "other"]),
        JSON_VALUES,
        max_size=9,
    ),
    top=st.one_of(st.none(), JSON_VALUES),
)
def test_depthai_json(tmp_path_factory, fields, top):
    from hawkstereo.calib_formats import load_calibration

    folder = tmp_path_factory.mktemp("json")
    (folder / "a.json").write_text(json.dumps(fields))
    answers_or_refuses(load_calibration, folder / "a.json")
    (folder / "b.json").write_text(json.dumps(top))
    answers_or_refuses(load_calibration, folder / "b.json")


@FUZZ
@given(data=st.binary(max_size=400))
def test_any_bytes_as_calibration(tmp_path_factory, data):
    from hawkstereo.calib_formats import load_calibration

    folder = tmp_path_factory.mktemp("bytes")
    for name in ("calib.txt", "calib.json"):
        (folder / name).write_bytes(data)
        answers_or_refuses(load_calibration, folder / name)


@FUZZ
@given(
    kind=st.sampled_from(["Pf", "PF", "P6", ""]),
    w=st.integers(-5, 40),
    h=st.integers(-5, 40),
    scale=st.sampled_from(["-1", "1", "0", "nan", "inf", "x", "-1.0e3"]),
    extra=st.integers(-8, 8),
    junk=st.binary(max_size=64),
)
def test_pfm_headers(tmp_path_factory, kind, w, h, scale, extra, junk):
    from hawkstereo.imageio import read_disparity, read_pfm

    n = max(0, w * h * (3 if kind == "PF" else 1) + extra)
    path = tmp_path_factory.mktemp("pfm") / "d.pfm"
    path.write_bytes(f"{kind}\n{w} {h}\n{scale}\n".encode() + np.ones(n, "<f4").tobytes() + junk[:0])
    out = answers_or_refuses(read_pfm, path)
    if out is not None:
        assert out.shape[:2] == (h, w) and out.dtype == np.float32
    path.write_bytes(junk)
    answers_or_refuses(read_pfm, path)
    answers_or_refuses(read_disparity, path)


@FUZZ
@given(
    data=st.binary(max_size=600),
    suffix=st.sampled_from([".png", ".npy", ".npz", ".pfm", ".jpg"]),
    png_scale=st.sampled_from([None, 1, 4]),
)
def test_any_bytes_as_image_or_ground_truth(tmp_path_factory, data, suffix, png_scale):
    from hawkstereo.imageio import read_disparity, read_grey, read_rgb

    path = tmp_path_factory.mktemp("img") / f"x{suffix}"
    path.write_bytes(data)
    for fn in (read_grey, read_rgb):
        answers_or_refuses(fn, path)
    answers_or_refuses(read_disparity, path, png_scale=png_scale)


@FUZZ
@given(
    shape=st.lists(st.integers(0, 6), min_size=0, max_size=4),
    dtype=st.sampled_from(["float32", "float64", "int8", "uint16", "bool", "complex64", "U3", "O"]),
    npz=st.booleans(),
)
def test_ground_truth_arrays(tmp_path_factory, shape, dtype, npz):
    from hawkstereo.imageio import read_disparity

    folder = tmp_path_factory.mktemp("npy")
    array = np.zeros(shape, dtype=dtype)
    if npz:
        path = folder / "gt.npz"
        np.savez(path, array) if dtype != "O" else np.savez(path, a=np.array([None], dtype=object))
    else:
        path = folder / "gt.npy"
        np.save(path, array, allow_pickle=True)
    out = answers_or_refuses(read_disparity, path)
    if out is not None:
        assert out.ndim == 2 and out.dtype == np.float32


@FUZZ
@given(data=st.binary(max_size=300))
def test_any_bytes_as_checkpoint(tmp_path_factory, data):
    pytest.importorskip("torch")
    from hawkstereo.sr.export import load_generator

    path = tmp_path_factory.mktemp("ck") / "latest.pt"
    path.write_bytes(data)
    answers_or_refuses(load_generator, path)


@FUZZ
@given(payload=JSON_VALUES)
def test_checkpoint_of_the_wrong_shape(tmp_path_factory, payload):
    torch = pytest.importorskip("torch")
    from hawkstereo.sr.export import load_generator

    path = tmp_path_factory.mktemp("ck") / "ck.pt"
    torch.save({"gen_config": payload, "gen": payload, "step": 1} if isinstance(payload, dict) else payload, path)
    answers_or_refuses(load_generator, path)


# ---------------------------------------------------------------- option parsers

STAGE_TEXT = st.one_of(
    st.sampled_from(
        [
            "none",
            "he",
            "clahe",
            "bicubic",
            "sgbm",
            "bm",
            "onnx",
            "onnx:",
            "onnx: ",
            "sgbm:7",
            "he:foo",
            ":",
            "",
            " ",
            "SGBM",
            "hitnet:x",
            "onnx:/nonexistent.onnx",
            "lanczos:2",
        ]
    ),
    st.text(alphabet=string.printable, max_size=12),
)


@FUZZ
@given(spec=STAGE_TEXT)
def test_registry_names(spec):
    from hawkstereo.enhance import ENHANCERS
    from hawkstereo.stereo import MATCHERS
    from hawkstereo.upscale import UPSCALERS

    for registry in (ENHANCERS, UPSCALERS, MATCHERS):
        fn = answers_or_refuses(registry.get, spec)
        # a registered name builds a stage; anything else (a factory with a missing file included) is refused
        assert (fn is not None) == (spec.strip() in registry.names() and spec.strip() != "onnx"), (registry.kind, spec)
        assert fn is None or callable(fn)


@FUZZ
@given(
    items=st.lists(
        st.one_of(
            st.builds(
                lambda k, v: f"{k}={v}",
                st.sampled_from(["block_size", "num_disparities", "min_disparity", "speckle_window", "nope", ""]),
                NUMBERISH,
            ),
            st.text(max_size=10),
        ),
        max_size=4,
    ),
    matcher=st.sampled_from(["bm", "sgbm", "sgbm-hh"]),
)
def test_matcher_parameters(items, matcher):
    from hawkstereo.calib import StereoCalibration
    from hawkstereo.options import parse_params
    from hawkstereo.stereo.classic import BM_PARAMS, SGBM_PARAMS, resolve_params

    params = answers_or_refuses(parse_params, tuple(items))

    def number(text):
        try:
            float(text)
            return True
        except ValueError:
            return False

    # NAME=NUMBER items are parsed (a parser that refused everything would fail here), anything else refused
    well_formed = all("=" in item and number(item.partition("=")[2]) for item in items)
    assert (params is not None) == well_formed, items
    if params is None:
        return
    calib = StereoCalibration(fx=100, fy=100, cx=50, cy=50, baseline_m=0.1, width=640, height=480)
    specs = BM_PARAMS if matcher == "bm" else SGBM_PARAMS
    resolved = answers_or_refuses(resolve_params, specs, params, calib, 1.0, 640)
    if resolved is not None:  # what the matcher gets is finite and within each parameter's range
        assert all(np.isfinite(v) for v in resolved.values())
        assert resolved["num_disparities"] % 16 == 0 and resolved["num_disparities"] > 0


@FUZZ
@given(
    value=st.one_of(NUMBERISH, st.none()),
    upscale=st.sampled_from(["none", "bicubic"]),
    fovea=st.lists(st.one_of(NUMBERISH, st.just("none")), max_size=3),
)
def test_fovea_and_thresholds(value, upscale, fovea):
    import click

    from hawkstereo.checks import check_fovea
    from hawkstereo.evaluation import configs
    from hawkstereo.options import PositiveFloat

    answers_or_refuses(check_fovea, value, upscale)
    answers_or_refuses(configs, ["none"], [upscale], ["sgbm"], fovea)
    with time_limit():
        try:
            number = PositiveFloat().convert(value, None, None)
            assert np.isfinite(number) and number > 0
        except click.BadParameter:
            pass


# ---------------------------------------------------------------- the pipeline and the CLI


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
@given(
    h=st.one_of(st.integers(1, 20), st.integers(16, 80)),
    w=st.one_of(st.integers(1, 20), st.integers(40, 160)),
    content=st.sampled_from(["noise", "flat", "shift", "swap"]),
    matcher=st.sampled_from(["bm", "sgbm", "sgbm-3way", "sgbm-hh"]),
    upscale=st.sampled_from(["none", "bicubic"]),
    max_d=st.one_of(st.none(), st.floats(0.5, 200)),
    fovea=st.one_of(st.none(), st.floats(-2, 40)),
    block=st.one_of(st.none(), st.integers(1, 40)),
)
def test_pipeline_on_arbitrary_small_pairs(h, w, content, matcher, upscale, max_d, fovea, block):
    from hawkstereo.calib import StereoCalibration
    from hawkstereo.pipeline import run_pipeline

    rng = np.random.default_rng(h * 1000 + w)
    if content == "noise":
        left, right = rng.integers(0, 256, (2, h, w), dtype=np.uint8)
    elif content == "flat":
        left = right = np.full((h, w), 128, np.uint8)
    else:
        left, right = shifted_pair(3, (h, w))
        if content == "swap":
            left, right = right, left
    calib = answers_or_refuses(
        StereoCalibration, fx=100.0, fy=100.0, cx=w / 2, cy=h / 2, baseline_m=0.1, max_disparity=max_d
    )
    if calib is None:
        return
    params = {} if block is None else {"block_size": float(block)}
    result = answers_or_refuses(
        run_pipeline, left, right, calib, matcher=matcher, upscale=upscale, matcher_params=params, fovea_px=fovea
    )
    if result is not None:
        assert result.disparity.shape == (h, w) and result.depth_m.shape == (h, w)
        assert all(set(x) == {"check", "message"} for x in result.warnings)


@pytest.fixture(scope="module")
def small_pair(tmp_path_factory):
    from hawkstereo.calib import StereoCalibration, write_middlebury_calib
    from hawkstereo.imageio import write_image

    folder = tmp_path_factory.mktemp("pair")
    left, right = shifted_pair(6, (64, 128))
    write_image(folder / "l.png", left)
    write_image(folder / "r.png", right)
    write_middlebury_calib(
        StereoCalibration(fx=100, fy=100, cx=64, cy=32, baseline_m=0.1, width=128, height=64, max_disparity=16),
        folder / "calib.txt",
    )
    return folder


OPTION_VALUES = {
    "--matcher": st.sampled_from(["bm", "sgbm", "sgbm:7", "onnx:", "nope", ""]),
    "--enhance": st.sampled_from(["none", "he", "clahe", "he:foo", "retinex"]),
    "--upscale": st.sampled_from(["none", "bicubic", "onnx:", "lanczos"]),
    "--param": st.sampled_from(["block_size=7", "block_size=nan", "num_disparities=1e6", "x=1", "block_size"]),
    "--fovea": NUMBERISH,
    "--max-depth": NUMBERISH,
    "--max-megapixels": NUMBERISH,
}


@settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    derandomize=True,
)
@given(
    options=st.dictionaries(st.sampled_from(sorted(OPTION_VALUES)), st.just(None), max_size=4).flatmap(
        lambda keys: st.fixed_dictionaries({k: OPTION_VALUES[k] for k in keys})
    ),
    strict=st.booleans(),
)
def test_depth_command_options(small_pair, tmp_path_factory, capsys, options, strict):
    from hawkstereo.cli import main

    args = [
        "depth",
        str(small_pair / "l.png"),
        str(small_pair / "r.png"),
        "--calib",
        str(small_pair / "calib.txt"),
        "--out",
        str(tmp_path_factory.mktemp("o") / "out"),
        "--no-check-rectified",
    ]
    for key, value in options.items():
        args += [key, value]
    if strict:
        args.append("--strict")
    with time_limit():
        code = main(args)
    _, err = capsys.readouterr()
    assert code in (0, 2), (args, err)
    assert "Traceback" not in err
    if code == 2:
        assert err.endswith("\n") and err.strip().splitlines()[-1].startswith("hawkstereo: error:")
