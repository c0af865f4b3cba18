"""ROS 1 bags, ROS 2 bags (sqlite3 or mcap storage) and bare ``.mcap`` files, through ``rosbags``.

Opening scans the bag once for the image topics' (bag time, header stamp) pairs, without
deserialising the images: the header stamp is the first field of every Image/CompressedImage,
so it is read straight from the raw bytes. ``read(i)`` then fetches and decodes just that pair.
CameraInfo gives the calibration (one message per camera is read); Imu messages the IMU table.
"""

from __future__ import annotations

import hashlib
import struct
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hawkstereo.errors import HawkStereoError
from hawkstereo.sequences.base import ImuSamples, StereoSequence

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
INFO_TYPE, IMU_TYPE = "sensor_msgs/msg/CameraInfo", "sensor_msgs/msg/Imu"
ENCODINGS = ("mono8", "mono16", "bgr8", "rgb8", "8uc1", "16uc1", "bgra8", "rgba8")
# Name pairs that mark a stereo pair's topics, tried in order.
SIDE_WORDS = (("left", "right"), ("cam0", "cam1"), ("infra1", "infra2"))
DEFAULT_TOLERANCE_NS = 5_000_000
_LOCK = threading.Lock()


def is_bag(root: Path) -> bool:
    root = Path(root)
    if root.is_file():
        return root.suffix.lower() in (".bag", ".mcap")
    return (root / "metadata.yaml").is_file()


def _reader(path: Path):
    from rosbags.highlevel import AnyReader

    reader = AnyReader([path])
    _guarded(path, reader.open)
    return reader


def _guarded(path: Path, fn, *args):
    """Run a rosbags call; any failure of the parser on a damaged file becomes one line naming the bag.
    rosbags raises many types (its ReaderErrors, struct, sqlite3, lz4, KeyError...), so all are caught."""
    try:
        return fn(*args)
    except HawkStereoError:
        raise
    except Exception as exc:  # noqa: BLE001 - see the docstring
        reason = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else type(exc).__name__
        raise HawkStereoError(f"cannot read bag {path}: {reason} (is it truncated or still being written?)") from None


def _clean(text) -> str:
    """A bag's own strings (topics, encodings) inside a one-line message: escaped and short."""
    return str(text).encode("unicode_escape").decode("ascii")[:80]


def header_stamp(raw: bytes, ros2: bool) -> int | None:
    """ns of the message's header stamp, read from the serialised bytes (Header comes first)."""
    try:
        if ros2:  # CDR: 4-byte encapsulation (byte 1: 1 = little endian), int32 sec, uint32 nanosec
            order = "<" if raw[1] == 1 else ">"
            sec, nsec = struct.unpack_from(order + "iI", raw, 4)
        else:  # ROS 1: uint32 seq, uint32 secs, uint32 nsecs
            sec, nsec = struct.unpack_from("<II", raw, 4)
    except (struct.error, IndexError):
        return None
    return sec * 1_000_000_000 + nsec if sec or nsec else None


def pick_topics(topics: dict[str, str], left: str | None, right: str | None, source: Path) -> tuple[str, str]:
    """The left/right image topics: given, or the one pair whose names differ only in left/right."""
    images = sorted(t for t, kind in topics.items() if kind in IMAGE_TYPES)
    listed = ", ".join(_clean(t) for t in images) or "none"
    for name, topic in (("left", left), ("right", right)):
        if topic is not None and topic not in images:
            raise HawkStereoError(
                f"bag {source} has no image topic '{_clean(topic)}' for the {name} view; image topics: {listed}"
            )
    if left and right:
        return left, right
    for lw, rw in SIDE_WORDS:
        pairs = [(t, t.replace(lw, rw)) for t in images if lw in t and t.replace(lw, rw) in images]
        pairs = [p for p in pairs if (left in (None, p[0])) and (right in (None, p[1]))]
        # A camera driver often publishes raw, rectified and compressed versions: prefer rectified
        # (no distortion to undo), then uncompressed.
        pairs.sort(key=lambda p: ("rect" not in p[0], topics[p[0]].endswith("CompressedImage"), p[0]))
        if pairs:
            return pairs[0]
    raise HawkStereoError(
        f"bag {source}: cannot tell the left/right image topics among {listed}; pass --left-topic and --right-topic"
    )


