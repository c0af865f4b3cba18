"""What `best`'s learned matcher costs, and where its accuracy goes (issue 19, items 2 and 3):
``hawkstereo bench presets --learned``.

Three parts, one run, the reference SGBM 3-way timed in it:

- **tile plans** (item 2): HITNet's 240x320 tiles at the pair's own resolution (x1), on a grid halved (x1/2) or
  quartered (x1/4) with the disparity scaled back up, squeezed into one tile (`hitnet`), and `best` itself (its
  automatic plan, `stereo.learned.plan_tiles`), on every GT pair of ../shared/data and on wide-range pairs made
  from them (`wide_pairs`: a GT pair resized x2 or x4, its GT disparity x2 or x4, so the range is 2-4x and the
  ground truth still exact): bad-3 (invalid counted as bad) on each pair's own grid, and the network runs (tiles:
  the cost, deterministic; each tile's time is measured below, and one network answer per window is kept, so
  plans sharing a window run it once);
- **onnxruntime** (item 3): one tile's time with the session options varied one at a time (spinning, intra-op
  threads, memory arena, graph optimisation level) and with the network INT8-quantised
  (``onnxruntime.quantization.quantize_dynamic``, written under ``--out``, never shipped unless it measures
  better); `best` per 640x400 frame (Motorcycle resampled, the frame every timing benchmark quotes) as shipped,
  as before (spinning) and on 1 thread; interleaved rounds, medians, `best` as a ratio to native SGBM 3-way in
  the same rounds; the quantised network's bad-3 against the float one on the real pairs;
- **only where it pays** (item 3): HITNet run only on the tiles where SGBM 3-way's result is unsure (invalid, or
  confidence below `stereo.learned.GATE_CONFIDENCE`) on more than a threshold of the tile's pixels, SGBM 3-way
  elsewhere (its unsure pixels from the x1/2 grid, or not): bad-3 and the tiles run per threshold, and `best`
  with it per 640x400 frame.

Writes ``bench_presets_learned.json`` and ``.md`` under ``--out`` and the markdown to docs/presets_learned.md.
"""

from __future__ import annotations

import statistics
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from hawkstereo.errors import HawkStereoError
from hawkstereo.presets import PRESETS

SCALES = {"x1": 1.0, "x1/2": 0.5, "x1/4": 0.25}
WIDE = (("Motorcycle-skimage", 2, None), ("Motorcycle-skimage", 4, (500, 1500)))  # (pair, factor, rows kept)
# HITNet only where SGBM 3-way is unsure (`stereo.learned.gated_match`): (threshold, fill the skipped tiles' unsure
# pixels from the x1/2 grid); a tile runs when more than the threshold of its pixels is unsure
GATES = ((0.1, True), (0.15, True), (0.2, True), (0.3, True), (0.1, False), (0.2, False))
FRAME_GATES = (0.15, 0.2, 0.3)  # `best` with --param gate=T, timed per 640x400 frame
INT8_PAIRS = ("Motorcycle-skimage", "Teddy-2003", "Cones-2003")  # the quantised network's bad-3 (its tiles are slow)
BASE = {"enhance": "none", "matcher": "sgbm-3way", "upscale": "none"}  # the reference, as bench.presets.BASE (which
# imports this module, so it cannot be imported here)
TIME_TARGET = 20.0  # issue 19: `best` at most 20x native SGBM 3-way per 640x400 frame
BAD3_TARGET = 1.0  # ... with at most +1 bad-3 point against today's `best`
# session variants: (label, threads (None: the shipped count), spin, arena, level, model)
SESSIONS = (
    ("shipped (idle cores, no spinning, arena, level all)", None, False, True, "all", "float"),
    ("threads = cores, spinning (before)", "cores", True, True, "all", "float"),
    ("threads = cores", "cores", False, True, "all", "float"),
    ("1 thread", 1, False, True, "all", "float"),
    ("no memory arena", None, False, False, "all", "float"),
    ("graph level basic", None, False, True, "basic", "float"),
    ("int8 dynamic", None, False, True, "all", "int8"),
)


@dataclass(frozen=True)
class PlanRow:
    pair: str
    kind: str  # real | wide
    width: int
    height: int
    max_disparity: float
    candidate: str
    scale: float | None
    tiles: int
    bad3: float | None  # None: refused
    density: float | None
    note: str = ""  # the refusal, or the warning `best` recorded


