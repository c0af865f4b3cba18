"""Presets, per-pixel uncertainty, the fair far-field measure, the tiled fovea and tiled HITNet."""

import json

import numpy as np
import pytest

from conftest import measured, shared, shifted_pair
from hawkstereo import uncertainty
from hawkstereo.calib import StereoCalibration, write_middlebury_calib
from hawkstereo.cli import main
from hawkstereo.errors import HawkStereoError
from hawkstereo.imageio import write_image
from hawkstereo.metrics import far_field_common
from hawkstereo.pipeline import far_tiles, run_pipeline
from hawkstereo.presets import DEFAULT_PRESET, PRESETS, resolve
from hawkstereo.stereo.learned import default_hitnet_path, tiled_match

CALIB = StereoCalibration(fx=400, fy=400, cx=119.5, cy=59.5, baseline_m=0.1, width=240, height=120, max_disparity=32)


def run(args, capsys):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def test_preset_table_and_resolution():
    from hawkstereo.enhance import ENHANCERS
    from hawkstereo.stereo import MATCHERS
    from hawkstereo.upscale import UPSCALERS

    # every stage a preset names is one the registries can build, so `--preset X` never fails on a name
    for name, stages in PRESETS.items():
        assert stages["enhance"] in ENHANCERS.names() and stages["upscale"] in UPSCALERS.names(), name
        assert {stages["matcher"], stages["fovea_matcher"] or stages["matcher"]} <= set(MATCHERS.names()), name
        assert stages["fovea_px"] is None or stages["upscale"] != "none", name  # a fovea needs an upscaler
    assert DEFAULT_PRESET in PRESETS and "hitnet" not in PRESETS[DEFAULT_PRESET]["matcher"]  # needs no model file
    assert resolve(None)["matcher"] == "sgbm"  # the API without a preset: unchanged defaults
    hawk = resolve("hawk", matcher="sgbm")
    assert hawk["matcher"] == "sgbm" and hawk["enhance"] == PRESETS["hawk"]["enhance"]
    assert resolve("hawk", upscale="none")["fovea_px"] is None
    with pytest.raises(HawkStereoError, match="unknown preset 'turbo'; known: fast, hawk, best"):
        resolve("turbo")


def test_a_preset_gives_its_matcher_parameters_only_to_its_own_matcher():
    from hawkstereo.presets import preset_params
    from hawkstereo.settings import PipelineSettings

    assert preset_params("best", PRESETS["best"]["matcher"]) == PRESETS["best"]["matcher_params"]
    assert preset_params("best", "sgbm") == {} and preset_params("hawk", "sgbm-3way") == {}
    assert preset_params(None, "hitnet-tiled") == {}
    best = PipelineSettings(preset="best")
    assert best.params == {"gate": PRESETS["best"]["matcher_params"]["gate"]}
    assert best.record()["matcher_params"] == best.params  # summary.json says what ran
    # what the caller gives wins; another matcher gets none of the preset's parameters
    assert PipelineSettings(preset="best", matcher_params={"gate": 0.0}).params == {"gate": 0.0}
    assert PipelineSettings(preset="best", matcher="sgbm-3way").params == {}


