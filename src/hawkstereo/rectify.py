"""Rectification of unrectified, distorted stereo (EuRoC MAV, users' own rigs), all by OpenCV.

``RawStereoCalibration`` holds the rig as calibrated (OpenCV ``stereoCalibrate`` convention,
x_right = R x_left + T, metres); the loaders read EuRoC/Kalibr ``sensor.yaml`` pairs and OpenCV
FileStorage files. ``make_rectifier`` runs ``cv2.stereoRectify`` once and keeps the remap tables
and the rectified pair's ``StereoCalibration``; ``rectify_pair`` remaps each frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from hawkstereo.calib import StereoCalibration, calibration_from_projections, read_calibration_mapping
from hawkstereo.errors import HawkStereoError
from hawkstereo.fields import numbers_array

# Lengths cv2 accepts for a distortion vector (k1 k2 p1 p2 [k3 [k4 k5 k6 [s1..s4 [tx ty]]]]).
_DIST_SIZES = (4, 5, 8, 12, 14)


def _finite_array(value, shape: tuple, where: str) -> np.ndarray:
    return numbers_array(value, where, shape, any_layout=True)


def _rotation(value, where: str) -> np.ndarray:
    r = _finite_array(value, (3, 3), where)
    # A non-rotation here would silently skew the rectified geometry, so refuse it.
    if np.abs(r @ r.T - np.eye(3)).max() > 1e-3 or np.linalg.det(r) < 0:
        raise HawkStereoError(f"{where} is not a rotation matrix (R R^T != I or det < 0); fix the calibration file")
    return r


@dataclass(frozen=True, eq=False)  # eq=False: element-wise array comparison has no single truth value
class RawStereoCalibration:
    """An unrectified, distorted stereo rig. Arrays are normalised to float64 on construction."""

    K_left: np.ndarray  # 3x3
    dist_left: np.ndarray  # OpenCV distortion vector (radtan: k1 k2 p1 p2 [k3])
    K_right: np.ndarray
    dist_right: np.ndarray
    R: np.ndarray  # 3x3, right-from-left rotation: x_right = R x_left + T
    T: np.ndarray  # (3,), metres
    size: tuple[int, int]  # (width, height)
    T_body_left: np.ndarray | None = None  # 4x4 body-from-left-camera (Kalibr/EuRoC T_BS), if known

    def __post_init__(self):
        def put(name, value):
            object.__setattr__(self, name, value)

        for side in ("left", "right"):
            k = _finite_array(getattr(self, f"K_{side}"), (3, 3), f"field 'K_{side}'")
            if not (k[0, 0] > 0 and k[1, 1] > 0):
                raise HawkStereoError(f"field 'K_{side}' needs positive focal lengths, got fx={k[0, 0]}, fy={k[1, 1]}")
            if not np.allclose(k[2], [0, 0, 1]):
                raise HawkStereoError(f"field 'K_{side}' last row must be [0 0 1], got {k[2].tolist()}")
            put(f"K_{side}", k)
            d = np.asarray(getattr(self, f"dist_{side}"), dtype=np.float64).ravel()
            if d.size not in _DIST_SIZES:
                raise HawkStereoError(f"field 'dist_{side}' must hold 4, 5, 8, 12 or 14 coefficients, got {d.size}")
            put(f"dist_{side}", _finite_array(d, d.shape, f"field 'dist_{side}'"))
        put("R", _rotation(self.R, "field 'R'"))
        t = _finite_array(self.T, (3,), "field 'T'")
        if np.linalg.norm(t) < 1e-9:
            raise HawkStereoError("field 'T' is zero: the two cameras need a non-zero baseline")
        put("T", t)
        try:
            size = tuple(int(v) for v in self.size)
        except (TypeError, ValueError):
            raise HawkStereoError(f"field 'size' must be (width, height), got {self.size!r}") from None
        if len(size) != 2 or min(size) <= 0:
            raise HawkStereoError(f"field 'size' must be two positive integers (width, height), got {self.size!r}")
        put("size", size)
        if self.T_body_left is not None:
            tb = _finite_array(self.T_body_left, (4, 4), "field 'T_body_left'")
            _rotation(tb[:3, :3], "field 'T_body_left' (rotation block)")
            if not np.allclose(tb[3], [0, 0, 0, 1]):
                raise HawkStereoError(f"field 'T_body_left' last row must be [0 0 0 1], got {tb[3].tolist()}")
            put("T_body_left", tb)


def build_raw_calibration(source, **fields) -> RawStereoCalibration:
    """RawStereoCalibration whose validation messages name the file they came from."""
    from hawkstereo.calib_checks import built

    return built(RawStereoCalibration, source, fields)


# ---------------------------------------------------------------- Kalibr / EuRoC sensor.yaml


def _read_kalibr(path: Path) -> dict:
    return read_calibration_mapping(path, "yaml", "a Kalibr sensor.yaml")


def _field(values: dict, key: str, path: Path, hint: str):
    if key not in values:
        raise HawkStereoError(f"calibration {path} lacks field '{key}' ({hint}); add it or pass another calibration")
    return values[key]


def _kalibr_camera(path: Path):
    """(K, dist, (width, height), T_BS) of one Kalibr/EuRoC camera file."""
    values = _read_kalibr(path)
    model = values.get("camera_model", "pinhole")
    distortion = _field(values, "distortion_model", path, "radial-tangential")
    if model != "pinhole" or distortion not in ("radial-tangential", "radtan"):
        raise HawkStereoError(
            f"calibration {path}: camera_model '{model}' with distortion_model '{distortion}' is not supported; "
            "only pinhole radial-tangential (radtan) is: recalibrate with that model"
        )
    fu, fv, cu, cv = _finite_array(
        _field(values, "intrinsics", path, "[fu, fv, cu, cv]"), (4,), f"{path} field 'intrinsics'"
    )
    coeffs = _field(values, "distortion_coefficients", path, "[k1, k2, p1, p2]")
    dist = _finite_array(
        coeffs, (len(coeffs),) if isinstance(coeffs, list) else (4,), f"{path} field 'distortion_coefficients'"
    )
    resolution = _finite_array(
        _field(values, "resolution", path, "[width, height]"), (2,), f"{path} field 'resolution'"
    )
    t_bs = _field(values, "T_BS", path, "4x4 body-from-sensor, rows/cols/data")
    data = t_bs.get("data") if isinstance(t_bs, dict) else t_bs  # also a plain nested list
    t_bs = _finite_array(data, (4, 4), f"{path} field 'T_BS'")
    _rotation(t_bs[:3, :3], f"{path} field 'T_BS' (rotation block)")
    k = np.array([[fu, 0, cu], [0, fv, cv], [0, 0, 1]])
    return k, dist, (int(resolution[0]), int(resolution[1])), t_bs


def load_kalibr_pair(left_yaml: str | Path, right_yaml: str | Path) -> RawStereoCalibration:
    """Two EuRoC/Kalibr ``sensor.yaml`` files (pinhole, radial-tangential); metres.

    The extrinsics come from the body-from-sensor poses of both: T_right_left =
    inv(T_BS_right) @ T_BS_left, so x_right = R x_left + T.
    """
    left_yaml, right_yaml = Path(left_yaml), Path(right_yaml)
    k1, d1, size1, tb1 = _kalibr_camera(left_yaml)
    k2, d2, size2, tb2 = _kalibr_camera(right_yaml)
    if size1 != size2:
        raise HawkStereoError(
            f"calibrations {left_yaml} ({size1[0]}x{size1[1]}) and {right_yaml} ({size2[0]}x{size2[1]}) "
            "differ in resolution; both views must share one image size"
        )
    t_rl = np.linalg.inv(tb2) @ tb1
    return build_raw_calibration(
        f"{left_yaml},{right_yaml}",
        K_left=k1,
        dist_left=d1,
        K_right=k2,
        dist_right=d2,
        R=t_rl[:3, :3],
        T=t_rl[:3, 3],
        size=size1,
        T_body_left=tb1,
    )


# ---------------------------------------------------------------- OpenCV FileStorage

# The spellings stereoCalibrate samples and common tools write.
_CV_KEYS = {
    "K1": ("K1", "M1", "cameraMatrix1", "camera_matrix_1", "left_camera_matrix"),
    "D1": ("D1", "distCoeffs1", "dist_coeffs_1", "left_distortion_coefficients"),
    "K2": ("K2", "M2", "cameraMatrix2", "camera_matrix_2", "right_camera_matrix"),
    "D2": ("D2", "distCoeffs2", "dist_coeffs_2", "right_distortion_coefficients"),
    "R": ("R", "rotation"),
    "T": ("T", "translation"),
}
# stereoCalibrate's names -> RawStereoCalibration's
_CV_FIELDS = {"K1": "K_left", "D1": "dist_left", "K2": "K_right", "D2": "dist_right", "T": "T"}


def opencv_node_values(node, where: str = "a field") -> np.ndarray | None:
    """Numbers of a FileStorage node: an opencv-matrix, a sequence or a scalar."""
    if node.empty() or node.isNone():
        return None
    if node.isString() or (node.isMap() and node.getNode("data").empty()):  # node.mat() asserts on these
        raise HawkStereoError(f"{where} must be numbers (an opencv-matrix, a list or a number), not text or a map")
    if node.isSeq():
        return np.array([node.at(i).real() for i in range(node.size())], dtype=np.float64)
    if node.isInt() or node.isReal():
        return np.array([node.real()], dtype=np.float64)
    mat = node.mat()
    return None if mat is None else np.asarray(mat, dtype=np.float64)


def _cv_get(fs, name: str, path: Path) -> np.ndarray:
    for key in _CV_KEYS[name]:
        values = opencv_node_values(fs.getNode(key), f"calibration {path} '{key}'")
        if values is not None:
            return values
    raise HawkStereoError(
        f"calibration {path} lacks '{name}' (also tried {', '.join(_CV_KEYS[name][1:])}); write it from stereoCalibrate"
    )


def _cv_size(fs, path: Path) -> tuple[int, int]:
    from hawkstereo.fields import whole_number

    width, height = (
        opencv_node_values(fs.getNode(k), f"calibration {path} '{k}'") for k in ("image_width", "image_height")
    )
    if width is not None and height is not None:
        return whole_number(float(width.ravel()[0]), f"{path} 'image_width'"), whole_number(
            float(height.ravel()[0]), f"{path} 'image_height'"
        )
    for key in ("size", "image_size", "imageSize"):
        values = opencv_node_values(fs.getNode(key), f"calibration {path} '{key}'")
        if values is not None and values.size == 2:
            return tuple(whole_number(float(v), f"{path} '{key}'") for v in values.ravel())
    raise HawkStereoError(
        f"calibration {path} lacks the image size; add image_width and image_height (or size: [width, height])"
    )


def load_opencv_stereo_yaml(path: str | Path) -> RawStereoCalibration:
    """OpenCV FileStorage YAML/XML as written after ``cv2.stereoCalibrate``.

    Keys K1/M1, D1, K2/M2, D2, R (3x3, or a 3-vector Rodrigues rotation), T, and the image size
    (image_width + image_height, or size/image_size [width, height]). T is taken as METRES: a
    file calibrated with the board square in millimetres must be converted (divide T by 1000),
    or every depth comes out 1000x too large.
    """
    path = Path(path)
    if not path.is_file():
        raise HawkStereoError(f"calibration file not found: {path}")
    from hawkstereo.fields import check_file_size

    check_file_size(path)  # OpenCV parses all of it into memory
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # the Python binding wraps a parse error in SystemError
        cause = exc if isinstance(exc, cv2.error) else exc.__cause__
        reason = getattr(cause, "err", None) or "cannot parse it"
        raise HawkStereoError(
            f"calibration {path} is not an OpenCV YAML/XML file ({reason}); "
            "pass a stereoCalibrate YAML/XML, a EuRoC mav0 folder or LEFT.yaml,RIGHT.yaml"
        ) from None
    if not fs.isOpened():
        raise HawkStereoError(f"calibration {path} cannot be opened as OpenCV YAML/XML")
    try:
        values = {name: _cv_get(fs, name, path) for name in _CV_KEYS}
        size = _cv_size(fs, path)
    finally:
        fs.release()
    rotation = values["R"]
    if rotation.size == 3:  # a Rodrigues vector, as solvePnP-style tools write
        rotation = cv2.Rodrigues(_finite_array(rotation, (3,), f"{path} field 'R'"))[0]
    fields = {field: values[name] for name, field in _CV_FIELDS.items()}
    return build_raw_calibration(path, **fields, R=rotation, size=size)


# ---------------------------------------------------------------- rectification


@dataclass(frozen=True, eq=False)
class Rectifier:
    raw: RawStereoCalibration
    calib: StereoCalibration  # of the rectified pair (size, doffs = cx_right - cx_left, baseline from P2)
    R_left: np.ndarray  # R1 of cv2.stereoRectify: rectified-left-from-original-left
    maps: tuple  # (map1x, map1y, map2x, map2y) for cv2.remap
    # The rest of cv2.stereoRectify's output, for mapping points (feature tracks) as the images are.
    R_right: np.ndarray | None = None
    P_left: np.ndarray | None = None
    P_right: np.ndarray | None = None

    @property
    def T_body_rect_left(self) -> np.ndarray | None:
        """4x4 body-from-rectified-left-camera, when the raw calibration knows T_body_left."""
        if self.raw.T_body_left is None:
            return None
        orig_from_rect = np.eye(4)
        orig_from_rect[:3, :3] = self.R_left.T
        return self.raw.T_body_left @ orig_from_rect

    def rectify_points(self, points_px: np.ndarray, right: bool = False) -> np.ndarray:
        """Nx2 distorted pixel coordinates of one original view -> Nx2 on the rectified grid."""
        k, d = (self.raw.K_right, self.raw.dist_right) if right else (self.raw.K_left, self.raw.dist_left)
        r, p = (self.R_right, self.P_right) if right else (self.R_left, self.P_left)
        pts = np.asarray(points_px, dtype=np.float64).reshape(-1, 1, 2)
        # The plain cv2.undistortPoints stops after 5 iterations, too few for EuRoC's strong k1.
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
        return cv2.undistortPointsIter(pts, k, d, r, p, criteria).reshape(-1, 2)


def make_rectifier(raw: RawStereoCalibration, alpha: float = 0.0) -> Rectifier:
    """Run cv2.stereoRectify once (CALIB_ZERO_DISPARITY, so doffs = 0) and build the remap tables.

    alpha = 0 keeps only valid pixels (no black borders); 1 keeps every source pixel.
    """
    if not (isinstance(alpha, (int, float)) and 0.0 <= alpha <= 1.0):
        raise HawkStereoError(f"rectification alpha must be in [0, 1], got {alpha!r}")
    r1, r2, p1, p2, _q, _roi1, _roi2 = cv2.stereoRectify(
        raw.K_left,
        raw.dist_left,
        raw.K_right,
        raw.dist_right,
        raw.size,
        raw.R,
        raw.T,
        flags=cv2.CALIB_ZERO_DISPARITY,
        alpha=float(alpha),
    )
    # stereoRectify puts the baseline on y when the rig is mostly vertical; the matchers are horizontal.
    if abs(p2[1, 3]) > abs(p2[0, 3]):
        raise HawkStereoError(
            f"the rig is vertical (T = {raw.T.round(4).tolist()} m); only side-by-side "
            "stereo is supported: rotate the images by 90 degrees and recalibrate"
        )
    if p2[0, 3] >= 0:  # x of the right camera in the rectified frame must be positive
        raise HawkStereoError(
            f"the right camera is left of the left one (T = {raw.T.round(4).tolist()} m); "
            "swap the left and right images and calibrations"
        )
    calib = calibration_from_projections(p1, p2, raw.size)
    maps = (
        *cv2.initUndistortRectifyMap(raw.K_left, raw.dist_left, r1, p1, raw.size, cv2.CV_32FC1),
        *cv2.initUndistortRectifyMap(raw.K_right, raw.dist_right, r2, p2, raw.size, cv2.CV_32FC1),
    )
    return Rectifier(raw, calib, r1, maps, r2, p1, p2)


def rectify_pair(rectifier: Rectifier, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Remap one raw pair onto the rectified grid; uint8 grey in (colour/16-bit are converted), uint8 out."""
    from hawkstereo.imageio import to_grey, to_uint8

    width, height = rectifier.raw.size
    out = []
    for name, image, (map_x, map_y) in (("left", left, rectifier.maps[:2]), ("right", right, rectifier.maps[2:])):
        image = to_uint8(to_grey(np.asarray(image)))
        if (image.shape[1], image.shape[0]) != (width, height):
            raise HawkStereoError(
                f"{name} image is {image.shape[1]}x{image.shape[0]} but the rectification "
                f"calibration is for {width}x{height}; use the images that calibration belongs to"
            )
        out.append(cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0))
    return out[0], out[1]