@dataclass(frozen=True)
class GateRow:
    pair: str
    candidate: str  # `gate_name(threshold, coarse_fill)`
    tiles_run: int
    tiles: int
    bad3: float
    density: float


@dataclass(frozen=True)
class Int8Row:
    pair: str
    bad3_float: float
    bad3_int8: float
    mean_abs_diff_px: float


@dataclass(frozen=True)
class TileRow:
    variant: str
    ms_per_tile: float
    x_shipped: float
    max_abs_diff_px: float  # against the shipped session's output on the same tile


@dataclass(frozen=True)
class TimeRow:
    variant: str
    ms_640x400: float
    x_sgbm3way: float
    max_abs_diff_px: float  # against the shipped `best`'s disparity on the same frame


# cases


def wide_pairs(pairs) -> list:
    """`WIDE`: (pair, factor k, rows kept) -> the pair resized xk (cubic), GT nearest xk times k, with a stand-in
    calibration whose range is k times the pair's (`evaluation.matching_calibration`)."""
    import cv2

    from hawkstereo.calib import StereoCalibration
    from hawkstereo.datasets import GTPair
    from hawkstereo.evaluation import matching_calibration

    by_name = {p.name: p for p in pairs}
    out = []
    for name, k, rows in WIDE:
        if name not in by_name:
            continue
        p = by_name[name]
        h, w = p.left.shape
        size = (w * k, h * k)
        left, right = (cv2.resize(v, size, interpolation=cv2.INTER_CUBIC) for v in (p.left, p.right))
        gt = cv2.resize(p.gt, size, interpolation=cv2.INTER_NEAREST) * k
        label = f"{name} x{k}"
        if rows:
            left, right, gt = left[rows[0] : rows[1]], right[rows[0] : rows[1]], gt[rows[0] : rows[1]]
            label += f" rows {rows[0]}-{rows[1] - 1}"
        hh, ww = left.shape
        max_d = matching_calibration(p)[0].max_disparity * k
        calib = StereoCalibration(1.0, 1.0, ww / 2, hh / 2, 1.0, width=ww, height=hh, max_disparity=max_d)
        out.append((GTPair(label, left, right, gt.astype(np.float32)), calib))
    return out


def all_pairs(data: Path) -> list:
    """(kind, pair, calibration) for every GT pair of ``data`` and the wide-range pairs made from them."""
    from hawkstereo.datasets import gt_pairs
    from hawkstereo.evaluation import matching_calibration

    pairs = gt_pairs(data)
    out = [("real", p, matching_calibration(p)[0]) for p in pairs]
    return out + [("wide", p, c) for p, c in wide_pairs(pairs)]


# run


def _hitnet():
    from hawkstereo.stereo.learned import _matcher, default_hitnet_path

    return _matcher(str(default_hitnet_path()))


@contextmanager
def one_run_per_window():
    """The shipped HITNet matcher answering each distinct window once (plans and gates share windows)."""
    matcher = _hitnet()
    run, memo = matcher.match, {}

    def match(a, b):
        key = hash((a.tobytes(), b.tobytes(), a.shape))
        if key not in memo:
            memo[key] = run(a, b)
        return memo[key]

    matcher.match = match
    try:
        yield memo
    finally:
        del matcher.match


def tiles_of(h: int, w: int, max_d: float, scale: float) -> int:
    """Network runs of `stereo.learned.planned_match` on an h x w pair at ``scale``."""
    from hawkstereo.stereo.learned import TILE_OVERLAP, TILE_PAD, tile_windows

    sh, sw = max(1, round(h * scale)), max(1, round(w * scale))
    return len(tile_windows(sh, sw, 240, 320, int(np.ceil(max_d * scale)) + TILE_PAD, TILE_OVERLAP))


