"""The OAK-D stereo rig and its mono sensors, as a model.

Geometry (exact, rectified): two pinholes with parallel optical axes, the right one
``baseline_m`` = 7.5 cm to the right (+x of the OpenCV camera frame: x right, y down, z
forward), 71.9 deg horizontal field of view, principal point at the image centre in the
pixel-centre convention of `hawkstereo.calib` (cx = (W - 1) / 2). The native grid is 1280x800;
640x400 is 2x2 binning, which is exactly `calib.scaled(0.5)`: an LR pixel centre sits at the
centre of its 2x2 HR block, cx' = 0.5 (cx + 0.5) - 0.5.

Sensor (OV9282-class global-shutter mono, numbers typical of 3 um pixels, not measured on a
device): radiance -> electrons with exposure time and a quantum scale; Poisson shot noise;
saturation at full well per native pixel; 2x2 binning averages the four charges (so the
binned pixel has the same full scale and half the shot-noise std); Gaussian read noise per
read-out pixel; analogue gain; 8-bit quantisation. Auto-exposure meters the noise-free
mean signal of the left view, raises the exposure time up to its cap (33 ms) and then the
gain (up to 8x), like the OAK-D's AE; dusk scenes hit the caps and come out dark and noisy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hawkstereo.calib import StereoCalibration
from hawkstereo.errors import HawkStereoError

OAKD_BASELINE_M = 0.075
OAKD_HFOV_DEG = 71.9
HR_SIZE = (1280, 800)  # (width, height), native
LR_SIZE = (640, 400)  # 2x2 binned


def oakd_calibration(
    resolution: str = "400p", baseline_m: float = OAKD_BASELINE_M, hfov_deg: float = OAKD_HFOV_DEG
) -> StereoCalibration:
    """Calibration of the synthetic rig at '800p' (native) or '400p' (2x2 binned)."""
    w, h = HR_SIZE
    fx = (w / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    hr = StereoCalibration(
        fx=fx, fy=fx, cx=(w - 1) / 2.0, cy=(h - 1) / 2.0, baseline_m=baseline_m, doffs=0.0, width=w, height=h
    )
    if resolution == "800p":
        return hr
    if resolution == "400p":
        return hr.scaled(0.5)
    raise HawkStereoError(f"unknown resolution '{resolution}'; use '400p' or '800p'")


def bin2x2(image: np.ndarray) -> np.ndarray:
    """Mean of each 2x2 block (float), as the sensor's binning mode does."""
    h, w = image.shape[:2]
    if h % 2 or w % 2:
        raise HawkStereoError(f"2x2 binning needs even image sizes, got {w}x{h}")
    img = np.asarray(image, dtype=np.float64)
    return img.reshape(h // 2, 2, w // 2, 2, *img.shape[2:]).mean(axis=(1, 3))


@dataclass(frozen=True)
class Exposure:
    time_ms: float
    gain: float

    def to_dict(self) -> dict:
        return {"time_ms": self.time_ms, "gain": self.gain}


@dataclass(frozen=True)
class SensorModel:
    full_well_e: float = 9000.0
    read_noise_e: float = 3.0
    # electrons per unit of rendered (linear, grey) radiance per millisecond of exposure
    quantum_scale: float = 6000.0
    max_exposure_ms: float = 33.0
    min_exposure_ms: float = 0.02
    max_gain: float = 8.0
    # AE target: mean signal as a fraction of full scale (after gain)
    target_level: float = 0.30

    def auto_exposure(self, radiance: np.ndarray) -> Exposure:
        """Exposure time and gain that bring the mean signal to ``target_level`` (caps apply)."""
        mean = float(np.mean(radiance))
        if not (mean > 0):
            return Exposure(self.max_exposure_ms, self.max_gain)
        needed = self.target_level * self.full_well_e / (self.quantum_scale * mean)  # gain x ms
        time_ms = min(max(needed, self.min_exposure_ms), self.max_exposure_ms)
        gain = min(max(needed / time_ms, 1.0), self.max_gain)
        return Exposure(time_ms, gain)

    def electrons(self, radiance: np.ndarray, exposure: Exposure) -> np.ndarray:
        return np.asarray(radiance, np.float64) * (self.quantum_scale * exposure.time_ms)

    def capture(
        self, radiance_hr: np.ndarray, exposure: Exposure, rng: np.random.Generator | None, binning: bool = False
    ) -> np.ndarray:
        """One 8-bit frame from noise-free native-grid radiance (HxW float).

        ``rng`` None gives the noise-free frame (still saturated and quantised).
        ``binning`` True gives the 2x2-binned frame (half width and height).
        """
        e = self.electrons(radiance_hr, exposure)
        if rng is not None:
            e = rng.poisson(np.maximum(e, 0.0)).astype(np.float64)
        e = np.minimum(e, self.full_well_e)
        if binning:
            e = bin2x2(e)
        if rng is not None:
            e = e + rng.normal(0.0, self.read_noise_e, e.shape)
        dn = e / self.full_well_e * 255.0 * exposure.gain
        return np.clip(np.rint(dn), 0, 255).astype(np.uint8)


def grey_from_rgb(rgb: np.ndarray) -> np.ndarray:
    """Linear RGB radiance to the mono sensor's response (Rec. 709 luminance weights)."""
    rgb = np.asarray(rgb, np.float32)
    if rgb.ndim == 2:
        return rgb
    return (0.2126 * rgb[..., 0] + 0.7152 * rgb[..., 1] + 0.0722 * rgb[..., 2]).astype(np.float32)