def pair_by_time(t_left: np.ndarray, t_right: np.ndarray, tolerance_ns: int) -> list[tuple[int, int]]:
    """(left index, right index) of frames whose stamps are within the tolerance; each frame used once."""
    if not len(t_left) or not len(t_right):
        return []
    order = np.argsort(t_right, kind="stable")
    sorted_r = t_right[order]
    j = np.clip(np.searchsorted(sorted_r, t_left), 1, len(sorted_r)) - 1
    nxt = np.minimum(j + 1, len(sorted_r) - 1)
    j = np.where(np.abs(sorted_r[nxt] - t_left) < np.abs(sorted_r[j] - t_left), nxt, j)
    pairs, used = [], set()
    for i in np.argsort(np.abs(sorted_r[j] - t_left), kind="stable"):  # closest pairs claim first
        if abs(int(sorted_r[j[i]]) - int(t_left[i])) <= tolerance_ns and j[i] not in used:
            used.add(j[i])
            pairs.append((int(i), int(order[j[i]])))
    return sorted(pairs)


def decode_image(msg, msgtype: str, where: str) -> np.ndarray:
    """Grey (or colour RGB) array of an Image or CompressedImage message."""
    import cv2

    data = np.frombuffer(bytes(msg.data), np.uint8)
    if msgtype.endswith("CompressedImage"):
        fmt = str(msg.format).lower()
        if "compresseddepth" in fmt:
            raise HawkStereoError(f"{where}: compressedDepth images are not stereo views")
        image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
        if image is None:
            raise HawkStereoError(f"{where}: cannot decode the compressed image (format {_clean(msg.format)!r})")
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB) if image.ndim == 3 else image
    encoding = str(msg.encoding).lower()
    if encoding not in ENCODINGS:
        raise HawkStereoError(
            f"{where}: image encoding {_clean(msg.encoding)!r} is not supported "
            "(mono8, mono16, bgr8, rgb8); convert the topic first"
        )
    wide = encoding in ("mono16", "16uc1")
    channels = {"bgr8": 3, "rgb8": 3, "bgra8": 4, "rgba8": 4}.get(encoding, 1)
    itemsize = 2 if wide else 1
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height <= 0 or width <= 0 or step < width * channels * itemsize or data.size < step * height:
        raise HawkStereoError(
            f"{where}: {width}x{height} {encoding!r} image with step {step} does not fit its {data.size} bytes"
        )
    rows = data[: step * height].reshape(height, step)[:, : width * channels * itemsize]
    if wide:
        rows = rows.copy().view(">u2" if msg.is_bigendian else "<u2").astype(np.uint16)
    image = rows.reshape(height, width, channels) if channels > 1 else rows.reshape(height, width)
    if encoding.startswith("bgr"):
        image = image[:, :, [2, 1, 0]]
    return np.ascontiguousarray(image)


def _info(msg) -> dict:
    """CameraInfo (ROS 1 'K'/'D', ROS 2 'k'/'d' field names) as the dict calib_formats uses."""
    from hawkstereo.calib_formats import _matrix, camera_distortion

    def get(name):
        return getattr(msg, name.lower(), None) if hasattr(msg, name.lower()) else getattr(msg, name)

    where = "CameraInfo"
    return {
        "size": (int(msg.width), int(msg.height)),
        "K": _matrix(get("K"), (3, 3), f"{where} K"),
        "D": camera_distortion(msg.distortion_model, list(np.asarray(get("D"), float)), where),
        "R": _matrix(get("R"), (3, 3), f"{where} R"),
        "P": _matrix(get("P"), (3, 4), f"{where} P"),
    }


def _info_topic(topics: dict[str, str], image_topic: str) -> str | None:
    """The CameraInfo nearest an image topic up its namespace (/cam/left/image_raw/compressed ->
    /cam/left/camera_info), as image_transport places them."""
    infos = sorted(t for t, kind in topics.items() if kind == INFO_TYPE)
    parent = image_topic
    while "/" in parent:
        parent = parent.rsplit("/", 1)[0]
        same = [t for t in infos if t.rsplit("/", 1)[0] == parent]
        if same:
            return same[0]
    return None


