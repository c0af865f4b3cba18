"""Learned matcher plug-in: ``onnx:PATH`` and the HITNet adapter."""

from pathlib import Path

import numpy as np
import pytest

from conftest import measured
from hawkstereo.errors import HawkStereoError
from hawkstereo.stereo.learned import HITNET_FILE, OnnxStereoMatcher, hitnet_default, make_onnx_matcher

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
HITNET = DATA / "stereo_models" / HITNET_FILE


def test_missing_model_is_one_clear_error(tmp_path):
    missing = tmp_path / "nope.onnx"
    with pytest.raises(HawkStereoError, match="nope.onnx"):
        make_onnx_matcher(str(missing))
    with pytest.raises(HawkStereoError):
        make_onnx_matcher("")


def test_unloadable_model_names_the_path(tmp_path):
    bad = tmp_path / "garbage.onnx"
    bad.write_bytes(b"this is not an onnx model")
    with pytest.raises(HawkStereoError, match="garbage.onnx") as info:
        make_onnx_matcher(str(bad))
    assert "\n" not in str(info.value)


def test_registry_names(tmp_path, monkeypatch):
    from hawkstereo.stereo import MATCHERS

    with pytest.raises(HawkStereoError, match="missing.onnx"):
        MATCHERS.get(f"onnx:{tmp_path / 'missing.onnx'}")
    monkeypatch.setenv("HAWKSTEREO_HITNET", str(tmp_path / "absent.onnx"))
    grey = np.zeros((24, 32), np.uint8)
    with pytest.raises(HawkStereoError, match="HAWKSTEREO_HITNET"):
        hitnet_default(grey, grey)


def _tiny_model(path: Path, layout: str, h: int = 24, w: int = 32, value: float = 2.0) -> None:
    """A constant-disparity ONNX 'network' to test the adapter without any real model."""
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper

    const = helper.make_tensor("c", TensorProto.FLOAT, [1], [value])
    zero = helper.make_tensor("z", TensorProto.FLOAT, [1], [0.0])
    if layout == "stacked":
        inputs = [helper.make_tensor_value_info("input", TensorProto.FLOAT, [1, 2, h, w])]
        nodes = [
            helper.make_node("ReduceMean", ["input"], ["m"], axes=[1], keepdims=1),
            helper.make_node("Mul", ["m", "z"], ["m0"]),
            helper.make_node("Add", ["m0", "c"], ["d"]),
            helper.make_node("Transpose", ["d"], ["out"], perm=[0, 2, 3, 1]),
        ]
        outputs = [helper.make_tensor_value_info("out", TensorProto.FLOAT, [1, h, w, 1])]
    else:
        inputs = [
            helper.make_tensor_value_info("left", TensorProto.FLOAT, [1, 3, h, w]),
            helper.make_tensor_value_info("right", TensorProto.FLOAT, [1, 3, h, w]),
        ]
        nodes = [
            helper.make_node("Sub", ["left", "right"], ["s"]),
            helper.make_node("ReduceMean", ["s"], ["m"], axes=[1], keepdims=0),
            helper.make_node("Mul", ["m", "z"], ["m0"]),
            helper.make_node("Add", ["m0", "c"], ["out"]),
        ]
        outputs = [helper.make_tensor_value_info("out", TensorProto.FLOAT, [1, h, w])]
    graph = helper.make_graph(nodes, "tiny", inputs, outputs, initializer=[const, zero])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.save(model, str(path))


@pytest.mark.parametrize("layout", ["stacked", "two"])
def test_adapter_resizes_and_scales_disparity(tmp_path, layout):
    path = tmp_path / f"tiny_{layout}.onnx"
    _tiny_model(path, layout)
    matcher = make_onnx_matcher(str(path))
    assert isinstance(matcher, OnnxStereoMatcher)
    left = np.random.default_rng(0).integers(0, 255, (48, 96), dtype=np.uint8)
    right = left.copy()
    left0 = left.copy()
    disp = matcher(left, right, calib=None, eta=1.0, params={})
    assert disp.shape == left.shape and disp.dtype == np.float32
    # 2 px at the model's 32 px width is 2 * 96 / 32 = 6 px at the input's width
    assert np.allclose(disp, 6.0, atol=1e-4)
    assert np.array_equal(left, left0)
    with pytest.raises(HawkStereoError):
        matcher(left, right, calib=None, eta=1.0, params={"num_disparities": 64})
    with pytest.raises(HawkStereoError):
        matcher(left, right[:, :50])