def test_stacked_fovea_runs_are_matched_in_one_crop_only_when_it_matches_fewer_pixels():
    from hawkstereo.pipeline import FOVEA_CONTEXT, _blocks, _crop

    tile, h, w, margin = 32, 320, 640, 20
    # a single run: its crop is the run with its context above, below and right, and the margin on the left
    assert _crop([(2, 3, 6)], tile, h, w, margin) == (64 - FOVEA_CONTEXT, 96 + FOVEA_CONTEXT, 96 - margin, 204)
    # three stacked runs over the same columns: one crop (3 x 32 + 24 rows against 3 x 56)
    stacked = [(2, 3, 6), (3, 3, 6), (4, 3, 6)]
    assert _blocks(stacked, tile, h, w, margin) == [stacked]
    # a run far to the side of the one above would widen the crop by more than it saves: apart
    apart = [(2, 0, 2), (3, 15, 20)]
    assert _blocks(apart, tile, h, w, margin) == [[r] for r in apart]
    # runs in the same row, or rows apart, never share a crop
    assert _blocks([(2, 0, 2), (2, 4, 6), (4, 0, 2)], tile, h, w, margin) == [[(2, 0, 2)], [(2, 4, 6)], [(4, 0, 2)]]
    for runs in (stacked, apart, [(0, 0, 20), (1, 0, 20), (2, 8, 9)]):
        blocks = _blocks(runs, tile, h, w, margin)
        assert sorted(r for b in blocks for r in b) == sorted(runs)
        area = [(y1 - y0) * (x1 - x0) for y0, y1, x0, x1 in (_crop(b, tile, h, w, margin) for b in blocks)]
        alone = [(y1 - y0) * (x1 - x0) for y0, y1, x0, x1 in (_crop([r], tile, h, w, margin) for r in runs)]
        assert sum(area) <= sum(alone)


def test_the_native_grid_is_the_mean_of_each_fine_block_with_half_its_pixels_valid():
    from hawkstereo.types import Disparity

    rng = np.random.default_rng(3)
    fine = (rng.random((9, 13)) * 40).astype(np.float32)
    fine[rng.random(fine.shape) < 0.35] = np.nan
    native = Disparity(fine, 2.0).to_native((4, 6)).values
    for y in range(4):
        for x in range(6):
            block = fine[2 * y : 2 * y + 2, 2 * x : 2 * x + 2]
            ok = np.isfinite(block)
            want = np.float32(block[ok].astype(np.float64).mean() / 2) if 2 * ok.sum() >= 4 else np.nan
            np.testing.assert_array_equal(native[y, x], want)


def test_uncertainty_fields(motorcycle):
    r = run_pipeline(motorcycle.left, motorcycle.right, motorcycle.calib, preset="hawk")
    d, s, c = r.disparity.values, r.depth_sigma_m, r.confidence
    assert s.shape == c.shape == d.shape and s.dtype == c.dtype == np.float32
    valid = np.isfinite(r.depth_m)
    assert np.array_equal(np.isfinite(s), valid)
    assert np.all(c[~valid] == 0) and c.min() >= 0 and c.max() <= 1 and c[valid].mean() > 0.3
    # sigma_Z = Z^2 sigma_d / (f B): precision falls with the square of range
    sigma_d = s[valid] * motorcycle.calib.fx * motorcycle.calib.baseline_m / r.depth_m[valid] ** 2
    table = uncertainty.shipped_table()["sources"]
    allowed = np.unique(np.concatenate([table[k]["sigma_d_px"] for k in r.config["uncertainty_sources"].values()]))
    assert np.isclose(sigma_d[:, None], allowed[None, :], rtol=1e-3).any(axis=1).all()
    # on the GT: the true depth lies within 2 sigma for 90-98 % of the pixels
    gt_depth = motorcycle.calib.depth_from_disparity(motorcycle.gt)
    ok = valid & np.isfinite(gt_depth)
    inside = np.abs(r.depth_m[ok] - gt_depth[ok]) <= 2 * s[ok]
    assert 0.90 <= inside.mean() <= 0.99


