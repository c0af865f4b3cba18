"""`best` on any pair (issue 19, item 2): the tile plan of ``hitnet-tiled``, coarse grids scaled back, pairs smaller
than a tile padded, the warning a coarse grid leaves in summary.json, and the one-line refusals (exit 2)."""

import json

import numpy as np
import pytest

from conftest import shifted_pair
from hawkstereo.calib import StereoCalibration, write_middlebury_calib
from hawkstereo.cli import main
from hawkstereo.errors import HawkStereoError
from hawkstereo.imageio import write_image
from hawkstereo.stereo.learned import (
    MIN_STEP,
    TilePlan,
    gated_match,
    plan_tiles,
    planned_match,
    tiled_match,
    tiled_params,
)
from test_learned import _tiny_model


def test_plan_tiles_keeps_full_resolution_while_each_tile_gives_min_step_px():
    p = plan_tiles(60, 320)
    assert (p.scale, p.max_disparity, p.overlap, p.reason, p.margin()) == (1.0, 60, 32, None, 64)
    assert MIN_STEP == 64 and plan_tiles(220, 320).scale == 1.0  # 220 + 4 + 32 = 256 = 320 - 64
    p = plan_tiles(221, 320)
    assert (p.scale, p.max_disparity) == (0.5, 110.5) and "221 px" in p.reason and "1/2 resolution" in p.reason
    assert plan_tiles(272, 320).scale == 0.5  # the full-size Middlebury pair `best` used to refuse
    assert plan_tiles(600, 320).scale == 0.25  # 300 + 36 > 256 at 1/2; 150 + 36 <= 256 at 1/4
    assert plan_tiles(300, 320, overlap=0).scale == 0.5 and plan_tiles(150, 320, overlap=120).scale == 0.5


def test_a_forced_plan_that_cannot_fit_is_one_line():
    assert plan_tiles(260, 320, scale=1.0).reason is None  # 264 + 32 <= 304: slow, but it fits
    with pytest.raises(HawkStereoError, match="272 px .* leave no room in a 320 px wide tile") as info:
        plan_tiles(272, 320, scale=1.0)
    assert "\n" not in str(info.value)
    for kwargs, words in (
        (dict(scale=2.0), "scale=2"),
        (dict(overlap=161), "overlap=161"),
    ):
        with pytest.raises(HawkStereoError, match=words):
            plan_tiles(60, 320, **kwargs)
    with pytest.raises(HawkStereoError, match="positive disparity range"):
        plan_tiles(0, 320)
    assert tiled_params({"scale": 0.5, "overlap": 16, "lr_check": 1, "gate": 0.2}) == (1.0, 0.5, 16, 0.2)
    assert tiled_params(None) == (0.0, None, 32, 0.0)  # scale 0 / absent: automatic; gate 0: every tile
    for bad in ({"scale": -1}, {"overlap": 2.5}, {"window": 5}, {"gate": 1.0}):
        with pytest.raises(HawkStereoError, match="hitnet-tiled"):
            tiled_params(bad)


class _Constant:
    """A fixed-size 'network' answering a constant disparity on its own grid."""

    height, width = 60, 80

    def __init__(self, value=3.5):
        self.value, self.calls = value, 0

    def __call__(self, left, right):
        assert left.shape == (60, 80) and right.shape == (60, 80)
        self.calls += 1
        return np.full(left.shape, self.value, np.float32)


def test_a_coarse_grid_scales_the_disparity_back_and_small_pairs_are_padded():
    view = np.zeros((150, 230), np.uint8)
    fake = _Constant()
    out = planned_match(fake, view, view, TilePlan(0.5, 5.0, 8))  # matched on 115x75: 3.5 px there, 7 px here
    assert out.shape == view.shape and np.all(out == np.float32(7.0))
    fake = _Constant()
    small = tiled_match(fake, view[:50, :70], view[:50, :70], max_disparity=10, overlap=8)  # smaller than a tile
    assert small.shape == (50, 70) and np.all(small == np.float32(3.5)) and fake.calls == 1
    fake = _Constant()
    skipped = tiled_match(fake, view, view, max_disparity=10, overlap=8, skip=lambda y0, x0: x0 > 0)
    assert fake.calls == 3 and np.all(skipped[:, :64] == np.float32(3.5)) and np.isnan(skipped[:, 80:]).all()


