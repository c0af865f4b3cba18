"""HEHDR (paper form and improved), multi-scale Retinex and the seeded lighting changes."""

from pathlib import Path

import numpy as np
import pytest

from hawkstereo.bench.relight import CHANGES, apply_change
from hawkstereo.enhance.hehdr import (
    fast_guided_filter,
    hehdr,
    hehdr_paper,
    match_clipping,
    reflectance_gamma,
    tanh_kernel,
)
from hawkstereo.enhance.retinex import msr
from hawkstereo.errors import HawkStereoError

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def _scene(h=120, w=160, seed=0):
    """Textured grey scene with smooth shading; the right view is the left shifted by 6 px."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0 : w + 8].astype(np.float32)
    texture = rng.uniform(0, 1, (h, w + 8)).astype(np.float32)
    shading = 0.35 + 0.5 * (xx / (w + 8)) * (0.6 + 0.4 * np.cos(yy / h * 3))
    img = np.clip(255 * shading * (0.6 + 0.4 * texture), 0, 255).astype(np.uint8)
    return img[:, 6 : w + 6].copy(), img[:, :w].copy()


ENHANCERS = {
    "hehdr": hehdr,
    "hehdr_paper": hehdr_paper,
    "hehdr_paper_shared": lambda a, b: hehdr_paper(a, b, stats="shared"),
    "hehdr_paper_all": lambda a, b: hehdr_paper(a, b, illum_region="all", beta=2.0),
    "hehdr_gauss_linear": lambda a, b: hehdr(a, b, illum="gaussian", tone="linear", domain="linear"),
    "hehdr_uniform": lambda a, b: hehdr(a, b, tone="uniform", illum="none", clip_match=False),
    "msr": msr,
}


@pytest.mark.parametrize("name", sorted(ENHANCERS))
def test_contract_size_dtype_determinism_no_mutation(name):
    left, right = _scene()
    left0, right0 = left.copy(), right.copy()
    out1 = ENHANCERS[name](left, right)
    out2 = ENHANCERS[name](left, right)
    assert np.array_equal(left, left0) and np.array_equal(right, right0), "inputs were mutated"
    assert len(out1) == 2
    for o, o2 in zip(out1, out2):
        assert o.dtype == np.uint8 and o.shape == left.shape
        assert np.array_equal(o, o2), "not deterministic"
        assert o is not left and o is not right
    assert int(out1[0].max()) - int(out1[0].min()) > 50, "output lost its contrast"


@pytest.mark.parametrize("fn", [hehdr, hehdr_paper, msr])
def test_flat_and_tiny_images(fn):
    flat = np.full((20, 30), 77, np.uint8)
    a, b = fn(flat, flat)
    assert a.shape == flat.shape and a.dtype == np.uint8
    tiny = np.arange(12, dtype=np.uint8).reshape(3, 4) * 20
    a, b = fn(tiny, tiny)
    assert a.shape == tiny.shape


def test_rejects_bad_input():
    left, right = _scene()
    with pytest.raises(HawkStereoError):
        hehdr(left.astype(np.float32), right)
    with pytest.raises(HawkStereoError):
        hehdr(np.dstack([left] * 3), right)
    with pytest.raises(HawkStereoError):
        hehdr_paper(left, right, stats="both")
    with pytest.raises(HawkStereoError):
        hehdr(left, right, tone="rainbow")


def test_tanh_kernel_keeps_the_extremes_and_lifts_mid_tones():
    i = np.linspace(0, 1, 101, dtype=np.float32)
    for alpha in (0.2, 0.5, 1.0, 2.0):
        h = tanh_kernel(i, alpha)
        assert h[0] == pytest.approx(0.0, abs=1e-6)
        assert h[-1] == pytest.approx(1.0, abs=1e-6)
        assert np.all(np.diff(h) > 0), "must stay monotone"
        assert np.all(h[1:-1] > i[1:-1]), "mid-tones must be lifted"
        lift = h - i
        assert 20 <= int(np.argmax(lift)) <= 60, "the lift peaks in the middle tones, not at an extreme"
    assert np.allclose(tanh_kernel(i, 0.0), i)


def test_overexposed_reflectance_is_lowered_and_the_rest_kept():
    rng = np.random.default_rng(1)
    r_n = np.tile(rng.uniform(0.05, 0.95, (50, 1)).astype(np.float32), (1, 60))
    illum = np.tile(np.linspace(0.1, 0.9, 60, dtype=np.float32), (50, 1))
    mean_i = float(illum.mean())
    out = reflectance_gamma(r_n, illum, mean_i, delta=0.5)
    over = illum > mean_i
    assert np.all(out[over] < r_n[over])
    assert np.array_equal(out[~over], r_n[~over])
    # the brighter the illumination, the stronger the lowering (same reflectance along a row)
    cols = np.flatnonzero(over[0])
    assert np.all(np.diff(out[:, cols], axis=1) <= 1e-7)


def test_paper_form_brightens_an_underexposed_view():
    left, right = _scene()
    dark = (left // 4).astype(np.uint8)
    a, _ = hehdr_paper(dark, dark, beta=2.0)
    assert a.mean() > dark.mean() + 20


def test_guided_filter_keeps_a_step_edge():
    step = np.zeros((40, 80), np.float32)
    step[:, 40:] = 1.0
    smooth = fast_guided_filter(step, 12, 1e-3, subsample=2)
    assert smooth[:, :30].max() < 0.1 and smooth[:, 50:].min() > 0.9
    assert abs(float(smooth.mean()) - 0.5) < 0.05


def test_match_clipping():
    left, right = _scene()
    over = np.clip(left.astype(np.float32) * 2.5, 0, 255).astype(np.uint8)
    a, b = match_clipping(left, over)
    frac = np.mean(over >= 254)
    assert frac > 0.1
    assert abs(np.mean(a >= a.max()) - frac) < 0.05, "the unclipped view must clip the same fraction"
    assert np.array_equal(b, over)
    a2, b2 = match_clipping(left, right)  # neither clips: unchanged
    assert np.array_equal(a2, left) and np.array_equal(b2, right)


@pytest.mark.parametrize("change", ["gain0.6", "gamma1.6"])
def test_hehdr_cancels_global_exposure_and_tone_changes(change):
    left, right = _scene()
    f = right.astype(np.float32) / 255
    f = 0.6 * f if change == "gain0.6" else f**1.6
    changed = np.clip(f * 255 + 0.5, 0, 255).astype(np.uint8)
    _, ref = hehdr(left, right)
    _, out = hehdr(left, changed)
    diff_hehdr = np.abs(out.astype(int) - ref).mean()
    diff_raw = np.abs(changed.astype(int) - right).mean()
    assert diff_hehdr < 4.0 and diff_hehdr < 0.25 * diff_raw


def test_lighting_changes_are_seeded_and_documented():
    left, _ = _scene()
    left0 = left.copy()
    for change in CHANGES:
        a = apply_change(left, change, pair="p")
        b = apply_change(left, change, pair="p")
        assert a.dtype == np.uint8 and a.shape == left.shape
        assert np.array_equal(a, b), change
    assert np.array_equal(left, left0)
    assert not np.array_equal(apply_change(left, "shadows", pair="p"), apply_change(left, "shadows", pair="q"))
    assert np.array_equal(apply_change(left, "none"), left)
    assert apply_change(left, "exposure0.4").mean() < 0.45 * left.mean()
    with pytest.raises(HawkStereoError):
        apply_change(left, "eclipse")


def _sgbm_bad3(left, right, gt, max_disp):
    from hawkstereo.calib import StereoCalibration
    from hawkstereo.metrics import disparity_metrics
    from hawkstereo.stereo.classic import match_sgbm

    h, w = left.shape
    calib = StereoCalibration(fx=1000.0, fy=1000.0, cx=w / 2, cy=h / 2, baseline_m=0.1, max_disparity=max_disp)
    return disparity_metrics(match_sgbm(left, right, calib=calib, eta=1.0, params={}), gt)["bad3"]


def test_hehdr_does_not_hurt_a_well_lit_pair(motorcycle):
    """skimage's Motorcycle (no shared data needed): hehdr within 1 bad-3 point of raw."""
    left, right, gt = motorcycle.left, motorcycle.right, motorcycle.gt
    raw = _sgbm_bad3(left, right, gt, 70.0)
    enh = _sgbm_bad3(*hehdr(left, right), gt, 70.0)
    assert enh <= raw + 1.0, (raw, enh)