@dataclass
class BagSequence(StereoSequence):
    """A StereoSequence whose frames are messages: left_paths name them as 'BAG#TOPIC@STAMP'."""

    topics: tuple[str, str] = ("", "")
    msgtypes: tuple[str, str] = ("", "")
    frames: list = field(default_factory=list)  # (left bag time, left ordinal, right bag time, right ordinal)

    def __getstate__(self):  # the open reader stays in its process
        state = dict(self.__dict__)
        state.pop("_open", None)
        state.pop("_last", None)
        return state

    def _raw(self, index: int) -> tuple[bytes, bytes]:
        with _LOCK:  # one open reader per process; a Dask worker may run several threads
            last = self.__dict__.get("_last")
            if last is None or last[0] != index:  # batch hashes a frame, then reads it: fetch once
                self.__dict__["_last"] = (index, self._fetch(index))
            return self.__dict__["_last"][1]

    def _fetch(self, index: int) -> tuple[bytes, bytes]:
        reader = self.__dict__.get("_open") or _reader(self.root)
        self.__dict__["_open"] = reader
        t_l, k_l, t_r, k_r = self.frames[index]
        out = []
        for topic, t, k in ((self.topics[0], t_l, k_l), (self.topics[1], t_r, k_r)):
            connections = [c for c in reader.connections if c.topic == topic]
            found = _guarded(self.root, lambda c=connections, t=t: [raw for _, _, raw in reader.messages(c, t, t + 1)])
            if len(found) <= k:
                raise HawkStereoError(
                    f"bag {self.root}: message {_clean(topic)} at {t} ns is gone; was the bag rewritten?"
                )
            out.append(bytes(found[k]))
        return out[0], out[1]

    def frame_digest(self, index: int) -> str:
        """Hash of the frame's two serialised messages: what batch's manifest compares on restart."""
        left, right = self._raw(index)
        return hashlib.sha256(left + b"|" + right).hexdigest()

    def read(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        from hawkstereo.imageio import to_grey, to_uint8

        raws = self._raw(index)
        reader = self.__dict__["_open"]
        views = []
        for raw, topic, msgtype in zip(raws, self.topics, self.msgtypes):
            where = f"bag {self.root} topic {_clean(topic)} frame {index}"
            msg = _guarded(self.root, reader.deserialize, raw, msgtype)
            views.append(to_uint8(to_grey(decode_image(msg, msgtype, where))))
        left, right = views
        return self.transform(left, right) if self.transform is not None else (left, right)


def _scan(reader, topics: tuple[str, str], path: Path) -> dict:
    """Per topic: bag times and header stamps (the bag time where a message has no stamp)."""
    tables = {t: ([], []) for t in topics}
    iterator = _guarded(path, reader.messages, [c for c in reader.connections if c.topic in topics])
    while (item := _guarded(path, next, iterator, None)) is not None:
        con, t, raw = item
        times, stamps = tables[con.topic]
        times.append(t)
        stamps.append(header_stamp(raw, reader.is2) or t)
    return {topic: (np.array(times, np.int64), np.array(stamps, np.int64)) for topic, (times, stamps) in tables.items()}


def _ordinals(times: np.ndarray) -> np.ndarray:
    """Rank of each message among those of its topic with the same bag time (read(i) asks by time)."""
    ranks, seen = np.zeros(len(times), np.int64), {}
    for i, t in enumerate(times.tolist()):
        ranks[i] = seen.get(t, 0)
        seen[t] = ranks[i] + 1
    return ranks


def _first(reader, topic: str, path: Path):
    connections = [c for c in reader.connections if c.topic == topic]
    iterator = _guarded(path, reader.messages, connections)
    item = _guarded(path, next, iterator, None)
    if item is None:
        return None
    con, _, raw = item
    return _guarded(path, reader.deserialize, raw, con.msgtype)


def _imu(reader, topics: dict[str, str], path: Path) -> ImuSamples | None:
    imu_topics = sorted(t for t, kind in topics.items() if kind == IMU_TYPE)
    if not imu_topics:
        return None
    rows = []
    iterator = _guarded(path, reader.messages, [c for c in reader.connections if c.topic == imu_topics[0]])
    while (item := _guarded(path, next, iterator, None)) is not None:
        con, t, raw = item
        m = _guarded(path, reader.deserialize, raw, con.msgtype)
        stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec or t
        w, a = m.angular_velocity, m.linear_acceleration
        rows.append((stamp, w.x, w.y, w.z, a.x, a.y, a.z))
    table = np.array(sorted(rows), np.float64).reshape(-1, 7)
    keep = np.concatenate([[True], np.diff(table[:, 0]) > 0])  # ImuSamples needs increasing times
    table = table[keep & np.isfinite(table).all(axis=1)]
    if not len(table):
        return None
    return ImuSamples(table[:, 0].astype(np.int64), table[:, 1:4], table[:, 4:7])


def _calibration(reader, topics, pair, path: Path, calib):
    """(rectified StereoCalibration, rectify transform or None, note)."""
    from hawkstereo.calib_formats import looks_rectified, raw_from_camera_infos, rectified_from_camera_infos
    from hawkstereo.rectify import RawStereoCalibration, make_rectifier, rectify_pair

    if calib is None:
        infos = []
        for topic in pair:
            info_topic = _info_topic(topics, topic)
            msg = _first(reader, info_topic, path) if info_topic else None
            if msg is None:
                raise HawkStereoError(
                    f"bag {path}: image topic {_clean(topic)} has no CameraInfo beside it; pass --calib"
                )
            try:
                infos.append(_info(msg))
            except HawkStereoError as exc:
                raise HawkStereoError(f"bag {path} topic {_clean(info_topic)}: {exc}") from None
        source = f"{path} CameraInfo"
        # image_rect topics (or infos without distortion and rotation) are rectified already: use P.
        if all("rect" in t for t in pair) or all(looks_rectified(i) for i in infos):
            return rectified_from_camera_infos(*infos, source=source), None, "rectified (CameraInfo P matrices)"
        calib = raw_from_camera_infos(*infos, source=source)
    if isinstance(calib, RawStereoCalibration):
        rectifier = make_rectifier(calib)
        return rectifier.calib, (lambda left, right: rectify_pair(rectifier, left, right)), "rectified on reading"
    return calib, None, "rectified (given calibration)"


def read_bag(
    root: Path,
    left_topic: str | None = None,
    right_topic: str | None = None,
    tolerance_ns: int = DEFAULT_TOLERANCE_NS,
    calib=None,
) -> BagSequence:
    """A bag's stereo frames. ``calib``: a StereoCalibration (rectified images), a RawStereoCalibration
    (rectified as read) or None (from the CameraInfo topics)."""
    from hawkstereo.transforms import body_from_camera

    root = Path(root)
    if not root.exists():
        raise HawkStereoError(f"bag not found: {root}")
    reader = _reader(root)
    try:
        topics = {c.topic: c.msgtype for c in reader.connections}
        pair = pick_topics(topics, left_topic, right_topic, root)
        for topic in pair:  # refuse an unknown encoding now, not on every frame
            first = _first(reader, topic, root)
            if first is None:
                raise HawkStereoError(f"bag {root}: topic {_clean(topic)} holds no messages")
            decode_image(first, topics[topic], f"bag {root} topic {_clean(topic)}")
        calibration, transform, how = _calibration(reader, topics, pair, root, calib)
        tables = _scan(reader, pair, root)
        imu = _imu(reader, topics, root)
    finally:
        reader.close()
    (tl, sl), (tr, sr) = tables[pair[0]], tables[pair[1]]
    matched = pair_by_time(sl, sr, int(tolerance_ns))
    if not matched:
        raise HawkStereoError(
            f"bag {root}: no {_clean(pair[0])} frame has a {_clean(pair[1])} frame within "
            f"{tolerance_ns / 1e6:g} ms; check the topics or widen --tolerance-ms"
        )
    ol, orr = _ordinals(tl), _ordinals(tr)
    notes = [f"topics {_clean(pair[0])} + {_clean(pair[1])}, {how}"]
    unpaired_l, unpaired_r = len(tl) - len(matched), len(tr) - len(matched)
    if unpaired_l or unpaired_r:
        notes.append(
            f"{unpaired_l} left and {unpaired_r} right frames have no partner within "
            f"{tolerance_ns / 1e6:g} ms and were left out"
        )
    return BagSequence(
        name=root.stem,
        root=root,
        layout="rosbag",
        calib=calibration,
        times_ns=sl[[i for i, _ in matched]],
        left_paths=[Path(f"{root}#{pair[0]}@{sl[i]}") for i, _ in matched],
        right_paths=[Path(f"{root}#{pair[1]}@{sr[j]}") for _, j in matched],
        T_body_camera=body_from_camera(),
        imu=imu,
        transform=transform,
        notes=notes,
        topics=pair,
        msgtypes=(topics[pair[0]], topics[pair[1]]),
        frames=[(int(tl[i]), int(ol[i]), int(tr[j]), int(orr[j])) for i, j in matched],
    )