def plan_rows(kind: str, pair, calib) -> list[PlanRow]:
    """Every tile plan on one pair (a plan the range leaves no room for: a row with its refusal)."""
    from hawkstereo.errors import HawkStereoError
    from hawkstereo.metrics import disparity_metrics
    from hawkstereo.pipeline import run_pipeline
    from hawkstereo.stereo.learned import plan_tiles

    h, w = pair.left.shape
    max_d = float(calib.max_disparity)
    runs = [(n, dict(matcher="hitnet-tiled", matcher_params={"scale": s}), s) for n, s in SCALES.items()]
    runs.append(("squeezed (hitnet)", dict(matcher="hitnet"), None))
    runs.append(("best (automatic)", dict(preset="best"), plan_tiles(max_d, 320).scale))
    rows = []
    for name, cfg, scale in runs:
        tiles = 1 if scale is None else tiles_of(h, w, max_d, scale)
        try:
            result = run_pipeline(pair.left, pair.right, calib, **cfg)
        except HawkStereoError as exc:
            rows.append(PlanRow(pair.name, kind, w, h, max_d, name, scale, 0, None, None, str(exc)))
            continue
        m = disparity_metrics(result.disparity.values, pair.gt)
        note = "; ".join(x["message"] for x in result.warnings if x["check"] == "learned-coarse-grid")
        rows.append(PlanRow(pair.name, kind, w, h, max_d, name, scale, tiles, m["bad3"], m["density"], note))
    return rows


def gate_name(threshold: float, coarse_fill: bool = True) -> str:
    return f"gate {threshold:g}" + (" + x1/2 fill" if coarse_fill else ", sgbm-3way fill")


def gate_rows(real) -> list[GateRow]:
    """`stereo.learned.gated_match` at every `GATES` setting on the real pairs (full-resolution plans)."""
    from hawkstereo.metrics import disparity_metrics
    from hawkstereo.stereo.learned import classic_unsure, gated_match, plan_tiles

    rows = []
    for pair, calib in real:
        classic = classic_unsure(pair.left, pair.right, calib)
        plan = plan_tiles(float(calib.max_disparity), 320)
        for t, fill in GATES:
            d, n_run, n = gated_match(_hitnet(), pair.left, pair.right, plan, *classic, t, fill)
            m = disparity_metrics(d, pair.gt)
            rows.append(GateRow(pair.name, gate_name(t, fill), n_run, n, m["bad3"], m["density"]))
    return rows


def int8_model(out: Path) -> Path:
    """The shipped HITNet's weights quantised to 8 bits (dynamic: activations quantised at run time)."""
    try:
        from onnxruntime.quantization import QuantType, quantize_dynamic
    except ImportError:  # onnxruntime's quantisation tools need the onnx package (the `train` extra)
        raise HawkStereoError("the INT8 part of `bench presets --learned` needs onnx: pip install onnx") from None

    from hawkstereo.stereo.learned import default_hitnet_path

    path = Path(out) / "hitnet_int8_dynamic.onnx"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        quantize_dynamic(str(default_hitnet_path()), str(path), weight_type=QuantType.QUInt8)
    return path


def int8_rows(real, int8_path: Path) -> list[Int8Row]:
    """The quantised network's tiles against the float network's (kept per window: `one_run_per_window`)."""
    from hawkstereo.metrics import disparity_metrics
    from hawkstereo.stereo.learned import OnnxStereoMatcher, plan_tiles, planned_match

    q = OnnxStereoMatcher(int8_path)
    rows = []
    for pair, calib in (x for x in real if x[0].name in INT8_PAIRS):
        plan = plan_tiles(float(calib.max_disparity), 320)
        a = planned_match(_hitnet(), pair.left, pair.right, plan)
        b = planned_match(q, pair.left, pair.right, plan)
        diff = float(np.nanmean(np.abs(a - b)))
        rows.append(
            Int8Row(pair.name, disparity_metrics(a, pair.gt)["bad3"], disparity_metrics(b, pair.gt)["bad3"], diff)
        )
    return rows


def _session(threads, spin, arena, level, path):
    import onnxruntime as ort

    from hawkstereo.onnxrt import session_options
    from hawkstereo.stereo.learned import _cores, _threads

    threads = _cores() if threads == "cores" else threads
    options = session_options(threads or _threads(), spin, arena, level)
    return ort.InferenceSession(str(path), sess_options=options, providers=["CPUExecutionProvider"])


def _interleaved(jobs: dict, repeats: int) -> tuple[dict, dict]:
    """(median ms, first output) per job, every job once per round so drift hits all alike."""
    outputs = {n: fn() for n, fn in jobs.items()}  # warm-up, and each job's answer
    timed = {n: [] for n in jobs}
    for _ in range(repeats):
        for n, fn in jobs.items():
            t0 = time.perf_counter()
            fn()
            timed[n].append(time.perf_counter() - t0)
    return {n: 1000 * statistics.median(v) for n, v in timed.items()}, outputs


