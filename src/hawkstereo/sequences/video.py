"""A side-by-side stereo video (left view | right view in one frame), e.g. what a ZED or a stereo
USB camera records, through cv2.VideoCapture.

The calibration is a file beside the video, ``VIDEO.calib.txt`` (also ``VIDEO_STEM.calib.txt``,
``.json``, ``.yaml``) for one view of the pair, or passed in (a rectified `StereoCalibration`, or a
`RawStereoCalibration` that rectifies each pair as it is read). Frame times come from the fps.
"""

from __future__ import annotations

import hashlib
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hawkstereo.errors import HawkStereoError
from hawkstereo.sequences.base import StereoSequence

_LOCK = threading.Lock()
SUFFIXES = (".avi", ".mp4", ".mkv", ".mov", ".m4v", ".webm")


def is_video(root: Path) -> bool:
    return Path(root).is_file() and Path(root).suffix.lower() in SUFFIXES


def beside_calibration(video: Path) -> Path | None:
    for base in (video.name, video.stem):
        for ext in (".calib.txt", ".calib.json", ".calib.yaml"):
            if (video.parent / (base + ext)).is_file():
                return video.parent / (base + ext)
    return None


def _open(path: Path):
    import cv2

    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise HawkStereoError(f"cannot open video {path}: no decoder for it or not a video file")
    return capture


@dataclass
class VideoSequence(StereoSequence):
    """left_paths name the frames as 'VIDEO#INDEX'; the capture stays open in its process."""

    def __getstate__(self):
        state = dict(self.__dict__)
        state.pop("_capture", None)
        state.pop("_last", None)
        return state

    def _frame(self, index: int) -> np.ndarray:
        with _LOCK:  # one capture per process; a Dask worker may run several threads
            last = self.__dict__.get("_last")
            if last is None or last[0] != index:  # batch hashes a frame, then reads it: decode once
                self.__dict__["_last"] = (index, self._decode(index))
            return self.__dict__["_last"][1]

    def _decode(self, index: int) -> np.ndarray:
        import cv2

        capture, position = self.__dict__.get("_capture") or (_open(self.root), 0)
        if index != position:  # seeking costs a keyframe decode; sequential reads do not seek
            capture.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, frame = capture.read()
        self.__dict__["_capture"] = (capture, index + 1)
        if not ok or frame is None:
            raise HawkStereoError(f"video {self.root}: frame {index} cannot be decoded (dropped or damaged)")
        return frame

    def frame_digest(self, index: int) -> str:
        return hashlib.sha256(self._frame(index).tobytes()).hexdigest()

    def read(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        from hawkstereo.imageio import to_grey

        frame = self._frame(index)
        half = frame.shape[1] // 2
        left, right = (
            to_grey(np.ascontiguousarray(v[:, :, ::-1] if v.ndim == 3 else v))
            for v in (frame[:, :half], frame[:, half : 2 * half])
        )
        return self.transform(left, right) if self.transform is not None else (left, right)


def read_video(root: Path, calib=None) -> VideoSequence:
    import cv2

    from hawkstereo.calib import StereoCalibration
    from hawkstereo.calib_formats import load_calibration
    from hawkstereo.rectify import RawStereoCalibration, make_rectifier, rectify_pair
    from hawkstereo.transforms import body_from_camera

    root = Path(root)
    capture = _open(root)
    try:
        count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        fps = float(capture.get(cv2.CAP_PROP_FPS))
        width, height = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)), int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
    finally:
        capture.release()
    if count <= 0 or width < 2 or height < 1:
        raise HawkStereoError(f"video {root} reports {count} frames of {width}x{height}; nothing to read")
    if calib is None:
        found = beside_calibration(root)
        if found is None:
            raise HawkStereoError(
                f"video {root} has no calibration: put {root.name}.calib.txt beside it or pass --calib / --rectify"
            )
        calib = load_calibration(found)
    view = (width // 2, height)
    transform = None
    if isinstance(calib, RawStereoCalibration):
        rectifier = make_rectifier(calib)
        calib, transform = rectifier.calib, (lambda left, right: rectify_pair(rectifier, left, right))
    if not isinstance(calib, StereoCalibration):
        raise HawkStereoError(f"video {root}: calibration must be a StereoCalibration, got {type(calib).__name__}")
    if calib.size is not None and calib.size != view:
        raise HawkStereoError(
            f"video {root}: each view is {view[0]}x{view[1]} but the calibration is for "
            f"{calib.width}x{calib.height}; the video must be left | right side by side"
        )
    notes = [f"{count} frames at {fps:g} fps, views {view[0]}x{view[1]}"]
    if fps > 0:
        times = np.round(np.arange(count) * (1e9 / fps)).astype(np.int64)
    else:
        times = np.arange(count, dtype=np.int64)
        notes.append("the video has no frame rate: frame times are frame numbers")
    names = [Path(f"{root}#{i}") for i in range(count)]
    return VideoSequence(
        name=root.stem,
        root=root,
        layout="video",
        calib=calib,
        times_ns=times,
        left_paths=names,
        right_paths=list(names),
        T_body_camera=body_from_camera(),
        transform=transform,
        notes=notes,
    )
