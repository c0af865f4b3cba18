"""Every calibration format, and the two loaders that pick one: the top of the calibration room.

`load_calibration` (rectified frames -> `StereoCalibration`) and `load_raw_calibration` (an unrectified rig ->
`RawStereoCalibration` for the rectify stage) choose the reader from the file's content. The plain-text
formats (Middlebury/ETH3D, KITTI, Karlsruhe, DepthAI JSON) live with `StereoCalibration` in `calib.py`,
the raw rig and its Kalibr/OpenCV readers in `rectify.py`; both sit below this module, which adds the
robot ecosystem's files: the OAK-D device dump and ROS ``CameraInfo`` YAML.

The ecosystem's files describe *unrectified* cameras, so the loaders return a `RawStereoCalibration` for the
rectify stage; ``*_rectified`` variants give the `StereoCalibration` of frames that were already
rectified the way that ecosystem does it (OAK-D's rectified streams, ROS ``image_rect`` topics).

``calibration_spec`` splits the options a spec string may carry: ``dump.json@400P`` picks the
resolution, ``dump.json@400P@CAM_B,CAM_C`` also the sockets; ``left.yaml,right.yaml`` is a pair.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from hawkstereo.calib import (
    StereoCalibration,
    build_calibration,
    calibration_from_projections,
    load_depthai_json,
    load_karlsruhe_calib,
    load_kitti_calib,
    load_middlebury_calib,
    read_calibration_mapping,
    read_calibration_text,
)
from hawkstereo.errors import HawkStereoError
from hawkstereo.fields import numbers_array
from hawkstereo.rectify import (
    RawStereoCalibration,
    build_raw_calibration,
    load_kalibr_pair,
    load_opencv_stereo_yaml,
    opencv_node_values,
)

# OAK-D camera sockets: CAM_A = the colour camera, CAM_B / CAM_C = the left / right mono pair.
SOCKETS = {"cam_a": 0, "rgb": 0, "cam_b": 1, "left": 1, "cam_c": 2, "right": 2, "cam_d": 3}
# Named sensor modes of the OAK-D mono (OV9282) and colour cameras: (width, height).
RESOLUTIONS = {
    "400p": (640, 400),
    "480p": (640, 480),
    "720p": (1280, 720),
    "800p": (1280, 800),
    "1080p": (1920, 1080),
    "4k": (3840, 2160),
}


def _matrix(value, shape, where: str) -> np.ndarray:
    return numbers_array(_yaml_numbers(value), where, shape, any_layout=True)


def _yaml_numbers(value):
    """PyYAML (YAML 1.1) reads ``2e-05`` in a list as the string '2e-05'; calibration tools write such numbers."""
    if isinstance(value, (list, tuple)):
        return [_yaml_numbers(v) if isinstance(v, (list, tuple)) else _number_or_text(v) for v in value]
    return value


def _number_or_text(item):
    try:
        return float(item) if isinstance(item, str) else item
    except ValueError:
        return item


def parse_resolution(value) -> tuple[int, int] | None:
    """'400P', '640x400' or (640, 400) -> (width, height); None stays None."""
    if value is None or isinstance(value, tuple):
        return value
    text = str(value).strip().lower()
    if text in RESOLUTIONS:
        return RESOLUTIONS[text]
    width, sep, height = text.partition("x")
    if sep and width.isdigit() and height.isdigit() and int(width) > 0 and int(height) > 0:
        return int(width), int(height)
    raise HawkStereoError(
        f"resolution {str(value)[:30]!r}: expected one of {', '.join(k.upper() for k in RESOLUTIONS)} or WIDTHxHEIGHT"
    )


def parse_socket(value) -> int:
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text.isdigit():
        return int(text)
    if text not in SOCKETS:
        raise HawkStereoError(
            f"camera socket {str(value)[:30]!r}: expected CAM_A/CAM_B/CAM_C (rgb/left/right) or a number"
        )
    return SOCKETS[text]


def scale_intrinsics(K: np.ndarray, size: tuple[int, int], target: tuple[int, int] | None) -> np.ndarray:
    """K of a sensor mode: scaled to the target width, then centre-cropped to the target height
    (720P of the 1280x800 mono sensor is a crop, 400P a binning), as depthai's getCameraIntrinsics."""
    if target is None or tuple(target) == tuple(size):
        return K.copy()
    (w, h), (tw, th) = size, target
    scale = max(tw / w, th / h)  # scale until both sides cover the target, crop the excess
    K = K.copy()
    K[:2] *= scale
    K[0, 2] -= (w * scale - tw) / 2
    K[1, 2] -= (h * scale - th) / 2
    return K