def tile_rows(repeats: int, int8_path: Path) -> list[TileRow]:
    """One 240x320 tile of the 640x400 frame through each session variant of `SESSIONS`."""
    from hawkstereo.datasets import motorcycle_640x400
    from hawkstereo.stereo.learned import default_hitnet_path

    left, right, _ = motorcycle_640x400()
    feed = np.stack([left[:240, :320], right[:240, :320]])[None].astype(np.float32) / 255.0
    paths = {"float": default_hitnet_path(), "int8": int8_path}
    sessions = {label: _session(t, s, a, lv, paths[m]) for label, t, s, a, lv, m in SESSIONS}
    jobs = {label: (lambda s=s: s.run(None, {s.get_inputs()[0].name: feed})[0]) for label, s in sessions.items()}
    ms, out = _interleaved(jobs, repeats)
    ref = SESSIONS[0][0]
    return [TileRow(n, ms[n], ms[n] / ms[ref], float(np.max(np.abs(out[n] - out[ref])))) for n in ms]


def time_rows(repeats: int) -> tuple[list[TimeRow], float]:
    """`best` per 640x400 frame as shipped, as before (threads = cores, spinning), with threads = cores, and with
    ``--param gate=T``, in interleaved rounds with the reference native SGBM 3-way; medians."""
    from hawkstereo.datasets import motorcycle_640x400
    from hawkstereo.pipeline import run_pipeline
    from hawkstereo.settings import PipelineSettings
    from hawkstereo.stereo.learned import default_hitnet_path

    left, right, calib = motorcycle_640x400()
    matcher = _hitnet()
    shipped = matcher.session
    path = default_hitnet_path()
    variants = {
        "best": (None, {}),
        "best as before (threads = cores, spinning)": (_session("cores", True, True, "all", path), {}),
        "best, threads = cores": (_session("cores", False, True, "all", path), {}),
    }
    variants.update({f"best, gate {t:g}": (None, {"gate": t}) for t in FRAME_GATES})

    def run_best(session, params):
        matcher.session = session or shipped
        settings = PipelineSettings(preset="best", check_rectification=False, matcher_params=params)
        try:
            return run_pipeline(left, right, calib, settings).disparity.values
        finally:
            matcher.session = shipped

    jobs = {"_base": lambda: run_pipeline(left, right, calib, **BASE).disparity.values}
    jobs.update({n: (lambda v=v: run_best(*v)) for n, v in variants.items()})
    ms, out = _interleaved(jobs, repeats)
    base = ms.pop("_base")
    return [TimeRow(n, ms[n], ms[n] / base, float(np.nanmax(np.abs(out[n] - out["best"])))) for n in ms], base


# summary


def _mean(values) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def plan_summary(rows: list[PlanRow]) -> list[dict]:
    """Per kind of pair and candidate: pairs, refused, mean bad-3 over the pairs served, their network runs."""
    out = []
    for kind in ("real", "wide"):
        for cand in dict.fromkeys(r.candidate for r in rows):
            mine = [r for r in rows if r.kind == kind and r.candidate == cand]
            if not mine:
                continue
            served = [r for r in mine if r.bad3 is not None]
            out.append(
                {
                    "kind": kind,
                    "candidate": cand,
                    "pairs": len(mine),
                    "refused": len(mine) - len(served),
                    "bad3": _mean(r.bad3 for r in served),
                    "tiles": sum(r.tiles for r in served),
                }
            )
    return out


def targets(frames: list[TimeRow], gates: list[GateRow], plan: list[PlanRow]) -> list[dict]:
    """Each timed variant against issue 19's target: at most `TIME_TARGET` x native SGBM 3-way per 640x400 frame
    and a mean bad-3 on the real pairs at most `BAD3_TARGET` above today's `best` (x1 tiles + deep fovea): a
    session option that leaves the disparity as it was adds 0; the gated tiles their bad-3 against the x1 tiles'."""
    tiles_bad3 = _mean(r.bad3 for r in plan if r.kind == "real" and r.candidate == "x1")
    out = []
    for r in frames:
        if ", gate " in r.variant:
            delta = _mean(g.bad3 for g in gates if g.candidate == gate_name(float(r.variant.rsplit(" ", 1)[1])))
            delta = None if delta is None else delta - tiles_bad3
        else:
            delta = 0.0 if r.max_abs_diff_px < 0.05 else None
        ok = delta is not None and r.x_sgbm3way <= TIME_TARGET and delta <= BAD3_TARGET
        out.append({"variant": r.variant, "x_sgbm3way": r.x_sgbm3way, "bad3_delta": delta, "meets_target": ok})
    return out


