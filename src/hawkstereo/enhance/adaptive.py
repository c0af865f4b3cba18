"""Enhancement only where it pays: HEHDR when the two views are lit differently, nothing when alike.

HEHDR's tone map wins large where lighting differs between the views (exposure, gamma, a real
re-exposure) and costs bad-3 where it does not: it stretches dark, noisy regions against SGBM's fixed
penalties (docs/hehdr.md section 5). Whether the views differ is read from the pair itself, before
matching: the grey-level distribution of a view barely moves with parallax, so the two views'
quantiles agree closely for a pair lit alike and part for one lit differently.

``lighting_mismatch``: mean over the 5th..95th percentiles (every 5) of ``|log((q_left + 8) / (q_right
+ 8))|``; the offset 8 keeps the darkest levels' sensor noise from dominating (as HEHDR's log offset).
The threshold was chosen by leave-one-out over the real GT pairs with their relit variants and the
rendered orchards (docs/hehdr.md, "Enhancement only where it pays").
"""

from __future__ import annotations

import numpy as np

from hawkstereo.enhance.classic import identity
from hawkstereo.enhance.hehdr import check_grey_views, hehdr

# below it the views count as lit alike: `hawkstereo bench adaptive`'s choice on all cases (0.0557, rounded;
# the same in 7 of its 9 leave-one-out folds), between the rendered orchards lit alike (at most 0.047) and the
# real rigs whose cameras differ in gain (Adirondack 0.064, ETH3D 0.121), where HEHDR pays (docs/hehdr.md)
MISMATCH_THRESHOLD = 0.056
QUANTILES = np.arange(5, 96, 5) / 100.0
LOG_OFFSET = 8.0


def _quantiles(view: np.ndarray) -> np.ndarray:
    """Grey-level quantiles of a uint8 view from its histogram (exact to the grey level, O(pixels))."""
    cdf = np.cumsum(np.bincount(view.ravel(), minlength=256)) / view.size
    return np.searchsorted(cdf, QUANTILES).astype(np.float64)


def lighting_mismatch(left: np.ndarray, right: np.ndarray) -> float:
    """How differently the two views are lit: 0 for identical grey-level distributions."""
    check_grey_views(left, right)
    ql, qr = _quantiles(left), _quantiles(right)
    return float(np.mean(np.abs(np.log((ql + LOG_OFFSET) / (qr + LOG_OFFSET)))))


def choose_enhancer(left: np.ndarray, right: np.ndarray, threshold: float = MISMATCH_THRESHOLD) -> tuple[str, float]:
    """The enhancer a pair needs ('hehdr' or 'none') and the mismatch it was chosen on."""
    mismatch = lighting_mismatch(left, right)
    return ("hehdr" if mismatch > threshold else "none"), mismatch


def auto_enhance(left: np.ndarray, right: np.ndarray, threshold: float = MISMATCH_THRESHOLD, **hehdr_params):
    """``hehdr`` (with ``hehdr_params``) when the views are lit differently, else the views unchanged; and the
    record of the choice (``enhance_chosen``, ``lighting_mismatch``) the pipeline writes into its config."""
    name, mismatch = choose_enhancer(left, right, threshold)
    out = hehdr(left, right, **hehdr_params) if name == "hehdr" else identity(left, right)
    return *out, {"enhance_chosen": name, "lighting_mismatch": round(mismatch, 4)}


def adaptive_hehdr(left: np.ndarray, right: np.ndarray, threshold: float = MISMATCH_THRESHOLD, **hehdr_params):
    """`auto_enhance` under the enhancers' contract (``--enhance auto``): the two views only."""
    return auto_enhance(left, right, threshold, **hehdr_params)[:2]
