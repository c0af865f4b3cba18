"""Library calls that replaced (or check) hand-written code give the old results.

Each test keeps the other formula as the reference: normal quantiles (statistics.NormalDist, which
spares HEHDR's first call scipy.special's 0.25 s import, against scipy's ndtri), the PFM writer
(numpy bytes -> cv2.imencode), the PFM reader against cv2.imread on standard files, and the fast
guided filter against cv2.ximgproc.guidedFilter.
"""

from __future__ import annotations

from statistics import NormalDist

import cv2
import numpy as np
import pytest

from conftest import SHARED_DATA
from hawkstereo.enhance import hehdr as hh
from hawkstereo.imageio import read_pfm, write_pfm

# ---------------------------------------------------------------- normal quantiles


def _old_normal_quantiles(p: np.ndarray) -> np.ndarray:
    """The replaced hehdr._normal_quantiles."""
    nd = NormalDist()
    return np.array([nd.inv_cdf(float(q)) for q in p], dtype=np.float64)


@pytest.mark.parametrize(("knots", "tail"), [(17, 0.5), (9, 1.5), (33, 0.1), (2, 10.0)])
def test_normal_knots_are_scipy_norm_ppf_and_the_old_quantiles(knots, tail):
    from scipy.stats import norm

    p = np.linspace(tail, 100.0 - tail, knots)
    new = hh._normal_knots(knots, tail)
    assert np.array_equal(new, _old_normal_quantiles(p / 100.0))  # the standard library's AS241
    np.testing.assert_allclose(new, norm.ppf(p / 100.0), rtol=0, atol=2e-15)  # scipy's ndtri: measured 1.3e-15


def test_hehdr_output_unchanged_by_the_quantile_function(motorcycle, monkeypatch):
    from scipy.special import ndtri

    left, right = motorcycle.left, motorcycle.right
    new = hh.hehdr(left, right)
    monkeypatch.setattr(hh, "_normal_knots", lambda k, t: ndtri(np.linspace(t, 100.0 - t, k) / 100.0))
    old = hh.hehdr(left, right)
    assert np.array_equal(new[0], old[0]) and np.array_equal(new[1], old[1])


def test_linear_tone_span_is_the_normal_1_to_99_percentile_span():
    from scipy.stats import norm

    assert hh.LINEAR_SPAN_SD == pytest.approx(norm.ppf(0.99) - norm.ppf(0.01), abs=5e-4)


# ---------------------------------------------------------------- PFM


def _old_pfm_bytes(array) -> bytes:
    """The replaced write_pfm: header, then little-endian float32 rows bottom-up."""
    array = np.asarray(array, dtype="<f4")
    height, width = array.shape
    return f"Pf\n{width} {height}\n-1\n".encode("ascii") + np.flipud(array).tobytes()


def _arrays():
    rng = np.random.default_rng(0)
    a = rng.normal(0, 50, (37, 53)).astype(np.float32)
    a[3, 4], a[5, 6], a[7, 8] = np.inf, -np.inf, np.nan
    yield a
    yield rng.uniform(0, 200, (5, 9))  # float64 input
    yield a[::2, 1::3]  # not contiguous
    yield np.arange(12, dtype=np.float32).reshape(1, 12)


@pytest.mark.parametrize("array", list(_arrays()))
def test_write_pfm_writes_the_old_bytes(tmp_path, array):
    write_pfm(tmp_path / "a.pfm", array)
    assert (tmp_path / "a.pfm").read_bytes() == _old_pfm_bytes(array)
    back = read_pfm(tmp_path / "a.pfm")
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back, np.asarray(array, np.float32))  # NaN and +-inf kept, top row first


def _real_pfms():
    return sorted(SHARED_DATA.rglob("*.pfm"))[:20] if SHARED_DATA.is_dir() else []


@pytest.mark.parametrize(
    "path",
    _real_pfms() or [pytest.param(None, marks=pytest.mark.skip("no PFM in shared data"))],
    ids=lambda p: p.parent.name if p else "none",
)
def test_read_pfm_agrees_with_opencv_on_real_files(path):
    ours = read_pfm(path)
    theirs = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if theirs.ndim == 3:
        theirs = theirs[:, :, ::-1]  # OpenCV returns colour PFMs as BGR
    assert ours.dtype == theirs.dtype == np.float32 and ours.shape == theirs.shape
    np.testing.assert_array_equal(ours, theirs)  # orientation, inf and NaN


@pytest.mark.parametrize("header", [b"Pf\n4 3\n-1\n", b"Pf\n4 3\n1\n", b"PF\n4 3\n-1.0\n"])
def test_read_pfm_agrees_with_opencv_on_both_byte_orders(tmp_path, header):
    channels = 3 if header.startswith(b"PF") else 1
    rng = np.random.default_rng(1)
    data = rng.normal(size=(3, 4, channels) if channels == 3 else (3, 4)).astype(np.float32)
    data.flat[2] = np.inf
    order = ">f4" if b"\n1\n" in header else "<f4"
    (tmp_path / "a.pfm").write_bytes(header + np.flipud(data).astype(order).tobytes())
    theirs = cv2.imread(str(tmp_path / "a.pfm"), cv2.IMREAD_UNCHANGED)
    if channels == 3:
        theirs = theirs[:, :, ::-1]
    np.testing.assert_array_equal(read_pfm(tmp_path / "a.pfm"), theirs)
    np.testing.assert_array_equal(read_pfm(tmp_path / "a.pfm"), data)


# ---------------------------------------------------------------- guided filter


def test_fast_guided_filter_is_the_guided_filter_of_opencv_contrib(motorcycle):
    """Without subsampling it is He et al.'s filter (cv2.ximgproc.guidedFilter) up to float32 round-off;
    at the 1/4 resolution hehdr uses, it stays close at hehdr's radius (measured: 3.4 ms vs 15 ms at 741x500)."""
    s = cv2.LUT(motorcycle.left, hh._log_lut(4.0))  # hehdr's log domain, range 3.6
    for radius, eps in ((8, 0.01), (20, 1e-3), (53, 0.01)):
        ref = cv2.ximgproc.guidedFilter(s, s, radius, eps, -1)
        exact = hh.fast_guided_filter(s, radius, eps, subsample=1)
        assert float(np.abs(exact - ref).max()) < 1e-4, radius  # measured 3.3e-5
    ref = cv2.ximgproc.guidedFilter(s, s, 53, 0.01, -1)
    fast = hh.fast_guided_filter(s, 53, 0.01, subsample=4)
    diff = np.abs(fast - ref)
    assert float(diff.mean()) < 5e-3 and float(diff.max()) < 0.05  # measured 2.5e-3 and 0.022