def gate_summary(gates: list[GateRow]) -> list[dict]:
    """Per gated candidate: mean bad-3 and density over the real pairs, and the tiles run of all tiles."""
    out = []
    for cand in dict.fromkeys(g.candidate for g in gates):
        mine = [g for g in gates if g.candidate == cand]
        out.append(
            {
                "candidate": cand,
                "bad3": _mean(g.bad3 for g in mine),
                "density": _mean(g.density for g in mine),
                "tiles_run": sum(g.tiles_run for g in mine),
                "tiles": sum(g.tiles for g in mine),
            }
        )
    return out


def _gate_deltas(gates: list[GateRow], plan: list[PlanRow]) -> dict[float, dict[str, tuple[float, int]]]:
    """threshold -> pair -> (bad-3 of `gate t + x1/2 fill` minus the x1 tiles' on that pair, network runs)."""
    x1 = {r.pair: r.bad3 for r in plan if r.kind == "real" and r.candidate == "x1"}
    out: dict[float, dict[str, tuple[float, int]]] = {}
    for t, fill in GATES:
        if fill:
            rows = [g for g in gates if g.candidate == gate_name(t, True) and g.pair in x1]
            out[t] = {g.pair: (g.bad3 - x1[g.pair], g.tiles_run) for g in rows}
    return out


def gate_choice(gates: list[GateRow], plan: list[PlanRow], held_out: str | None = None) -> float | None:
    """The gate `best` ships: of the thresholds (x1/2 fill), the one with the fewest network runs over the pairs
    (``held_out`` left out) whose mean bad-3 there is at most `BAD3_TARGET` above the x1 tiles' (issue 19's
    margin against today's `best`); ties: the higher threshold. None: no threshold is within the margin."""
    ok = []
    for t, by_pair in _gate_deltas(gates, plan).items():
        kept = [v for pair, v in by_pair.items() if pair != held_out]
        if kept and np.mean([d for d, _ in kept]) <= BAD3_TARGET:
            ok.append((sum(n for _, n in kept), -t))
    return -min(ok)[1] if ok else None


def gate_folds(gates: list[GateRow], plan: list[PlanRow]) -> list[dict]:
    """`gate_choice` with each real pair held out in turn, and the chosen gate's bad-3 change on that pair."""
    deltas = _gate_deltas(gates, plan)
    pairs = list(dict.fromkeys(p for by_pair in deltas.values() for p in by_pair))
    out = []
    for pair in pairs:
        t = gate_choice(gates, plan, held_out=pair)
        delta = None if t is None else deltas[t][pair][0]
        out.append({"held_out": pair, "gate": t, "held_out_bad3_delta": delta})
    return out


def int8_summary(int8: list[Int8Row], tiles: list[TileRow]) -> dict:
    """The quantised network's mean bad-3 change on the real pairs and its time per tile against the shipped."""
    q = next(t for t in tiles if "int8" in t.variant)
    return {
        "bad3_float": _mean(r.bad3_float for r in int8),
        "bad3_int8": _mean(r.bad3_int8 for r in int8),
        "bad3_delta": _mean(r.bad3_int8 - r.bad3_float for r in int8),
        "x_shipped_per_tile": q.x_shipped,
    }


# report


FOVEA_NAMES = {"sgbm-3way": "SGBM 3-way", "bm": "BM"}


