"""Rectified stereo calibration: the numbers that turn disparity into metres.

Convention (Middlebury): left camera intrinsics fx, fy, cx, cy in pixels; ``doffs`` is the
x-difference of the principal points (cx_right - cx_left) in pixels; depth
``Z = fx * baseline_m / (d + doffs)``. Every loader returns the same type.
"""

from __future__ import annotations

import json
import math
import numbers
import re
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from hawkstereo.errors import HawkStereoError


@dataclass(frozen=True)
class StereoCalibration:
    fx: float
    fy: float
    cx: float
    cy: float
    baseline_m: float
    doffs: float = 0.0
    width: int | None = None
    height: int | None = None
    # Disparity range hint on this grid (Middlebury ndisp / vmin / vmax), when known.
    max_disparity: float | None = None
    min_disparity: float | None = None
    # Where it was read from, for the run records (summary.json, frame.json, map.json); not geometry.
    source_file: str | None = field(default=None, compare=False)
    source_format: str | None = field(default=None, compare=False)

    def __post_init__(self):
        """The one validation every loader goes through: finite numbers in range, stored as floats/ints."""

        def number(name):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
                raise HawkStereoError(f"calibration field '{name}' must be a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))  # numpy scalars would not serialise to JSON
            return float(value)

        for name in ("fx", "fy", "baseline_m"):
            if number(name) <= 0:
                raise HawkStereoError(
                    f"calibration field '{name}' must be a positive number, got {getattr(self, name)!r}"
                )
        for name in ("cx", "cy", "doffs"):
            number(name)
        for name in ("width", "height"):
            value = getattr(self, name)
            if value is None:
                continue
            if (
                isinstance(value, bool)
                or not isinstance(value, numbers.Real)
                or not math.isfinite(value)
                or value != int(value)
                or value < 1
            ):
                raise HawkStereoError(
                    f"calibration field '{name}' must be a positive whole number of pixels, got {value!r}"
                )
            object.__setattr__(self, name, int(value))
        for name in ("max_disparity", "min_disparity"):
            if getattr(self, name) is not None:
                number(name)
        if self.max_disparity is not None:
            if self.max_disparity <= 0:
                raise HawkStereoError(
                    f"calibration max_disparity (vmax/ndisp) must be positive, got {self.max_disparity:g}"
                )
            if self.width is not None and self.max_disparity > self.width:
                raise HawkStereoError(
                    f"calibration max_disparity (vmax/ndisp) {self.max_disparity:g} px exceeds "
                    f"the image width {self.width} px"
                )
            if self.min_disparity is not None and self.min_disparity >= self.max_disparity:
                raise HawkStereoError(
                    f"calibration min_disparity (vmin) {self.min_disparity:g} must be below max_disparity (vmax) "
                    f"{self.max_disparity:g}"
                )

    @property
    def size(self) -> tuple[int, int] | None:
        """(width, height) in pixels, if known."""
        if self.width is None or self.height is None:
            return None
        return (self.width, self.height)

    def with_image_size(self, width: int, height: int) -> StereoCalibration:
        return replace(self, width=int(width), height=int(height))

    def scaled(self, eta: float) -> StereoCalibration:
        """Calibration of the same rig after resampling both views by ``eta``.

        Pixel-centre convention: a pixel centre x maps to eta * (x + 0.5) - 0.5. The baseline
        is unchanged; focal lengths, doffs and disparities scale by eta.
        """
        if eta <= 0:
            raise HawkStereoError(f"scale factor eta must be positive, got {eta}")
        return self.resampled(eta, eta)

    def resampled(self, sx: float, sy: float) -> StereoCalibration:
        """The same rig after resampling both views by ``sx`` across and ``sy`` down (pixel centres as in
        `scaled`); disparities scale with ``sx``."""

        def times(value, s):
            return None if value is None else value * s

        return replace(
            self,
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=sx * (self.cx + 0.5) - 0.5,
            cy=sy * (self.cy + 0.5) - 0.5,
            doffs=self.doffs * sx,
            width=None if self.width is None else int(round(self.width * sx)),
            height=None if self.height is None else int(round(self.height * sy)),
            max_disparity=times(self.max_disparity, sx),
            min_disparity=times(self.min_disparity, sx),
        )

    @property
    def Q(self) -> np.ndarray:
        """OpenCV reprojection matrix for float disparities in pixels (not x16), metres out.

        ``cv2.reprojectImageTo3D(disp, Q)`` then gives Z = fx B / (d + doffs). It assumes
        fx == fy; `geometry.point_cloud` handles fx != fy exactly.
        """
        b = self.baseline_m
        return np.array(
            [
                [1.0, 0.0, 0.0, -self.cx],
                [0.0, 1.0, 0.0, -self.cy],
                [0.0, 0.0, 0.0, self.fx],
                [0.0, 0.0, 1.0 / b, self.doffs / b],
            ]
        )

    def depth_from_disparity(self, disparity: np.ndarray) -> np.ndarray:
        """Depth in metres; NaN where the disparity is NaN or gives no positive depth."""
        d = np.asarray(disparity, dtype=np.float64) + self.doffs
        with np.errstate(divide="ignore", invalid="ignore"):
            z = self.fx * self.baseline_m / d
        z[~(d > 0)] = np.nan
        return z.astype(np.float32)

    def disparity_from_depth(self, depth_m: np.ndarray) -> np.ndarray:
        z = np.asarray(depth_m, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            d = self.fx * self.baseline_m / z - self.doffs
        d[~(z > 0)] = np.nan
        return d.astype(np.float32)

    def project(self, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project Nx3 camera-frame points into (left, right) pixel coordinates, each Nx2."""
        p = np.asarray(points_m, dtype=np.float64)
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        u_left = self.fx * x / z + self.cx
        v = self.fy * y / z + self.cy
        # The right camera sits baseline_m to the right (+x) with principal point cx + doffs.
        u_right = self.fx * (x - self.baseline_m) / z + self.cx + self.doffs
        return np.stack([u_left, v], axis=1), np.stack([u_right, v], axis=1)

    def triangulate(self, left_px: np.ndarray, right_px: np.ndarray) -> np.ndarray:
        """Nx3 points in metres from matched (u, v) pixel coordinates in the two views."""
        left = np.asarray(left_px, dtype=np.float64)
        right = np.asarray(right_px, dtype=np.float64)
        disparity = left[:, 0] - right[:, 0]
        z = self.fx * self.baseline_m / (disparity + self.doffs)
        x = (left[:, 0] - self.cx) * z / self.fx
        y = (left[:, 1] - self.cy) * z / self.fy
        return np.stack([x, y, z], axis=1)

    def to_dict(self) -> dict:
        """The geometry (what a depth depends on), JSON-safe."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.compare}

    def provenance(self) -> dict:
        """{'file', 'format'}: where this calibration was read from (None for one built in code)."""
        return {"file": self.source_file, "format": self.source_format}

    def read_from(self, file, format: str) -> StereoCalibration:
        return replace(self, source_file=None if file is None else str(file), source_format=format)


# ---------------------------------------------------------------- loaders


def read_calibration_text(path: Path) -> str:
    from hawkstereo.fields import check_file_size

    check_file_size(path)  # before reading: a 1 GB "calibration" (issue 20)
    try:
        return Path(path).read_text()
    except FileNotFoundError:
        raise HawkStereoError(f"calibration file not found: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise HawkStereoError(f"cannot read calibration file {path}: {exc}") from None


def read_calibration_mapping(path, syntax: str, what: str) -> dict:
    """A calibration file holding one JSON or YAML (``syntax``) mapping, parsed; ``what`` names the format
    in the refusal when the file holds something else."""
    text = read_calibration_text(path)
    if syntax == "json":
        try:
            values = json.loads(text)
        except (ValueError, RecursionError) as exc:  # JSONDecodeError is a ValueError
            raise HawkStereoError(f"calibration {path} is not valid JSON ({exc}); fix the file") from None
    else:
        import yaml

        # EuRoC/Kalibr files start with OpenCV's '%YAML:1.0', which PyYAML rejects as a directive: drop it.
        text = "\n".join(line for line in text.splitlines() if not line.startswith("%YAML"))
        from hawkstereo.fields import load_yaml

        try:
            values = load_yaml(text, path)  # no aliases: an alias bomb is one line (issue 20)
        except (yaml.YAMLError, RecursionError) as exc:
            reason = str(exc).splitlines()[0]
            raise HawkStereoError(f"calibration {path} is not valid YAML ({reason}); fix the file") from None
    if not isinstance(values, dict):
        raise HawkStereoError(
            f"calibration {path} must hold {what} (key: value pairs); it holds a {type(values).__name__}"
        )
    return values


def _numbers(text: str, key: str, path: Path, count: int | None = None) -> list[float]:
    """The numbers of one field (separated by spaces, commas, semicolons, brackets); anything else is an error."""
    tokens = [t for t in re.split(r"[\s,;\[\]]+", text.strip()) if t]
    try:
        values = [float(t) for t in tokens]
    except ValueError:
        bad = next(t for t in tokens if not _is_float(t))
        raise HawkStereoError(
            f"calibration {path}: '{key}' holds '{bad}', which is not a number; fix the file"
        ) from None
    if count is not None and len(values) != count:
        raise HawkStereoError(
            f"calibration {path}: '{key}' must hold {count} number{'s' if count > 1 else ''}, found {len(values)} "
            f"('{text.strip()[:60]}'); fix the file"
        )
    return values


def _is_float(token: str) -> bool:
    try:
        float(token)
        return True
    except ValueError:
        return False


def _key_values(text: str, sep: str) -> dict[str, str]:
    values = {}
    for line in text.splitlines():
        if sep in line:
            key, _, value = line.partition(sep)
            values[key.strip()] = value.strip()
    return values


def _require(values: dict, key: str, path: Path, hint: str):
    if key not in values:
        raise HawkStereoError(f"calibration {path} lacks field '{key}' ({hint}); add it or pick the right loader")
    return values[key]


def build_calibration(path, **fields) -> StereoCalibration:
    """Every loader builds through here, so each format gets the same validation, naming the file."""
    from hawkstereo.calib_checks import built

    return built(StereoCalibration, path, fields)


def _whole(value: float, key: str, path: Path) -> int:
    if not (math.isfinite(value) and value == int(value) and value >= 1):
        raise HawkStereoError(
            f"calibration {path}: '{key}' must be a positive whole number, got {value:g}; fix the file"
        )
    return int(value)


def load_middlebury_calib(path: str | Path) -> StereoCalibration:
    """Middlebury 2014 / ETH3D ``calib.txt`` (cam0, cam1, doffs, baseline in mm, width, height...)."""
    path = Path(path)
    values = _key_values(read_calibration_text(path), "=")
    cam0 = _numbers(_require(values, "cam0", path, "left intrinsics [f 0 cx; 0 f cy; 0 0 1]"), "cam0", path, 9)
    baseline = _numbers(_require(values, "baseline", path, "baseline in mm"), "baseline", path, 1)
    if "doffs" in values:
        doffs = _numbers(values["doffs"], "doffs", path, 1)[0]
    elif "cam1" in values:
        doffs = _numbers(values["cam1"], "cam1", path, 9)[2] - cam0[2]
    else:
        doffs = 0.0

    def opt(key):
        return _numbers(values[key], key, path, 1)[0] if key in values else None

    width, height, ndisp = (None if opt(k) is None else _whole(opt(k), k, path) for k in ("width", "height", "ndisp"))
    vmax = opt("vmax")
    if ndisp is not None and width is not None and ndisp > width:
        raise HawkStereoError(f"calibration {path}: ndisp={ndisp} exceeds the image width {width}; fix the file")
    # ETH3D writes ndisp = image width, which is no useful range; Middlebury's vmax is tighter.
    max_disp = vmax if vmax is not None else (ndisp if ndisp and width and ndisp < width / 2 else None)
    return build_calibration(
        path,
        fx=cam0[0],
        fy=cam0[4],
        cx=cam0[2],
        cy=cam0[5],
        baseline_m=baseline[0] / 1000.0,
        doffs=doffs,
        width=width,
        height=height,
        max_disparity=max_disp,
        min_disparity=opt("vmin"),
    )


def _projection(values: dict, key: str, path: Path) -> np.ndarray:
    numbers_ = _numbers(_require(values, key, path, "3x4 projection matrix"), key, path, 12)
    p = np.array(numbers_).reshape(3, 4)
    if not (np.isfinite(p).all() and p[0, 0] > 0):
        raise HawkStereoError(
            f"calibration {path}: '{key}' must be a finite 3x4 rectified projection matrix with fx > 0 at [0,0], "
            f"got fx = {p[0, 0]:g}; fix the file"
        )
    return p


def calibration_from_projections(
    p_left: np.ndarray, p_right: np.ndarray, size=None, source: str = "projection matrices"
) -> StereoCalibration:
    p_left, p_right = np.asarray(p_left, dtype=np.float64), np.asarray(p_right, dtype=np.float64)
    for name, p in (("left", p_left), ("right", p_right)):
        if p.shape != (3, 4) or not np.isfinite(p).all() or not p[0, 0] > 0:
            raise HawkStereoError(f"calibration {source}: the {name} projection matrix must be finite 3x4 with fx > 0")
    fx = float(p_left[0, 0])
    baseline = -float(p_right[0, 3]) / float(p_right[0, 0]) + float(p_left[0, 3]) / fx
    if not baseline > 0:
        raise HawkStereoError(
            f"calibration {source}: the baseline from the projection matrices is {baseline:g} m, not positive; "
            "are the left and right matrices swapped?"
        )
    width, height = size if size else (None, None)
    return build_calibration(
        source,
        fx=fx,
        fy=float(p_left[1, 1]),
        cx=float(p_left[0, 2]),
        cy=float(p_left[1, 2]),
        baseline_m=baseline,
        doffs=float(p_right[0, 2] - p_left[0, 2]),
        width=width,
        height=height,
    )


def load_kitti_calib(path: str | Path, left: str = "P0", right: str = "P1") -> StereoCalibration:
    """KITTI ``calib.txt`` / ``calib_cam_to_cam`` style: rows ``P0: 12 numbers``."""
    path = Path(path)
    values = _key_values(read_calibration_text(path), ":")
    return calibration_from_projections(
        _projection(values, left, path), _projection(values, right, path), source=f"{path} ({left}/{right})"
    )


def load_karlsruhe_calib(path: str | Path) -> StereoCalibration:
    """Karlsruhe sequences: the rectified (cropped) images use ``P1_roi`` / ``P2_roi``."""
    return load_kitti_calib(path, "P1_roi", "P2_roi")


def _json_number(values: dict, key: str, path: Path, default=None):
    value = values.get(key, default)
    if isinstance(value, str):  # "451.0" in a hand-edited file is still meant as a number
        try:
            value = float(value)
        except ValueError:
            pass
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise HawkStereoError(
            f"calibration {path}: field '{key}' must be a number, got {json.dumps(value)}; fix the file"
        )
    return value


def load_depthai_json(path: str | Path) -> StereoCalibration:
    """DepthAI / stereodemo JSON: fx, fy, cx0, cx1, cy, baseline_meters, width, height."""
    path = Path(path)
    values = read_calibration_mapping(path, "json", "a JSON object with fx, cx0, cy, baseline_meters")
    for key in ("fx", "cx0", "cy", "baseline_meters"):
        _require(values, key, path, "DepthAI stereo calibration")
    fx, cx0 = _json_number(values, "fx", path), _json_number(values, "cx0", path)
    size = {k: None if values.get(k) is None else _json_number(values, k, path) for k in ("width", "height")}
    return build_calibration(
        path,
        fx=fx,
        fy=_json_number(values, "fy", path, fx),
        cx=cx0,
        cy=_json_number(values, "cy", path),
        baseline_m=_json_number(values, "baseline_meters", path),
        doffs=_json_number(values, "cx1", path, cx0) - cx0,
        **size,
    )


def write_middlebury_calib(calib: StereoCalibration, path: str | Path) -> None:
    """Write ``calib.txt`` in the Middlebury 2014 layout (baseline in mm)."""
    cx1 = calib.cx + calib.doffs
    lines = [
        f"cam0=[{calib.fx:.6f} 0 {calib.cx:.6f}; 0 {calib.fy:.6f} {calib.cy:.6f}; 0 0 1]",
        f"cam1=[{calib.fx:.6f} 0 {cx1:.6f}; 0 {calib.fy:.6f} {calib.cy:.6f}; 0 0 1]",
        f"doffs={calib.doffs:.6f}",
        f"baseline={calib.baseline_m * 1000.0:.6f}",
    ]
    if calib.size:
        lines += [f"width={calib.width}", f"height={calib.height}"]
    if calib.max_disparity is not None:
        lines += [f"ndisp={int(math.ceil(calib.max_disparity))}", f"vmax={calib.max_disparity:.3f}"]
    if calib.min_disparity is not None:
        lines.append(f"vmin={calib.min_disparity:.3f}")
    from hawkstereo.imageio import atomic_write_text

    atomic_write_text(Path(path), "\n".join(lines) + "\n")