def test_uncertainty_fit_and_gate():
    rng = np.random.default_rng(0)
    bins = rng.integers(0, 3, 5000).astype(np.int16)
    e = np.abs(rng.normal(0, 0.2 * (1 + bins), 5000)).astype(np.float32)
    table = uncertainty.fit_table([{"m": (bins, e, e)}])
    sig = table["sources"]["m"]["sigma_d_px"]
    assert sig[0] < sig[1] < sig[2]  # rougher bins are less precise
    for b in range(3):
        assert np.mean(e[bins == b] <= 2 * sig[b]) == pytest.approx(0.95, abs=0.01)
    depth = np.array([1.0, 10.0, np.nan], np.float32)
    sigma = np.array([0.02, 0.2, np.nan], np.float32)
    assert uncertainty.sigma_gate(depth, sigma, 0.1, False).tolist() == [True, False, False]
    assert uncertainty.sigma_gate(depth, sigma, 0.03, True).tolist() == [True, True, False]
    assert uncertainty.parse_max_sigma("5%") == (0.05, True) and uncertainty.parse_max_sigma("0.5") == (0.5, False)
    with pytest.raises(HawkStereoError, match="--max-sigma"):
        uncertainty.parse_max_sigma("-1")


def test_far_field_common_cannot_be_won_by_dropping_pixels():
    calib = StereoCalibration(fx=100, fy=100, cx=50, cy=50, baseline_m=1.0, width=100, height=100)
    gt = np.full((100, 100), 5.0, np.float32)
    easy = np.broadcast_to(np.arange(100) < 50, gt.shape)
    honest = np.where(easy, gt + 0.05, gt + 1.0).astype(np.float32)  # the hard half: 1 px off
    dropper = np.where(easy, gt + 0.05, np.nan).astype(np.float32)  # the hard half: dropped
    fair = far_field_common({"honest": honest, "dropper": dropper}, gt, calib, 10.0)
    assert fair["honest"]["far_common_coverage"] == pytest.approx(50.0)
    assert fair["honest"]["far_rel_err_common"] == pytest.approx(fair["dropper"]["far_rel_err_common"], rel=1e-4)
    assert fair["dropper"]["far_rel_err_all"] > fair["honest"]["far_rel_err_all"]


def test_fovea_tiles_follow_the_far_area(motorcycle):
    r = run_pipeline(
        motorcycle.left, motorcycle.right, motorcycle.calib, matcher="sgbm-3way", upscale="bicubic", fovea_px=10.0
    )
    assert 0 < r.config["fovea_area_fraction"] < 0.5  # the background only, not the full frame
    coarse = np.full((64, 96), 30.0, np.float32)
    assert not far_tiles(coarse, 10.0).any()
    coarse[:32, :32] = 5.0
    assert far_tiles(coarse, 10.0).tolist() == [[True, False, False], [False, False, False]]
    left, right = shifted_pair(12)  # nothing far: no tile is super-resolved, the native result stays
    near = run_pipeline(left, right, CALIB, matcher="sgbm", upscale="bicubic", fovea_px=6.0)
    native = run_pipeline(left, right, CALIB, matcher="sgbm")
    assert near.config["fovea_area_fraction"] == 0.0
    np.testing.assert_array_equal(near.disparity.values, native.disparity.values)


def test_the_deep_fovea_across_only_matches_half_the_fine_pixels(monkeypatch):
    """`FOVEA_GRID` "across" (benchmarks/fovea_across.py): on a pair with an exact far disparity of 4 px every tile
    is deep; the fine grid's row pairs are alike (x1 down), and the deep values are the disparity, as with x2."""
    from hawkstereo import pipeline

    left, right = shifted_pair(4)
    kwargs = dict(matcher="sgbm-3way", upscale="bicubic", fovea_px=10.0)
    both = run_pipeline(left, right, CALIB, **kwargs)
    monkeypatch.setattr(pipeline, "FOVEA_GRID", "across")
    across = run_pipeline(left, right, CALIB, **kwargs)
    fine = across.disparity_fine.values
    assert across.disparity_fine.eta == 2.0 and fine.shape == both.disparity_fine.shape
    np.testing.assert_array_equal(fine[0::2], fine[1::2])
    for r in (both, across):
        assert r.config["fovea_area_fraction"] > 0.5
        inner = r.disparity.values[10:-10, 30:-10]
        assert np.isfinite(inner).mean() > 0.95 and np.nanmedian(np.abs(inner - 4.0)) < 0.05