# ---------------------------------------------------------------- OAK-D device calibration (EEPROM JSON)


def is_oakd_dump(text: str) -> bool:
    return '"cameraData"' in text


def _oakd_json(path: Path) -> dict:
    values = read_calibration_mapping(path, "json", "an OAK-D device calibration")
    if not isinstance(values.get("cameraData"), list):
        raise HawkStereoError(f"calibration {path} is no OAK-D device calibration (no 'cameraData' list)")
    return values


def _oakd_cameras(values: dict, path: Path) -> dict[int, dict]:
    cameras = {}
    for entry in values["cameraData"]:
        if not (isinstance(entry, list) and len(entry) == 2 and isinstance(entry[1], dict)):
            raise HawkStereoError(f"calibration {path}: each 'cameraData' entry must be [socket, {{...}}]")
        try:
            cameras[parse_socket(entry[0])] = entry[1]
        except HawkStereoError as exc:
            raise HawkStereoError(f"calibration {path}: {exc}") from None
    return cameras


def _oakd_to_root(cameras: dict, socket: int, path: Path) -> tuple[np.ndarray, int]:
    """4x4 root-from-camera along the 'toCameraSocket' chain (left -> right -> rgb -> -1)."""
    T, seen = np.eye(4), {socket}
    while True:
        ext = cameras[socket].get("extrinsics") or {}
        if not isinstance(ext, dict):
            raise HawkStereoError(f"calibration {path}: camera {socket} 'extrinsics' must be an object")
        to = ext.get("toCameraSocket", -1)
        if to in (-1, None):
            return T, socket
        where = f"calibration {path}: camera {socket} extrinsics"
        R = _matrix(ext.get("rotationMatrix"), (3, 3), f"{where} 'rotationMatrix'")
        t = ext.get("translation") or {}
        if not isinstance(t, dict):
            raise HawkStereoError(f"{where} 'translation' must be {{x, y, z}} in cm")
        t = _matrix([t.get(k) for k in "xyz"], (3,), f"{where} 'translation'") / 100.0  # cm -> m
        step = np.eye(4)
        step[:3, :3], step[:3, 3] = R, t  # x_to = R x_from + t
        try:
            to = parse_socket(to)
        except HawkStereoError as exc:
            raise HawkStereoError(f"{where}: {exc}") from None
        if to not in cameras or to in seen:
            raise HawkStereoError(f"{where} point to socket {to}, which is {'a loop' if to in seen else 'absent'}")
        T, socket = step @ T, to
        seen.add(to)


def _oakd_camera(cameras: dict, socket: int, path: Path, resolution):
    if socket not in cameras:
        raise HawkStereoError(f"calibration {path} has no camera on socket {socket} (has {sorted(cameras)})")
    cam, where = cameras[socket], f"calibration {path}: camera {socket}"
    if cam.get("cameraType", 0) not in (0, None):
        raise HawkStereoError(
            f"{where} is a fisheye (cameraType {str(cam['cameraType'])[:20]!r}); only perspective is supported"
        )
    K = _matrix(cam.get("intrinsicMatrix"), (3, 3), f"{where} 'intrinsicMatrix'")
    coeffs = cam.get("distortionCoeff") or []
    if not isinstance(coeffs, list):
        raise HawkStereoError(f"{where} 'distortionCoeff' must be a list of numbers")
    dist = camera_distortion("", coeffs, f"{where} 'distortionCoeff'")
    try:
        size = (int(cam["width"]), int(cam["height"]))
    except (KeyError, TypeError, ValueError, OverflowError):
        raise HawkStereoError(f"{where} lacks a whole 'width' and 'height' (the calibrated image size)") from None
    if min(size) <= 0:
        raise HawkStereoError(f"{where} has image size {size}; width and height must be positive")
    target = parse_resolution(resolution) or size
    return scale_intrinsics(K, size, target), dist, target


