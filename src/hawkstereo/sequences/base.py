"""The one frame interface every recording reader returns.

A `StereoSequence` holds paths and small tables only (times, poses, IMU samples); the images of
a frame are read when `read(i)` asks for them, so a long recording never sits in memory.
"""

from __future__ import annotations

import csv
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hawkstereo.calib import StereoCalibration
from hawkstereo.errors import HawkStereoError
from hawkstereo.fields import times_ns


@dataclass(frozen=True)
class ImuSamples:
    """Body-frame gyroscope (rad/s) and accelerometer (specific force, m/s^2) samples."""

    t_ns: np.ndarray  # int64, increasing
    gyro: np.ndarray  # Nx3
    accel: np.ndarray  # Nx3

    def __len__(self) -> int:
        return len(self.t_ns)


@dataclass(frozen=True)
class GeoOrigin:
    """Where the world frame of a recording's poses lies on the Earth (a GNSS recording): the geodetic
    position (WGS84) of its origin, and what its axes are. ``axes``: ``"enu"`` (x east, y north, z up of the
    local tangent plane at the origin) or ``"utm"`` (x, y along the UTM grid of the origin's zone, offset to
    the origin: what Karlsruhe's INS x, y are; z up, the altitude minus the origin's)."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    axes: str = "enu"

    def __post_init__(self):
        import math

        for name in ("lat_deg", "lon_deg", "alt_m"):  # plain floats (a reader may hand numpy's)
            object.__setattr__(self, name, float(getattr(self, name)))
        if self.axes not in ("enu", "utm"):
            raise HawkStereoError(f"geo origin axes must be 'enu' or 'utm', got {self.axes!r}")
        values = (self.lat_deg, self.lon_deg, self.alt_m)
        if not all(math.isfinite(v) for v in values) or abs(self.lat_deg) > 84 or abs(self.lon_deg) > 180:
            raise HawkStereoError(
                f"geo origin (lat {self.lat_deg}, lon {self.lon_deg}, alt {self.alt_m}) must be finite degrees, "
                "latitude within +-84 (UTM) and longitude within +-180"
            )


@dataclass
class StereoSequence:
    """A recording of rectified stereo frames (or frames the reader rectifies as it reads them)."""

    name: str
    root: Path
    layout: str  # which reader made it
    calib: StereoCalibration  # of the (rectified) frames that read() returns
    times_ns: np.ndarray  # int64, one per frame
    left_paths: list[Path]
    right_paths: list[Path]
    T_body_camera: np.ndarray  # 4x4 body-from-(rectified left) camera
    truth_poses: np.ndarray | None = None  # Nx4x4 world-from-camera, NaN where not covered
    truth_source: str | None = None  # "ground truth", "INS", "synthetic truth"
    imu: ImuSamples | None = None
    trunks_path: Path | None = None  # true trunks (synthetic sequences)
    depth_paths: list[Path] | None = None  # true left depth per frame (synthetic sequences)
    transform: Callable | None = None  # (left, right) -> (left, right), e.g. rectification
    geo_origin: GeoOrigin | None = None  # where the truth poses' world lies on the Earth (GNSS recordings)
    notes: list[str] = field(default_factory=list)
    imu_time_offset_ns: int = 0  # the recording's declared camera-IMU offset: IMU time = frame time + this (Kalibr)
    imu_refused: str | None = None  # why the reader left the recording's IMU out (then ``imu`` is None)

    def __len__(self) -> int:
        return len(self.left_paths)

    def imu_frame_times(self) -> np.ndarray:
        """The frames' times on the IMU's clock (``times_ns`` + the declared offset): what IMU look-ups use."""
        return self.times_ns + np.int64(self.imu_time_offset_ns)

    def read(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """The grey uint8 pair of frame ``index``, rectified."""
        from hawkstereo.imageio import read_grey

        left, right = read_grey(self.left_paths[index]), read_grey(self.right_paths[index])
        if self.transform is not None:
            left, right = self.transform(left, right)
        return left, right

    def check_rectified(self, index: int = 0) -> list[dict]:
        """Refuse a recording whose frame ``index`` is not rectified: every frame shares the calibration, so
        `batch` and `map` check one frame, not each (the check costs several times the matching). The
        warnings of a frame the check cannot judge (too few matches), each naming the frame."""
        from hawkstereo.pipeline import check_rectified

        left, right = self.read(index)
        try:
            found = check_rectified(left, right)
        except HawkStereoError as exc:
            raise HawkStereoError(f"{self.root} (frame {index}): {exc}") from None
        return [{**w, "message": f"frame {index}: {w['message']}"} for w in found]

    def true_depth(self, index: int) -> np.ndarray | None:
        if not self.depth_paths or not self.depth_paths[index].is_file():
            return None
        from hawkstereo.fields import load_array

        shape = None if self.calib.size is None else (self.calib.height, self.calib.width)
        return load_array(self.depth_paths[index], "true depth", shape)  # never unpickled, 2-D numbers

    def describe(self) -> dict:
        return {
            "name": self.name,
            "root": str(self.root),
            "layout": self.layout,
            "frames": len(self),
            "size": list(self.calib.size or ()),
            "truth_poses": self.truth_source,
            "imu_samples": 0 if self.imu is None else len(self.imu),
            "geo_origin": None if self.geo_origin is None else vars(self.geo_origin),
            "notes": self.notes,
        }


# ---------------------------------------------------------------- small table readers shared by the layouts


def read_numeric_csv(path: Path, min_columns: int) -> np.ndarray:
    """The first ``min_columns`` numbers of each row of a CSV (comma or whitespace separated; '#' lines
    and a text header skipped)."""
    rows = []
    try:
        with open(path, newline="") as handle:
            for lineno, line in enumerate(handle, 1):
                line = line.strip()
                if not line or line.startswith("#"):
                    continue
                fields = [f for f in (line.split(",") if "," in line else line.split()) if f.strip()]
                fields = fields[:min_columns]  # trailing columns (file names, comments) are not read
                try:
                    values = [float(f) for f in fields]
                except ValueError:
                    if not rows:  # a header line
                        continue
                    raise HawkStereoError(f"{path}: line {lineno} is not numeric: {line[:60]!r}") from None
                if len(values) < min_columns:
                    raise HawkStereoError(f"{path}: line {lineno} has {len(values)} columns, expected {min_columns}")
                rows.append(values)
    except FileNotFoundError:
        raise HawkStereoError(f"file not found: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise HawkStereoError(f"cannot read {path}: {exc}") from None
    if not rows:
        raise HawkStereoError(f"{path} holds no data rows")
    table = np.array(rows, np.float64)
    if not np.isfinite(table).all():
        raise HawkStereoError(f"{path} holds non-finite values; fix or remove those rows")
    return table


def read_poses_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``t_ns,px,py,pz,qw,qx,qy,qz`` rows (EuRoC ground truth and the project's poses.csv): times, Nx4x4."""
    from hawkstereo.transforms import pose_from_quaternion

    table = read_numeric_csv(path, 8)
    quats = table[:, 4:8]
    norms = np.linalg.norm(quats, axis=1)
    if np.any(np.abs(norms - 1) > 1e-3):
        raise HawkStereoError(f"{path}: quaternions (columns qw,qx,qy,qz) must have unit norm")
    poses = np.array([pose_from_quaternion(row[1:4], row[4:8] / n) for row, n in zip(table, norms)])
    return times_ns(table[:, 0], f"{path} column t_ns"), poses