def test_the_network_runs_only_on_tiles_where_the_classic_result_is_unsure():
    view = np.zeros((150, 230), np.uint8)
    classic = np.ones(view.shape, np.float32)
    unsure = np.zeros(view.shape, bool)
    unsure[:, :40] = True  # half of the first column of windows' output: those run (0.5 > 0.3)
    unsure[:, 200:] = True  # 30 of the last column's 66 output px: those run
    unsure[:, 100:110] = True  # 10 of 66 in the second column's: skipped, so these come from the x1/2 grid
    fake = _Constant()
    out, n_run, n = gated_match(fake, view, view, TilePlan(1.0, 10.0, 8), classic, unsure, 0.3)
    # 12 windows (4 columns x 3 rows); 3 + 3 run, and the x1/2 grid (115x75) takes 4
    assert (n_run, n, fake.calls) == (10, 12, 10)
    assert np.all(out[:, :64] == 3.5) and np.all(out[:, 172:] == 3.5)
    assert np.all(out[:, 100:110] == 7.0)  # 3.5 px on the half grid
    assert np.all(out[:, 80:100] == 1.0) and np.all(out[:, 110:164] == 1.0)  # classic where it is sure
    fake = _Constant()
    plain, n_run, _ = gated_match(fake, view, view, TilePlan(1.0, 10.0, 8), classic, unsure, 0.3, coarse_fill=False)
    assert n_run == 6 and np.all(plain[:, 100:110] == 1.0)


def _pair_folder(tmp_path, shift=8, shape=(300, 700), max_disparity=300.0):
    left, right = shifted_pair(shift, shape=shape)
    h, w = shape
    calib = StereoCalibration(500.0, 500.0, w / 2, h / 2, 0.1, width=w, height=h, max_disparity=max_disparity)
    folder = tmp_path / "pair"
    write_image(folder / "im0.png", left)
    write_image(folder / "im1.png", right)
    write_middlebury_calib(calib, folder / "calib.txt")
    return folder, calib, left, right


def test_a_wide_range_is_served_on_a_coarser_grid_with_a_warning_in_summary_json(tmp_path, monkeypatch, capsys):
    model = tmp_path / "net.onnx"
    _tiny_model(model, "stacked", h=240, w=320, value=4.0)  # 4 px on the 1/2 grid = the pair's true 8 px
    monkeypatch.setenv("HAWKSTEREO_HITNET", str(model))
    folder, calib, left, right = _pair_folder(tmp_path)
    from hawkstereo.pipeline import run_pipeline

    res = run_pipeline(left, right, calib, matcher="hitnet-tiled")
    assert [w["check"] for w in res.warnings] == ["learned-coarse-grid"]
    assert "300 px" in res.warnings[0]["message"] and "1/2 resolution" in res.warnings[0]["message"]
    valid = np.isfinite(res.disparity.values)
    assert valid.mean() > 0.9 and np.all(res.disparity.values[valid] == np.float32(8.0))
    assert run_pipeline(left[:, :300], right[:, :300], calib.with_image_size(300, 300), matcher="hitnet-tiled").warnings
    base = ["depth", folder / "im0.png", folder / "im1.png", "--calib", folder / "calib.txt"]
    code = main([str(a) for a in [*base, "--out", tmp_path / "o", "--matcher", "hitnet-tiled", "--upscale", "none"]])
    err = capsys.readouterr().err
    assert code == 0, err
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert [w["check"] for w in summary["warnings"]] == ["learned-coarse-grid"]
    assert "learned-coarse-grid" in err  # and the command's last line counts it


def test_bad_tiles_and_models_are_one_line_exit_2(tmp_path, monkeypatch, capsys):
    model = tmp_path / "net.onnx"
    _tiny_model(model, "stacked", h=240, w=320, value=4.0)
    monkeypatch.setenv("HAWKSTEREO_HITNET", str(model))
    folder, _, _, _ = _pair_folder(tmp_path)
    base = ["depth", folder / "im0.png", folder / "im1.png", "--calib", folder / "calib.txt", "--upscale", "none"]
    sr_like = tmp_path / "sr.onnx"  # a valid ONNX file that is no stereo network: one 3-channel image in
    _one_image_model(sr_like)
    cases = (
        (["--matcher", "hitnet-tiled", "--param", "scale=1"], "leave no room in a 320 px wide tile"),
        (["--matcher", "hitnet-tiled", "--param", "overlap=400"], "overlap=400"),
        (["--matcher", f"onnx:{tmp_path / 'absent.onnx'}"], "absent.onnx"),
        (["--matcher", f"onnx:{sr_like}"], "sr.onnx has inputs"),
    )
    for i, (extra, words) in enumerate(cases):
        code = main([str(a) for a in [*base, "--out", tmp_path / f"o{i}", *extra]])
        err = capsys.readouterr().err
        assert code == 2 and words in err and err.count("\n") == 1, (extra, err)
        assert not (tmp_path / f"o{i}").exists()


def _one_image_model(path):
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper

    graph = helper.make_graph(
        [helper.make_node("Identity", ["image"], ["out"])],
        "sr",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, 24, 32])],
        [helper.make_tensor_value_info("out", TensorProto.FLOAT, [1, 3, 24, 32])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.save(model, str(path))