def load_oakd_calibration(path: str | Path, left="CAM_B", right="CAM_C", resolution=None):
    """The raw rig of an OAK-D EEPROM dump (what depthai's ``CalibrationHandler`` writes), with the
    intrinsics for ``resolution`` ('400P', '800P', 'WxH'; default: the calibrated size)."""
    path = Path(path)
    values = _oakd_json(path)
    cameras = _oakd_cameras(values, path)
    ls, rs = parse_socket(left), parse_socket(right)
    K1, d1, size = _oakd_camera(cameras, ls, path, resolution)
    K2, d2, size2 = _oakd_camera(cameras, rs, path, size)
    (T_root_l, root_l), (T_root_r, root_r) = _oakd_to_root(cameras, ls, path), _oakd_to_root(cameras, rs, path)
    if root_l != root_r:
        raise HawkStereoError(f"calibration {path}: sockets {ls} and {rs} are not linked by extrinsics")
    T_rl = np.linalg.inv(T_root_r) @ T_root_l  # right-from-left: x_right = R x_left + T
    return build_raw_calibration(
        path, K_left=K1, dist_left=d1, K_right=K2, dist_right=d2, R=T_rl[:3, :3], T=T_rl[:3, 3], size=size
    )


def load_oakd_rectified(path: str | Path, left="CAM_B", right="CAM_C", resolution=None):
    """The calibration of the device's *rectified* streams: depthai remaps both views with the stored
    rectification rotations onto the right camera's intrinsics, so fx/cx/cy are the right camera's,
    the baseline the extrinsics' length and doffs 0."""
    raw = load_oakd_calibration(path, left, right, resolution)
    K = raw.K_right
    return build_calibration(
        Path(path),
        fx=K[0, 0],
        fy=K[1, 1],
        cx=K[0, 2],
        cy=K[1, 2],
        baseline_m=float(np.linalg.norm(raw.T)),
        doffs=0.0,
        width=raw.size[0],
        height=raw.size[1],
    )


# ---------------------------------------------------------------- ROS CameraInfo (camera_calibration YAML, messages)


def is_ros_camera_yaml(text: str) -> bool:
    return "camera_matrix" in text and "projection_matrix" in text


def _yaml_matrix(values: dict, key: str, shape, path: Path) -> np.ndarray:
    node = values.get(key)
    if node is None:
        raise HawkStereoError(f"calibration {path} lacks '{key}' (ROS CameraInfo YAML)")
    data = node.get("data") if isinstance(node, dict) else node
    return _matrix(data, shape, f"calibration {path} '{key}'")


def camera_distortion(model, coeffs, where: str) -> np.ndarray:
    """OpenCV's distortion vector of a CameraInfo's model; fisheye models are refused, not misread."""
    if model not in ("plumb_bob", "rational_polynomial", "radtan", "", None):
        raise HawkStereoError(
            f"{where}: distortion model {str(model)[:30]!r} is not supported (plumb_bob or "
            "rational_polynomial only); recalibrate with a pinhole model"
        )
    d = _matrix(list(coeffs), (len(coeffs),), f"{where} distortion coefficients") if len(coeffs) else np.zeros(5)
    if d.size not in (4, 5, 8, 12, 14):
        raise HawkStereoError(f"{where}: {d.size} distortion coefficients; expected 5 (plumb_bob) or 8")
    return d


def load_ros_camera_yaml(path: str | Path) -> dict:
    """One camera of camera_calibration's YAML: {'size', 'K', 'D', 'R', 'P'} (float64 arrays)."""
    path = Path(path)
    values = read_calibration_mapping(path, "yaml", "a ROS CameraInfo YAML")
    try:
        size = (int(values["image_width"]), int(values["image_height"]))
    except (KeyError, TypeError, ValueError, OverflowError):
        raise HawkStereoError(f"calibration {path} lacks whole 'image_width' and 'image_height'") from None
    model = values.get("distortion_model", "plumb_bob")
    dist = values.get("distortion_coefficients") or {"data": []}
    dist = dist.get("data") if isinstance(dist, dict) else dist
    if not isinstance(dist, list):
        raise HawkStereoError(f"calibration {path} 'distortion_coefficients' must be a list of numbers")
    return {
        "size": size,
        "K": _yaml_matrix(values, "camera_matrix", (3, 3), path),
        "D": camera_distortion(model, dist, f"calibration {path}"),
        "R": _yaml_matrix(values, "rectification_matrix", (3, 3), path)
        if "rectification_matrix" in values
        else np.eye(3),
        "P": _yaml_matrix(values, "projection_matrix", (3, 4), path),
    }