def markdown(p: dict) -> str:
    from hawkstereo.report import markdown_table

    fovea = p.get("best_fovea_matcher", "sgbm-3way")  # runs before 2026-12-18 did not record it
    plan_cols = ["pair", "width", "height", "max_disparity", "candidate", "tiles", "bad3", "density"]
    q = p["int8_summary"]
    lines = [
        "# `best` on any pair, and its cost (issue 19, items 2 and 3)",
        "",
        f"Generated by `hawkstereo bench presets --learned` ({p['environment'].get('date_utc', '')}, this 2-core "
        f"shared machine, 1-min load average {p['load_average'][0]:.1f} at the start and "
        f"{p['load_average'][1]:.1f} at the end, {p['seconds'] / 60:.1f} min); every number below is in "
        "docs/bench_presets_learned.json.",
        "",
        "## Tile plans: the bad-3 cost of each choice",
        "",
        "HITNet's 240x320 tiles at the pair's own resolution (`x1`), on a grid halved or quartered with the "
        "disparity scaled back up (`x1/2`, `x1/4`), the whole frame squeezed into one tile, and `best` (its "
        f"automatic plan: the finest grid where each further tile gives at least {p['min_step_px']} px of new "
        f"output, with the {FOVEA_NAMES.get(fovea, fovea)} deep fovea on far tiles). real: the GT "
        "pairs of ../shared/data with their "
        "calibrated ranges; wide: GT pairs resized x2 or x4 with their GT x2 or x4 (exact), the range 2-4x "
        "(x4 is the geometry of a full-size Middlebury 2014 pair, ndisp 280). bad-3 on each pair's own grid, "
        "invalid counted as bad; tiles = network runs (the cost; the time of one is measured below); "
        "an empty bad3 = refused.",
        "",
        markdown_table(p["plan_summary"], ["kind", "candidate", "pairs", "refused", "bad3", "tiles"]),
        "",
        markdown_table(p["plan_rows"], plan_cols),
        "",
    ]
    lines += [f"- {r['pair']}, {r['candidate']}: {r['note']}" for r in p["plan_rows"] if r["note"]] + [""]
    lines += [
        "## onnxruntime and INT8",
        "",
        f"One 240x320 tile per session variant, median of {p['repeats']} interleaved rounds; x_shipped: ratio to "
        "the shipped session; max_abs_diff_px: against its output. The network's input is fixed at "
        "[1,2,240,320] (its graph splits the batch axis and pads to constant shapes), so tiles cannot be "
        "batched into one run.",
        "",
        markdown_table(p["tile_rows"], ["variant", "ms_per_tile", "x_shipped", "max_abs_diff_px"]),
        "",
        f"INT8 dynamic quantisation (`quantize_dynamic`, {p['int8_size_mb']:.2f} MB against "
        f"{p['float_size_mb']:.2f} MB): mean bad-3 on the real pairs {q['bad3_int8']:.2f} against "
        f"{q['bad3_float']:.2f} (float tiles, automatic plan), {q['x_shipped_per_tile']:.2f}x the shipped "
        "session's time per tile.",
        "",
        markdown_table(p["int8_rows"], ["pair", "bad3_float", "bad3_int8", "mean_abs_diff_px"]),
        "",
        "## HITNet only where SGBM 3-way is unsure",
        "",
        "`hitnet-tiled --param gate=t` (`stereo.learned.gated_match`): unsure = invalid or below confidence "
        f"{p['unsure_confidence']:g} in SGBM 3-way; an x1 tile runs when more than t of its output pixels are "
        "unsure; elsewhere SGBM 3-way, and its unsure pixels from HITNet on the x1/2 grid (`x1/2 fill`: a "
        "640x400 frame is one such tile; shipped) or left as SGBM 3-way has them (`sgbm-3way fill`). "
        "tiles_run: network runs (x1/2 ones included) of the x1 plan's tiles. The real pairs:",
        "",
        markdown_table(p["gate_summary"], ["candidate", "bad3", "density", "tiles_run", "tiles"]),
        "",
        markdown_table(p["gate_rows"], ["pair", "candidate", "tiles_run", "tiles", "bad3", "density"]),
        "",
        *_md_gate(p),
        "## `best` per 640x400 frame, against issue 19's target",
        "",
        f"Median of {p['repeats']} interleaved rounds with native SGBM 3-way ({p['base_sgbm3way_ms']:.1f} ms) in "
        f"the same rounds. Target: at most {TIME_TARGET:g}x and at most +{BAD3_TARGET:g} bad-3 point (mean "
        "over the real pairs) against today's `best`; bad3_delta of a session option that leaves the "
        "disparity as it was is 0, of `gate t` the mean of `gate t + x1/2 fill` above against the x1 tiles'.",
        "",
        markdown_table(p["time_rows"], ["variant", "ms_640x400", "x_sgbm3way", "max_abs_diff_px"]),
        "",
        markdown_table(p["targets"], ["variant", "x_sgbm3way", "bad3_delta", "meets_target"]),
        "",
    ]
    return "\n".join(lines)


