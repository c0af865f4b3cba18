"""Data types that make the field's common mistakes impossible.

A `Disparity` is float32 pixels with NaN for invalid, and always says which grid it lives
on (``eta`` = its resolution relative to the native camera grid), so a disparity computed on
an x2 grid cannot be turned into depth with the native calibration by accident.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from hawkstereo.errors import HawkStereoError


@dataclass(frozen=True)
class Disparity:
    values: np.ndarray  # float32, HxW, pixels of this grid, NaN = invalid
    eta: float = 1.0  # grid scale relative to the native camera grid

    def __post_init__(self):
        if self.values.ndim != 2 or self.values.dtype != np.float32:
            raise HawkStereoError("Disparity values must be a 2-D float32 array")

    @property
    def shape(self) -> tuple[int, int]:
        return self.values.shape

    @property
    def density(self) -> float:
        return float(np.isfinite(self.values).mean())

    def to_native(self, native_shape: tuple[int, int] | None = None) -> Disparity:
        """Map to the native grid: average each eta x eta block of valid values, divide by eta.

        A native pixel centre x sits at eta (x + 0.5) - 0.5 on the fine grid, i.e. at the centre
        of its eta x eta block, so the block mean is the sample there. A block needs at least half
        of its pixels valid to give a value.
        """
        if self.eta == 1.0:
            return self
        eta = self.eta
        if native_shape is None:
            native_shape = (int(round(self.shape[0] / eta)), int(round(self.shape[1] / eta)))
        h, w = native_shape
        k = int(round(eta))
        if abs(eta - k) < 1e-9 and self.shape[0] >= h * k and self.shape[1] >= w * k:
            # k x k strided views summed in float64 (exact for float32 values, so the order does not matter):
            # several times quicker than a reduce over a 4-D reshape of the fine grid
            count = np.zeros((h, w), np.int64)
            total = np.zeros((h, w), np.float64)
            for dy in range(k):
                for dx in range(k):
                    part = self.values[dy : h * k : k, dx : w * k : k]
                    ok = np.isfinite(part)
                    count += ok
                    total += np.where(ok, part, 0.0)
            with np.errstate(invalid="ignore", divide="ignore"):
                mean = total / count
            mean[count * 2 < k * k] = np.nan
            native = (mean / eta).astype(np.float32)
        else:
            native = cv2.resize(self.values, (w, h), interpolation=cv2.INTER_NEAREST) / eta
        return Disparity(native.astype(np.float32), 1.0)