def raw_from_camera_infos(left: dict, right: dict, source: str):
    """RawStereoCalibration from two CameraInfos (K, D, R, P): ROS's stereo convention puts both
    rectified cameras on one plane, x_rect_right = x_rect_left + [P_r[0,3] / P_r[0,0], 0, 0], and
    x_rect = R x_raw, so x_right = R_r^T (R_l x_left + t)."""
    if left["size"] != right["size"]:
        raise HawkStereoError(f"calibration {source}: left {left['size']} and right {right['size']} differ in size")
    R_l, R_r, P_r = left["R"], right["R"], right["P"]
    if not P_r[0, 0] > 0:
        raise HawkStereoError(f"calibration {source}: the right projection matrix needs fx > 0 at [0,0]")
    if not left["P"][0, 0] > 0:
        raise HawkStereoError(f"calibration {source}: the left projection matrix needs fx > 0 at [0,0]")
    t = np.array([P_r[0, 3] / P_r[0, 0] - left["P"][0, 3] / left["P"][0, 0], 0.0, 0.0])
    return build_raw_calibration(
        source,
        K_left=left["K"],
        dist_left=left["D"],
        K_right=right["K"],
        dist_right=right["D"],
        R=R_r.T @ R_l,
        T=R_r.T @ t,
        size=left["size"],
    )


def rectified_from_camera_infos(left: dict, right: dict, source: str):
    return calibration_from_projections(left["P"], right["P"], left["size"], source=source)


def looks_rectified(info: dict) -> bool:
    """A CameraInfo of images that are already rectified: no distortion and no rectifying rotation."""
    return bool(np.allclose(info["D"], 0) and np.allclose(info["R"], np.eye(3)))


# ---------------------------------------------------------------- spec strings and dispatch


def calibration_spec(spec) -> tuple[str, dict]:
    """'dump.json@400P@CAM_B,CAM_C' -> ('dump.json', {'resolution': '400P', 'left': 'CAM_B', 'right': 'CAM_C'})."""
    text = str(spec)
    if Path(text).exists() or "@" not in text:
        return text, {}
    path, *options = text.split("@")
    found = {}
    for option in options:
        if "," in option:
            found["left"], _, found["right"] = option.partition(",")
        else:
            found["resolution"] = option
    return path, found


def load_raw_spec(spec) -> object | None:
    """A RawStereoCalibration for the formats of this module, or None when the spec is none of them."""
    path, options = calibration_spec(spec)
    pair = _ros_pair(path)
    if pair:
        return raw_from_camera_infos(*(load_ros_camera_yaml(p) for p in pair), source=path)
    if "," not in path and Path(path).is_file() and Path(path).suffix.lower() == ".json":
        if is_oakd_dump(read_calibration_text(Path(path))):
            return load_oakd_calibration(path, **options)
    return None


def _ros_pair(text: str) -> list[str] | None:
    """'left.yaml,right.yaml' naming two ROS camera_calibration files, as a list; else None."""
    if "," not in text or Path(text).exists():
        return None
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 2 or not all(Path(p).is_file() for p in parts):
        return None
    return parts if is_ros_camera_yaml(read_calibration_text(parts[0])) else None


def is_opencv_stereo(text: str) -> bool:
    """An OpenCV FileStorage of stereoCalibrate (K1/M1 ...), not a Kalibr sensor.yaml (also '%YAML:1.0')."""
    storage = text.lstrip().startswith("%YAML") or "<opencv_storage>" in text  # KITTI-style text has K1: too
    return storage and bool(re.search(r"^\s*(K1|M1|cameraMatrix1)\s*:|<(K1|M1|cameraMatrix1)>", text, re.M))