def _md_gate(p: dict) -> list[str]:
    """The gate `best` runs with, chosen by `gate_choice` on all real pairs and with each held out."""
    from hawkstereo.report import markdown_table

    rows = rows_of(p)
    chosen = gate_choice(rows["gates"], rows["plan"])
    folds = gate_folds(rows["gates"], rows["plan"])
    same = sum(f["gate"] == chosen for f in folds)
    held = [f["held_out_bad3_delta"] for f in folds if f["held_out_bad3_delta"] is not None]
    return [
        "### The gate `best` runs with, leave-one-out",
        "",
        "`bench.presets_learned.gate_choice`: of the thresholds with x1/2 fill, the one with the fewest network "
        f"runs whose mean bad-3 over the real pairs is at most {BAD3_TARGET:g} point above the x1 tiles' (the "
        f"issue's margin against today's `best`). On all {len(folds)} pairs: gate {chosen:g}; with each pair held "
        f"out ({same} of {len(folds)} folds choose the same), the held-out pair's bad-3 change "
        f"(mean {np.mean(held):+.2f}, worst {max(held):+.2f}):",
        "",
        markdown_table(folds, ["held_out", "gate", "held_out_bad3_delta"]),
        "",
    ]


def run(data: Path, out: Path, docs: Path | None, repeats: int = 3, progress=None, smoke: bool = False) -> str:
    """The three parts (module docstring); ``smoke``: Teddy only, no wide pairs (a test of the benchmark)."""
    import os

    from hawkstereo.report import environment, write_results
    from hawkstereo.stereo.learned import GATE_CONFIDENCE, MIN_STEP, default_hitnet_path

    load = os.getloadavg()
    started = time.time()

    def say(what):
        if progress:
            progress(f"{what}: {time.time() - started:.0f} s")

    pairs = all_pairs(data)
    if smoke:
        pairs = [x for x in pairs if x[1].name == "Teddy-2003"]
    real = [(p, c) for k, p, c in pairs if k == "real"]
    plan = []
    q = int8_model(out)
    with one_run_per_window():
        for kind, pair, calib in pairs:
            plan += plan_rows(kind, pair, calib)
            say(f"plans {pair.name}")
        gates = gate_rows(real)
        say("gates")
        int8 = int8_rows(real, q)
        say("int8")
    tiles = tile_rows(repeats if smoke else max(repeats, 5), q)
    frames, base = time_rows(repeats)
    say("timing")
    payload = {
        "environment": environment(),
        "load_average": [load[0], os.getloadavg()[0]],
        "repeats": repeats,
        "min_step_px": MIN_STEP,
        "best_fovea_matcher": PRESETS["best"]["fovea_matcher"],
        "unsure_confidence": GATE_CONFIDENCE,
        "plan_rows": [asdict(r) for r in plan],
        "plan_summary": plan_summary(plan),
        "gate_rows": [asdict(r) for r in gates],
        "gate_summary": gate_summary(gates),
        "int8_rows": [asdict(r) for r in int8],
        "int8_summary": int8_summary(int8, tiles),
        "float_size_mb": default_hitnet_path().stat().st_size / 1e6,
        "int8_size_mb": q.stat().st_size / 1e6,
        "tile_rows": [asdict(r) for r in tiles],
        "time_rows": [asdict(r) for r in frames],
        "base_sgbm3way_ms": base,
        "targets": targets(frames, gates, plan),
        "seconds": time.time() - started,
    }
    md = markdown(payload)
    write_results(out, "bench_presets_learned", payload, md)
    if docs:
        Path(docs).write_text(md)
    return md


def rows_of(p: dict) -> dict:
    """The committed payload's rows as the dataclasses (for rerunning the summaries on them)."""
    return {
        "plan": [PlanRow(**r) for r in p["plan_rows"]],
        "gates": [GateRow(**r) for r in p["gate_rows"]],
        "int8": [Int8Row(**r) for r in p["int8_rows"]],
        "tiles": [TileRow(**r) for r in p["tile_rows"]],
        "time": [TimeRow(**r) for r in p["time_rows"]],
    }