@pytest.mark.skipif(not HITNET.is_file(), reason=f"HITNet model not found at {HITNET}")
def test_hitnet_on_motorcycle_scales_disparities(motorcycle):
    import cv2

    from hawkstereo.metrics import disparity_metrics

    left, right, gt = motorcycle.left, motorcycle.right, motorcycle.gt
    matcher = make_onnx_matcher(str(HITNET))
    full = matcher(left, right, calib=None, eta=1.0, params={})
    assert full.shape == left.shape and full.dtype == np.float32
    bad3 = disparity_metrics(full, gt)["bad3"]
    assert bad3 == measured(11.25), bad3  # the whole frame squeezed into 320x240
    # the same scene at half size: disparities halve
    half = (left.shape[1] // 2, left.shape[0] // 2)
    small = matcher(
        cv2.resize(left, half, interpolation=cv2.INTER_AREA), cv2.resize(right, half, interpolation=cv2.INTER_AREA)
    )
    ratio = np.nanmedian(small) / np.nanmedian(full)
    assert 0.4 < ratio < 0.6, ratio


def test_left_right_check_exact():
    from hawkstereo.stereo.learned import left_right_consistent

    left = np.full((4, 10), 3.0, np.float32)
    right = np.full((4, 10), 3.0, np.float32)
    right[1, 4] = 6.0  # what the right view sees at x = 4 (met by left x = 7) is another surface
    left[2, 5] = np.nan
    ok = left_right_consistent(left, right, 1.0)
    expected = np.ones((4, 10), bool)
    expected[:, :3] = False  # x - d falls outside the right view
    expected[1, 7] = False
    expected[2, 5] = False
    np.testing.assert_array_equal(ok, expected)
    assert left_right_consistent(left, right, 3.0)[1, 7]  # within a 3 px tolerance it passes


def test_with_lr_check_runs_the_mirrored_pair_and_marks_failures():
    from hawkstereo.stereo.learned import with_lr_check

    calls = []

    def match(a, b):  # a fake network: 2 px everywhere, but the mirrored pass disagrees on one column
        calls.append(a)
        d = np.full(a.shape, 2.0, np.float32)
        if len(calls) == 2:
            d[:, -1 - 5] = 9.0  # right-view column 5, met by left column 7
        return d

    left = np.zeros((3, 12), np.uint8)
    out = with_lr_check(match, left, left, 1.0)
    assert len(calls) == 2
    assert np.isnan(out[:, 7]).all() and np.isnan(out[:, :2]).all()
    assert np.isfinite(np.delete(out, [0, 1, 7], axis=1)).all()
    calls.clear()
    assert np.isfinite(with_lr_check(match, left, left, 0.0)).all() and len(calls) == 1  # off: one pass, dense


@pytest.mark.parametrize("params", [{"window": 5}, {"lr_check": -1}, {"lr_check": float("nan")}])
def test_learned_matchers_refuse_bad_parameters(tmp_path, params):
    from hawkstereo.stereo.learned import lr_check_px

    with pytest.raises(HawkStereoError, match="lr_check"):
        lr_check_px(params, "hitnet-tiled")


@pytest.mark.slow
@pytest.mark.skipif(not HITNET.is_file(), reason=f"HITNet model not found at {HITNET}")
def test_hitnet_lr_check_drops_the_wrong_pixels(motorcycle):
    """Measured on Motorcycle: density 99.98 -> 85.6 %, bad-3 among the kept pixels 5.09 -> 1.80 %."""
    from hawkstereo.metrics import disparity_metrics
    from hawkstereo.stereo.learned import hitnet_tiled

    dense = disparity_metrics(
        hitnet_tiled(motorcycle.left, motorcycle.right, calib=motorcycle.calib), motorcycle.gt, motorcycle.mask
    )
    checked = disparity_metrics(
        hitnet_tiled(motorcycle.left, motorcycle.right, calib=motorcycle.calib, params={"lr_check": 1.0}),
        motorcycle.gt,
        motorcycle.mask,
    )
    assert 80.0 < checked["density"] < 90.0, checked["density"]
    assert dense["bad3_valid"] > 4.5 and checked["bad3_valid"] < 2.2, (dense, checked)


def test_a_learned_matcher_gets_the_classic_deep_fovea_and_only_its_own_parameter(tmp_path):
    from conftest import shifted_pair
    from hawkstereo.calib import StereoCalibration
    from hawkstereo.pipeline import run_pipeline

    path = tmp_path / "tiny.onnx"
    _tiny_model(path, "stacked", value=1.0)  # 1 px at 32 px wide: 6 px on the 192 px views, where the truth is
    left, right = shifted_pair(6, shape=(120, 192))
    calib = StereoCalibration(400.0, 400.0, 96.0, 60.0, 0.1, width=192, height=120, max_disparity=16)
    kw = dict(matcher=f"onnx:{path}", upscale="bicubic", fovea_px=10.0, check_rectification=False)
    res = run_pipeline(left, right, calib, matcher_params={"lr_check": 1.0, "block_size": 7}, **kw)
    # the deep fovea defaults to SGBM 3-way (the fusion of docs/presets.md), which takes block_size;
    # the network took lr_check: its constant answer passes the check where both views see the scene
    assert res.config["disparity_sources"] == [f"onnx:{path}", "sgbm-3way@x2"]
    assert res.config["fovea_matcher"] == "sgbm-3way"
    assert 0.5 < res.disparity.density < 1.0
    with pytest.raises(HawkStereoError, match="classic matcher"):
        run_pipeline(left, right, calib, fovea_matcher=f"onnx:{path}", **kw)