def read_imu_csv(path: Path) -> ImuSamples:
    """``t_ns,gx,gy,gz,ax,ay,az`` rows (EuRoC imu0/data.csv and the project's imu.csv)."""
    table = read_numeric_csv(path, 7)
    t = times_ns(table[:, 0], f"{path} column t_ns")
    if np.any(np.diff(t) <= 0):
        raise HawkStereoError(f"{path}: timestamps must increase")
    return ImuSamples(t, table[:, 1:4], table[:, 4:7])


def read_imu_or_reason(path: Path) -> tuple[ImuSamples | None, str | None]:
    """The IMU of a recording, or (None, why) when its time stamps do not increase: the cameras alone can still
    give poses (``--poses vo``), so a reader keeps the recording and says why the IMU is out."""
    try:
        return read_imu_csv(path), None
    except HawkStereoError as exc:
        if "timestamps must increase" not in str(exc):
            raise
        t = times_ns(read_numeric_csv(path, 7)[:, 0], f"{path} column t_ns")
        row = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        return (
            None,
            f"{path}: IMU time stamps do not increase (sample {row}: {t[row - 1]} then {t[row]} ns); IMU not used",
        )


MAX_TIME_OFFSET_S = 1.0  # camera-IMU offsets are milliseconds; a larger one is a unit slip (ms given as s)


def read_time_offset(root: Path, info: dict | None = None) -> int:
    """The camera-IMU time offset a recording declares, in ns (IMU time = camera time + offset, Kalibr's
    ``timeshift_cam_imu`` sign): ``timeshift_cam_imu`` (seconds) in ``sequence.json`` or in cam0 of a Kalibr
    ``*camchain*.yaml`` beside the recording; 0 when none is declared. Two that disagree are refused."""
    from hawkstereo.fields import load_yaml

    found = []
    if info and "timeshift_cam_imu" in info:
        found.append((root / "sequence.json", info["timeshift_cam_imu"]))
    for chain in sorted(Path(root).glob("*camchain*.yaml")):
        cam0 = (load_yaml(chain.read_text(), chain) or {}).get("cam0") or {}
        if "timeshift_cam_imu" in cam0:
            found.append((chain, cam0["timeshift_cam_imu"]))
    values = []
    for where, value in found:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
            raise HawkStereoError(f"{where}: timeshift_cam_imu must be a number of seconds, got {value!r}")
        if abs(value) > MAX_TIME_OFFSET_S:
            raise HawkStereoError(
                f"{where}: timeshift_cam_imu {value} s is implausible (camera-IMU offsets are milliseconds); "
                "give it in seconds"
            )
        values.append(int(round(float(value) * 1e9)))
    if len(set(values)) > 1:
        raise HawkStereoError(
            f"{root}: the declared camera-IMU time offsets disagree: "
            + ", ".join(f"{w.name} {v} s" for w, v in found)
            + "; keep one"
        )
    return values[0] if values else 0


def frame_names(folder: Path) -> list[str]:
    from hawkstereo.imageio import natural_key

    suffixes = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm"}
    return sorted(
        (p.name for p in folder.iterdir() if p.suffix.lower() in suffixes and not p.name.startswith(".")),
        key=natural_key,
    )


def paired_paths(left_dir: Path, right_dir: Path) -> tuple[list[Path], list[Path]]:
    """Left and right frames with the same file name; a missing right frame is an error naming it."""
    names = frame_names(left_dir)
    if not names:
        raise HawkStereoError(f"{left_dir} holds no image frames (png, jpg, bmp, tif, pgm)")
    missing = [n for n in names if not (right_dir / n).is_file()]
    if missing:
        raise HawkStereoError(
            f"right frame {right_dir / missing[0]} is missing ({len(missing)} of {len(names)} "
            f"left frames have no right frame of the same name)"
        )
    return [left_dir / n for n in names], [right_dir / n for n in names]


def write_csv(path: Path, header: list[str], rows) -> None:
    import io

    from hawkstereo.imageio import atomic_write_text

    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    atomic_write_text(Path(path), buffer.getvalue())