@pytest.mark.skipif(
    not (DATA / "middlebury_2b-t" / "AdirondackE_right.png").is_file(),
    reason=f"shared data not found at {DATA} (AdirondackE)",
)
def test_gain_on_adirondackE_holds():
    """Measured with SGBM defaults: raw 36.2, HE 20.4, hehdr 20.3 bad-3 (docs/hehdr.md).

    Required here: hehdr gains at least 10 points on raw (measured 15.8) and stays within
    0.5 of histogram equalisation (measured 0.13 better).
    """
    import cv2

    from hawkstereo.imageio import read_disparity, read_grey

    b = DATA / "middlebury_2b-t"
    left, right = read_grey(b / "Adirondack_left.png"), read_grey(b / "AdirondackE_right.png")
    gt = read_disparity(b / "Adirondack_gt.png", png_scale=1)
    max_disp = 1.1 * float(np.nanmax(gt)) + 1.0
    raw = _sgbm_bad3(left, right, gt, max_disp)
    he = _sgbm_bad3(cv2.equalizeHist(left), cv2.equalizeHist(right), gt, max_disp)
    enh = _sgbm_bad3(*hehdr(left, right), gt, max_disp)
    assert raw - enh >= 10.0, (raw, enh)
    assert enh <= he + 0.5, (he, enh)


def test_clipped_pixels_stay_one_flat_level():
    left, _ = _scene()
    over = np.clip(left.astype(np.float32) * 2.0, 0, 255).astype(np.uint8)
    clipped = over == 255
    assert clipped.mean() > 0.05
    a, _ = hehdr(over, over)
    assert len(np.unique(a[clipped])) == 1
    assert a[clipped][0] >= a[~clipped].max()
