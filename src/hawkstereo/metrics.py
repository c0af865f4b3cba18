"""Accuracy of disparity and depth: bad-N, EPE, density, far-field depth error, ranging.

Two views of the same errors are kept apart on purpose: with invalid pixels counted as bad
(what a user of the depth map gets) and on valid pixels only (how good the matches made are).
"""

from __future__ import annotations

import numpy as np

from hawkstereo.calib import StereoCalibration
from hawkstereo.errors import HawkStereoError

BAD_THRESHOLDS = (0.5, 1.0, 2.0, 3.0, 4.0)


def _key(threshold: float) -> str:
    return f"bad{threshold:g}"


def disparity_metrics(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None) -> dict:
    """Metrics in percent (bad-N, density, accuracy) and pixels (EPE) over pixels with GT.

    ``mask``: optional boolean array (e.g. non-occluded) restricting the pixels evaluated.
    """
    pred = np.asarray(pred, dtype=np.float32)
    gt = np.asarray(gt, dtype=np.float32)
    if pred.shape != gt.shape:
        raise HawkStereoError(f"prediction {pred.shape} and ground truth {gt.shape} differ in size")
    known = np.isfinite(gt)
    if mask is not None:
        known &= mask.astype(bool)
    n_known = int(known.sum())
    if n_known == 0:
        raise HawkStereoError("no ground-truth pixels to evaluate (all unknown or masked out)")
    valid = known & np.isfinite(pred)
    err = np.abs(pred - gt)
    err_valid = err[valid]
    n_valid = int(valid.sum())
    out = {"n_gt": n_known, "density": 100.0 * n_valid / n_known}
    for t in BAD_THRESHOLDS:
        good = int((err_valid <= t).sum())
        out[_key(t)] = 100.0 * (n_known - good) / n_known
        out[_key(t) + "_valid"] = 100.0 * (n_valid - good) / n_valid if n_valid else float("nan")
    out["epe"] = float(err_valid.mean()) if n_valid else float("nan")
    out["accuracy"] = 100.0 - out["bad3"]
    return out


def far_field_depth_error(pred: np.ndarray, gt: np.ndarray, calib: StereoCalibration, max_gt_disparity: float) -> dict:
    """Relative depth error |Z_pred - Z_gt| / Z_gt on pixels whose GT disparity <= threshold."""
    far = np.isfinite(gt) & (gt <= max_gt_disparity) & (gt + calib.doffs > 0)
    n_far = int(far.sum())
    if n_far == 0:
        return {
            "n_far": 0,
            "far_coverage": float("nan"),
            "far_rel_err_median": float("nan"),
            "far_rel_err_mean": float("nan"),
        }
    z_gt = calib.depth_from_disparity(np.where(far, gt, np.nan))
    z_pred = calib.depth_from_disparity(np.where(far, pred, np.nan))
    ok = far & np.isfinite(z_pred)
    rel = np.abs(z_pred[ok] - z_gt[ok]) / z_gt[ok]
    return {
        "n_far": n_far,
        "far_coverage": 100.0 * ok.sum() / n_far,
        "far_rel_err_median": 100.0 * float(np.median(rel)) if rel.size else float("nan"),
        "far_rel_err_mean": 100.0 * float(np.mean(rel)) if rel.size else float("nan"),
    }


INVALID_REL_ERR = 1.0  # "invalid counted": a far pixel without depth counts as 100 % relative error


def far_field_mask(gt: np.ndarray, calib: StereoCalibration, max_gt_disparity: float) -> np.ndarray:
    return np.isfinite(gt) & (gt <= max_gt_disparity) & (gt + calib.doffs > 0)


def relative_depth_error(pred: np.ndarray, gt: np.ndarray, calib: StereoCalibration, mask: np.ndarray) -> np.ndarray:
    """|Z_pred - Z_gt| / Z_gt on ``mask`` (NaN where the prediction gives no positive depth)."""
    z_gt = calib.depth_from_disparity(np.where(mask, gt, np.nan))
    z_pred = calib.depth_from_disparity(np.where(mask, pred, np.nan))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.abs(z_pred - z_gt) / z_gt


def far_field_common(preds: dict, gt: np.ndarray, calib: StereoCalibration, max_gt_disparity: float) -> dict:
    """A far-field comparison no method can win by dropping hard pixels.

    ``preds``: name -> disparity on the GT grid. For each name: ``far_rel_err_common`` = median relative
    depth error (%) on the far pixels (GT disparity <= threshold) that *every* method gave a depth to,
    ``far_rel_err_all`` = median over *all* far GT pixels with an invalid pixel counted as
    `INVALID_REL_ERR` (100 %) and errors capped there, and ``far_common_coverage`` = percent of the far
    pixels in the common set.
    """
    far = far_field_mask(gt, calib, max_gt_disparity)
    n_far = int(far.sum())
    if n_far == 0:
        nan = float("nan")
        return {k: {"far_rel_err_common": nan, "far_rel_err_all": nan, "far_common_coverage": nan} for k in preds}
    rel = {k: relative_depth_error(np.asarray(v, np.float32), gt, calib, far) for k, v in preds.items()}
    common = far.copy()
    for r in rel.values():
        common &= np.isfinite(r)
    out = {}
    for k, r in rel.items():
        capped = np.where(np.isfinite(r[far]), np.minimum(r[far], INVALID_REL_ERR), INVALID_REL_ERR)
        out[k] = {
            "far_rel_err_common": 100.0 * float(np.median(r[common])) if common.any() else float("nan"),
            "far_rel_err_all": 100.0 * float(np.median(capped)),
            "far_common_coverage": 100.0 * common.sum() / n_far,
        }
    return out


def ranging_stats(perceived_m: np.ndarray, true_m: float) -> dict:
    """The paper's ranging metrics: error ratio tau = |mean - L| / L (percent) and STD (metres)."""
    values = np.asarray(perceived_m, dtype=np.float64)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return {"tau": float("nan"), "std_m": float("nan"), "n": 0}
    return {
        "tau": 100.0 * abs(values.mean() - true_m) / true_m,
        "std_m": float(values.std(ddof=1)) if values.size > 1 else 0.0,
        "mean_m": float(values.mean()),
        "n": int(values.size),
    }


def finite_median(values) -> float | None:
    """Median of the finite values; None (JSON null, not NaN) when there are none (`depth`'s median depth)."""
    finite = values[np.isfinite(values)]
    return float(np.median(finite)) if finite.size else None
