"""Reading images and ground truth, writing outputs atomically.

Images come back as uint8 (grey: 2-D, colour: HxWx3 RGB). Disparity ground truth comes back
as float32 pixels with NaN for unknown, whatever the file's encoding.
"""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
from pathlib import Path

import cv2
import numpy as np

from hawkstereo.errors import HawkStereoError

# ---------------------------------------------------------------- atomic writes

_UMASK = os.umask(0)
os.umask(_UMASK)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write to a temporary file beside ``path`` and rename it, so readers never see half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        publish_file(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def publish_file(tmp: str | Path, path: Path) -> None:
    """Give a finished temporary file the usual permissions and rename it onto ``path`` (atomic)."""
    os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600
    os.replace(tmp, path)


def write_atomically(path: Path, write) -> None:
    """Call ``write(tmp)`` with a unique temporary path beside ``path`` that keeps its suffix (libraries
    such as Open3D and laspy pick the format from it), then publish it; the temporary never stays."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}")
    os.close(fd)
    try:
        write(tmp)
        publish_file(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def json_safe(value):
    """``value`` with NaN and infinities as None and numpy scalars/arrays as Python numbers/lists, so that
    strict JSON parsers (JavaScript's, jq, Go's) read what the tool writes."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if value is None or isinstance(value, (str, int, float, bool)):
        return value
    return str(value)


def write_json(path: Path, value, indent: int = 2) -> None:
    """Strict JSON (no NaN), written atomically."""
    atomic_write_text(Path(path), json.dumps(json_safe(value), indent=indent, allow_nan=False) + "\n")


def write_image(path: Path, image: np.ndarray) -> None:
    """PNG (or any OpenCV format by suffix); RGB colour is converted to OpenCV's BGR."""
    write_bgr(path, cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image)


def write_bgr(path: Path, image: np.ndarray) -> None:
    """`write_image` of an image already in OpenCV's channel order (BGR colour, or grey)."""
    path = Path(path)
    ok, buffer = cv2.imencode(path.suffix or ".png", image)
    if not ok:
        raise HawkStereoError(f"cannot encode image for {path}")
    atomic_write_bytes(path, buffer.tobytes())


def write_npy(path: Path, array: np.ndarray) -> None:
    import io

    buffer = io.BytesIO()
    np.save(buffer, array)
    atomic_write_bytes(Path(path), buffer.getvalue())


# ---------------------------------------------------------------- images


def _imread(path: Path, flags: int) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise HawkStereoError(f"image not found: {path}" + (" (it is a folder)" if path.is_dir() else ""))
    try:
        image = cv2.imread(str(path), flags)
    except cv2.error as exc:  # e.g. a header claiming more pixels than OpenCV's decoder limit
        raise HawkStereoError(f"cannot read image {path}: {str(exc).strip().splitlines()[-1]}") from None
    if image is None or image.size == 0:
        raise HawkStereoError(f"cannot read image {path}: not an image file OpenCV can decode")
    return image


def to_uint8(image: np.ndarray) -> np.ndarray:
    if image.dtype == np.uint8:
        return image
    if image.dtype == np.uint16:
        return (image.astype(np.float32) / 257.0 + 0.5).astype(np.uint8)
    if np.issubdtype(image.dtype, np.floating):
        # NaN/inf pixels (float TIFF/EXR) would cast to arbitrary bytes: treat them as black/white
        return np.clip(np.nan_to_num(image * 255.0 + 0.5, nan=0.0), 0, 255).astype(np.uint8)
    raise HawkStereoError(f"unsupported image dtype {image.dtype}")


def to_grey(image: np.ndarray) -> np.ndarray:
    """RGB (or RGBA) to grey with ITU-R 601 weights, like OpenCV; grey passes through."""
    if image.ndim == 2:
        return image
    if image.shape[2] == 4:
        image = image[:, :, :3]
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)


def read_grey(path: str | Path) -> np.ndarray:
    """Grey uint8 2-D image (colour files are converted, 16-bit scaled to 8-bit)."""
    image = _imread(Path(path), cv2.IMREAD_UNCHANGED)
    if image.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        image = cv2.cvtColor(image, code)
    return to_uint8(image)


def read_rgb(path: str | Path) -> np.ndarray:
    image = _imread(Path(path), cv2.IMREAD_COLOR)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


# ---------------------------------------------------------------- PFM