class _Constant:
    """A fixed-size 'network' returning a constant: stitching must not leave seams or holes."""

    height, width = 60, 80

    def __init__(self):
        self.calls = 0

    def __call__(self, left, right):
        assert left.shape == (60, 80)
        self.calls += 1
        return np.full(left.shape, 3.5, np.float32)


def test_tiled_stitching_has_no_seams():
    fake = _Constant()
    view = np.zeros((150, 230), np.uint8)
    out = tiled_match(fake, view, view, max_disparity=10)
    assert out.shape == view.shape and np.all(out == np.float32(3.5)) and fake.calls > 4
    small = tiled_match(fake, view[:50], view[:50], max_disparity=10)  # lower than a tile: padded, not refused
    assert small.shape == (50, 230) and np.all(small == np.float32(3.5))
    with pytest.raises(HawkStereoError, match="no room"):
        tiled_match(fake, view, view, max_disparity=60)


def test_cli_default_preset_writes_uncertainty(tmp_path, motorcycle, capsys):
    folder = tmp_path / "pair"
    write_image(folder / "im0.png", motorcycle.left)
    write_image(folder / "im1.png", motorcycle.right)
    write_middlebury_calib(motorcycle.calib, folder / "calib.txt")
    base = ["depth", folder / "im0.png", folder / "im1.png", "--calib", folder / "calib.txt"]
    code, text, err = run([*base, "--out", tmp_path / "a"], capsys)
    assert code == 0, err
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert summary["settings"]["preset"] == "hawk" and summary["settings"]["enhance"] == PRESETS["hawk"]["enhance"]
    assert summary["pipeline"]["enhance"] == PRESETS["hawk"]["enhance"]  # what ran, as the settings say
    sigma = np.load(tmp_path / "a" / "uncertainty_m.npy")
    depth = np.load(tmp_path / "a" / "depth.npy")
    assert sigma.shape == depth.shape and np.array_equal(np.isfinite(sigma), np.isfinite(depth))
    assert (tmp_path / "a" / "uncertainty.png").is_file()
    code, _, _ = run(
        [*base, "--out", tmp_path / "b", "--max-sigma", "1%", "--min-depth", "2", "--max-depth", "3"], capsys
    )
    assert code == 0
    gated = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert 0 < gated["points"] < summary["points"]
    d2 = np.load(tmp_path / "b" / "depth.npy")
    assert np.nanmin(d2) >= 2 and np.nanmax(d2) <= 3  # limits apply to every output, not only the cloud
    for bad, words in ((["--preset", "turbo"], "unknown preset 'turbo'"), (["--max-sigma", "x"], "--max-sigma")):
        code, _, err = run([*base, "--out", tmp_path / "c", *bad], capsys)
        assert code == 2 and words in err and err.count("\n") == 1


def test_best_without_the_model_is_one_line(tmp_path, motorcycle, capsys, monkeypatch):
    monkeypatch.setenv("HAWKSTEREO_HITNET", str(tmp_path / "absent.onnx"))
    folder = tmp_path / "pair"
    write_image(folder / "im0.png", motorcycle.left)
    write_image(folder / "im1.png", motorcycle.right)
    write_middlebury_calib(motorcycle.calib, folder / "calib.txt")
    code, _, err = run(
        [
            "depth",
            folder / "im0.png",
            folder / "im1.png",
            "--calib",
            folder / "calib.txt",
            "--out",
            tmp_path / "o",
            "--preset",
            "best",
        ],
        capsys,
    )
    assert code == 2 and "absent.onnx" in err and "HAWKSTEREO_HITNET" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def _hitnet():
    if not default_hitnet_path().is_file():
        pytest.skip(f"needs the HITNet model at {default_hitnet_path()} (not present on this machine)")


