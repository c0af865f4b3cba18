"""One cached onnxruntime session per model file, for every learned stage (SR, matchers)."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from hawkstereo.errors import HawkStereoError


@lru_cache(maxsize=8)
def onnx_session(path: str, what: str, threads: int | None = None):
    """Load ``path`` once; ``what`` names the model in the one-line error a bad file gives."""
    try:
        import onnxruntime as ort
    except ImportError:  # pragma: no cover - a core dependency
        raise HawkStereoError(f"the {what} needs onnxruntime: pip install onnxruntime") from None
    p = Path(path)
    if not p.is_file():
        raise HawkStereoError(f"{what} not found: {p}")
    options = ort.SessionOptions()
    options.log_severity_level = 3
    if threads:
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
    try:
        return ort.InferenceSession(str(p), sess_options=options, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise HawkStereoError(f"cannot load {what} {p}: {first}") from None