def read_pfm(path: str | Path) -> np.ndarray:
    """PFM as float32, top row first (PFM stores bottom-up), colour channels in file order (RGB).

    Parsed here rather than by ``cv2.imread``, which agrees on standard files (scale -1 or 1;
    tests/test_library_equivalence.py) but divides the samples by a scale magnitude other than 1,
    returns colour as BGR, refuses comment lines and CRLF headers, accepts trailing bytes, and says
    only "None" (plus a log line on stderr) where this reader names what is wrong.
    """
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            header = handle.readline(16).decode("ascii").strip()
            if header not in ("Pf", "PF"):
                raise HawkStereoError(f"{path} is not a PFM file (header {header!r}); pass a PFM disparity file")
            dims = handle.readline(256).decode("ascii")
            while dims.startswith("#"):
                dims = handle.readline(256).decode("ascii")
            width, height = (int(v) for v in dims.split())
            scale = float(handle.readline(256).decode("ascii").strip())
            if width < 1 or height < 1 or not math.isfinite(scale) or scale == 0:
                raise HawkStereoError(
                    f"PFM file {path} has a bad header (size {width}x{height}, scale {scale:g}); "
                    "it needs a positive width and height and a non-zero scale"
                )
            data = np.frombuffer(handle.read(), dtype="<f4" if scale < 0 else ">f4")
    except FileNotFoundError:
        raise HawkStereoError(f"PFM file not found: {path}") from None
    except IsADirectoryError:
        raise HawkStereoError(f"PFM file {path} is a folder") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise HawkStereoError(f"cannot parse PFM file {path}: {exc}") from None
    channels = 3 if header == "PF" else 1
    expected = width * height * channels
    if data.size < expected:
        raise HawkStereoError(f"PFM file {path} is truncated ({data.size} of {expected} values)")
    if data.size > expected:
        raise HawkStereoError(f"PFM file {path} holds {data.size} values, more than its {width}x{height} header says")
    shape = (height, width, 3) if channels == 3 else (height, width)
    return np.flipud(data.reshape(shape)).astype(np.float32)


def write_pfm(path: str | Path, array: np.ndarray) -> None:
    """A 2-D array as a grey float32 PFM (little-endian, scale -1, bottom row first), written atomically."""
    array = np.ascontiguousarray(array, dtype=np.float32)
    if array.ndim != 2 or array.size == 0:
        raise HawkStereoError(f"write_pfm expects a non-empty 2-D array, got shape {array.shape}")
    ok, buffer = cv2.imencode(".pfm", array)  # OpenCV flips to PFM's bottom-up order itself
    if not ok:
        raise HawkStereoError(f"cannot encode {path} as PFM")
    atomic_write_bytes(Path(path), buffer.tobytes())


# ---------------------------------------------------------------- ground-truth disparity


def read_disparity(path: str | Path, png_scale: float | None = None) -> np.ndarray:
    """Ground-truth disparity in pixels, float32, NaN = unknown.

    Encodings: PFM (inf = unknown); NPZ/NPY float (NaN/inf = unknown); PNG uint16 = value/256
    (KITTI, 0 = unknown); PNG uint8 = value / ``png_scale`` (1 for Middlebury 2014 quarter GT,
    4 for Middlebury 2003), 0 = unknown. ``png_scale`` must be given for uint8 PNGs because
    the file itself does not say which.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".pfm":
        disp = read_pfm(path)
    elif suffix in (".npz", ".npy"):
        if not path.is_file():
            raise HawkStereoError(f"disparity file not found: {path}")
        try:
            loaded = np.load(path, allow_pickle=False)  # never unpickle a data file
            if suffix == ".npz":
                with loaded:
                    raw = loaded[loaded.files[0]]
            else:
                raw = loaded
            if not (np.issubdtype(raw.dtype, np.floating) or np.issubdtype(raw.dtype, np.integer)):
                raise TypeError(f"it holds {raw.dtype} values, not real numbers")
            disp = np.asarray(raw, dtype=np.float32)
        except (ValueError, OSError, EOFError, IndexError, TypeError, KeyError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise HawkStereoError(f"cannot read disparity file {path}: {first}; pass a float NPY/NPZ array") from None
    else:
        raw = _imread(path, cv2.IMREAD_UNCHANGED)
        if raw.ndim == 3:
            raw = raw[:, :, 0]
        if raw.dtype == np.uint16:
            disp = raw.astype(np.float32) / 256.0
        elif raw.dtype == np.uint8:
            if png_scale is None:
                raise HawkStereoError(
                    f"{path}: 8-bit disparity PNG needs its scale (1 for Middlebury 2014, 4 for 2003)"
                )
            disp = raw.astype(np.float32) / float(png_scale)
        else:
            raise HawkStereoError(f"{path}: unsupported disparity PNG dtype {raw.dtype}")
        disp[raw == 0] = np.nan
    if disp.ndim == 3 and suffix == ".pfm":
        disp = disp[:, :, 0]
    if disp.ndim != 2 or disp.size == 0:
        raise HawkStereoError(f"disparity file {path} holds an array of shape {disp.shape}, not one HxW map")
    disp = disp.astype(np.float32, copy=True)
    disp[~np.isfinite(disp)] = np.nan
    return disp


def natural_key(text: str):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", text)]