@pytest.mark.slow
def test_tiled_hitnet_beats_squeezing(motorcycle):
    _hitnet()
    from hawkstereo.metrics import disparity_metrics

    squeezed = run_pipeline(motorcycle.left, motorcycle.right, motorcycle.calib, matcher="hitnet")
    tiled = run_pipeline(motorcycle.left, motorcycle.right, motorcycle.calib, matcher="hitnet-tiled")
    b_s = disparity_metrics(squeezed.disparity.values, motorcycle.gt)["bad3"]
    b_t = disparity_metrics(tiled.disparity.values, motorcycle.gt)["bad3"]
    # the squeezed run's own bad-3 is pinned once, in test_learned; here the claim: tiles halve it
    assert b_t == measured(5.11) and b_t < 0.5 * b_s
    fair = far_field_common(
        {"s": squeezed.disparity.values, "t": tiled.disparity.values}, motorcycle.gt, motorcycle.calib, 10.0
    )
    assert fair["t"]["far_rel_err_common"] == measured(0.369) and fair["s"]["far_rel_err_common"] == measured(1.312)


def test_learned_near_deep_fovea_far_fusion(motorcycle):
    _hitnet()
    from hawkstereo.metrics import disparity_metrics

    kw = dict(matcher="hitnet")
    learned = run_pipeline(motorcycle.left, motorcycle.right, motorcycle.calib, **kw)
    fused = run_pipeline(
        motorcycle.left,
        motorcycle.right,
        motorcycle.calib,
        upscale="bicubic",
        fovea_px=10.0,
        fovea_matcher="sgbm-3way",
        **kw,
    )
    near = learned.disparity.values > 12
    np.testing.assert_array_equal(fused.disparity.values[near], learned.disparity.values[near])
    assert (
        abs(
            disparity_metrics(fused.disparity.values, motorcycle.gt)["bad3"]
            - disparity_metrics(learned.disparity.values, motorcycle.gt)["bad3"]
        )
        < 0.5
    )
    fair = far_field_common(
        {"l": learned.disparity.values, "f": fused.disparity.values}, motorcycle.gt, motorcycle.calib, 10.0
    )
    assert fair["f"]["far_rel_err_common"] == measured(0.829) and fair["l"]["far_rel_err_common"] == measured(1.312)
    assert set(fused.config["disparity_sources"]) == {"hitnet", "sgbm-3way@x2"}


def test_eval_reports_fair_far_field_and_presets(tmp_path, capsys):
    data = shared()
    from hawkstereo.datasets import motorcycle_skimage
    from hawkstereo.evaluation import configs, evaluate

    rows = evaluate([motorcycle_skimage()], configs(["none"], ["none"], ["sgbm-3way"], presets=["hawk"]))
    assert [r["preset"] for r in rows] == ["hawk", None]
    assert all(np.isfinite(r["far_rel_err_common"]) and r["far_rel_err_all"] >= r["far_rel_err_common"] for r in rows)
    assert rows[0]["far_common_coverage"] == rows[1]["far_common_coverage"]
    assert data.is_dir()


def test_the_tile_rule_a_benchmark_varies_is_restored_and_orders_the_deep_area(motorcycle):
    from hawkstereo import pipeline
    from hawkstereo.bench.fovea_tiles import cases

    runs = cases()
    shipped = pipeline.FOVEA_TILE_MIN_FRACTION
    area = {k: runs[k](motorcycle.left, motorcycle.right, motorcycle.calib).config["fovea_area_fraction"]
            for k in ("0.02", "0.5", "1")}  # fmt: skip
    assert pipeline.FOVEA_TILE_MIN_FRACTION == shipped
    # a tile needing more of its pixels far is matched less often: the deep area only shrinks
    assert area["0.02"] > area["0.5"] >= area["1"] > 0
    assert (
        "fovea_area_fraction" not in runs["no deep fovea"](motorcycle.left, motorcycle.right, motorcycle.calib).config
    )
