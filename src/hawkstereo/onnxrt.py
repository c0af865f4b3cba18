"""One cached onnxruntime session per model file, for every learned stage (SR, matchers)."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from hawkstereo.errors import HawkStereoError

SPIN = False  # idle intra-op threads sleep instead of spinning: on cores shared with other work, measured
# quicker per HITNet tile (docs/presets_learned.md, `hawkstereo bench presets --learned`)


def session_options(threads: int | None = None, spin: bool = SPIN, arena: bool = True, level: str = "all"):
    """onnxruntime session options of every learned stage: ``threads`` intra-op threads (one inter-op),
    spinning, the CPU memory arena, and the graph optimisation level (basic | extended | all)."""
    import onnxruntime as ort

    levels = {
        "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
        "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
        "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
    }
    options = ort.SessionOptions()
    options.log_severity_level = 3
    options.graph_optimization_level = levels[level]
    options.enable_cpu_mem_arena = arena
    options.add_session_config_entry("session.intra_op.allow_spinning", "1" if spin else "0")
    if threads:
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
    return options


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
    try:
        return ort.InferenceSession(str(p), sess_options=session_options(threads), providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise HawkStereoError(f"cannot load {what} {p}: {first}") from None