def opencv_rectified(path: Path):
    """The rectified pair's calibration from stereoRectify's P1/P2 in an OpenCV stereo file (as
    `hawkstereo calibrate` writes); a file without them describes raw images only."""
    import cv2

    raw = load_opencv_stereo_yaml(path)  # validates the file and gives the image size
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        P1, P2 = (opencv_node_values(fs.getNode(k), f"calibration {path} '{k}'") for k in ("P1", "P2"))
    finally:
        fs.release()
    if P1 is None or P2 is None:
        raise HawkStereoError(
            f"calibration {path} describes unrectified cameras (no P1/P2 from stereoRectify); "
            "pass the raw images with --rectify instead"
        )
    return calibration_from_projections(
        _matrix(P1, (3, 4), f"{path} 'P1'"), _matrix(P2, (3, 4), f"{path} 'P2'"), raw.size, source=str(path)
    )


def load_calibration(path: str | Path) -> StereoCalibration:
    """Pick the loader from the file's content: JSON, Middlebury (cam0=), Karlsruhe (P1_roi), KITTI (P0);
    the OAK-D dump, ROS CameraInfo pairs and OpenCV stereo YAML of this module. The result records the
    file and the format it was read as (`StereoCalibration.provenance`)."""
    calib, format = _load_rectified(path)
    return calib.read_from(path, format)


def _load_rectified(spec) -> tuple[StereoCalibration, str]:
    path_text, options = calibration_spec(spec)
    pair = _ros_pair(path_text)
    if pair:
        infos = [load_ros_camera_yaml(p) for p in pair]
        return rectified_from_camera_infos(*infos, source=path_text), "ros-camera-info"
    path = Path(path_text)
    text = read_calibration_text(path)
    if is_oakd_dump(text):
        return load_oakd_rectified(path, **options), "oakd-dump"
    if is_opencv_stereo(text):
        return opencv_rectified(path), "opencv-yaml"
    if path.suffix.lower() == ".json" or text.lstrip().startswith("{"):
        return load_depthai_json(path), "depthai-json"
    for pattern, loader, format in (
        (r"^\s*cam0\s*=", load_middlebury_calib, "middlebury"),
        (r"^\s*P1_roi\s*:", load_karlsruhe_calib, "karlsruhe"),
        (r"^\s*P0\s*:", load_kitti_calib, "kitti"),
        (r"^\s*P2\s*:", lambda p: load_kitti_calib(p, "P2", "P3"), "kitti"),
    ):
        if re.search(pattern, text, re.M):
            return loader(path), format
    raise HawkStereoError(
        f"calibration {path}: format not recognised; expected Middlebury/ETH3D calib.txt (cam0=...), "
        "KITTI (P0:/P1:), Karlsruhe (P1_roi:/P2_roi:) or DepthAI JSON"
    )


def load_raw_calibration(spec: str | Path) -> RawStereoCalibration:
    """What ``--rectify`` accepts: an OpenCV YAML/XML file, a EuRoC ``mav0`` folder (or the folder
    holding it), or ``LEFT.yaml,RIGHT.yaml`` (two Kalibr sensor.yaml files); the OAK-D dump and ROS
    CameraInfo YAML pairs of this module."""
    found = load_raw_spec(spec)
    if found is not None:
        return found
    text = str(spec)
    path = Path(text)
    if "," in text and not path.exists():
        parts = [p.strip() for p in text.split(",")]
        if len(parts) != 2 or not all(parts):
            raise HawkStereoError(f"calibration '{text}': expected LEFT.yaml,RIGHT.yaml (two files, one comma)")
        return load_kalibr_pair(*parts)
    if path.is_dir():
        for mav0 in (path, path / "mav0"):
            if (mav0 / "cam0" / "sensor.yaml").is_file():
                return load_kalibr_pair(mav0 / "cam0" / "sensor.yaml", mav0 / "cam1" / "sensor.yaml")
        raise HawkStereoError(f"calibration folder {path} holds no cam0/sensor.yaml; pass a EuRoC mav0 folder")
    if not path.exists():
        raise HawkStereoError(f"calibration file not found: {path}")
    return load_opencv_stereo_yaml(path)
