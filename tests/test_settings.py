"""One settings object, one options module, one summary layout, and a house without circles."""

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

from hawkstereo.cli import main
from hawkstereo.errors import HawkStereoError
from hawkstereo.options import parse_frames
from hawkstereo.presets import PRESETS
from hawkstereo.settings import PipelineSettings
from test_batch import folder_sequence

SRC = Path(__file__).resolve().parents[1] / "src"


def strict_json(path):
    """The file as a strict JSON parser (JavaScript's, jq) reads it: NaN or Infinity is an error."""

    def refuse(constant):
        raise ValueError(f"{path} holds {constant}, which strict JSON parsers reject")

    return json.loads(Path(path).read_text(), parse_constant=refuse)


def test_settings_resolve_the_preset_and_refuse_bad_values_at_once():
    record = PipelineSettings(matcher="bm").record()
    assert record["preset"] == "hawk" and record["matcher"] == "bm"
    assert record["enhance"] == PRESETS["hawk"]["enhance"]  # the preset fills what was not given
    assert PipelineSettings(preset=None).stages["matcher"] == "sgbm"  # no preset: the plain stages
    for bad, needle in (
        ({"preset": "nope"}, "unknown preset"),
        ({"postprocess": "blur"}, "blur"),
        ({"min_depth_m": 5.0, "max_depth_m": 2.0}, "--min-depth 5 must be below --max-depth 2"),
        ({"max_megapixels": float("inf")}, "--max-megapixels"),
        ({"max_sigma": "-3%"}, "--max-sigma"),
        ({"matcher_params": {"block_size": float("nan")}}, "block_size"),
    ):
        with pytest.raises(HawkStereoError, match=needle):
            PipelineSettings(**bad)


def test_settings_give_the_pipeline_keywords_and_the_output_limits():
    settings = PipelineSettings(preset="fast", max_depth_m=9.0, max_sigma="5%", postprocess="median")
    kwargs = settings.pipeline_kwargs()
    assert kwargs["preset"] == "fast" and kwargs["postprocess"] == "median" and kwargs["check_rectification"]
    assert settings.pipeline_kwargs(check_rectification=False)["check_rectification"] is False
    assert settings.output_limits() == {"max_depth_m": 9.0, "min_depth_m": None, "max_sigma": (0.05, True)}


@pytest.mark.parametrize(
    "text, expected",
    [
        ("0:4", slice(0, 4)),
        ("2:10:3", slice(2, 10, 3)),
        (":5", slice(None, 5)),
        ("7", slice(7, 8)),
        ("-1", slice(-1, None)),
    ],
)
def test_one_frame_slice_syntax(text, expected):
    assert parse_frames(text) == expected


@pytest.mark.parametrize("text", ["0:4:0", "0:4:-1", "a:b", "1:2:3:4", ""])
def test_bad_frame_slices_are_refused(text):
    if not text:
        assert parse_frames(text) is None  # no --frames: every frame
        return
    with pytest.raises(HawkStereoError, match="--frames"):
        parse_frames(text)


def test_batch_and_map_refuse_a_zero_step_in_one_line(tmp_path, capsys):
    src = folder_sequence(tmp_path / "seq", n=2)
    for command in (["batch", str(src), "--out", str(tmp_path / "b")], ["map", str(src), "--out", str(tmp_path / "m")]):
        assert main([*command, "--frames", "0:4:0"]) == 2
        err = capsys.readouterr().err
        assert "STEP must be a positive integer" in err and "internal error" not in err


def test_depth_and_batch_write_one_summary_layout(tmp_path):
    src = folder_sequence(tmp_path / "seq", n=1)
    stages = ["--enhance", "none", "--upscale", "none", "--matcher", "bm", "--postprocess", "median"]
    assert main(["batch", str(src), "--out", str(tmp_path / "b"), *stages, "--min-depth", "0.5"]) == 0
    frame = strict_json(tmp_path / "b" / "frames" / "000000" / "frame.json")
    left, right = sorted((src / "left").iterdir())[0], sorted((src / "right").iterdir())[0]
    assert main(["depth", str(left), str(right), "--calib", str(src / "calib.txt"), "--out", str(tmp_path / "d")]) == 0
    summary = strict_json(tmp_path / "d" / "summary.json")
    assert set(frame) - {"index", "t_ns"} == set(summary)
    assert frame["settings"]["postprocess"] == "median" and frame["settings"]["min_depth_m"] == 0.5
    assert frame["pipeline"]["postprocess"] == "median"  # what ran is what was asked
    # the calibration the batch used is recorded, with its format, in both
    for record in (frame, summary):
        assert record["calibration"]["file"] == str(src / "calib.txt")
        assert record["calibration"]["format"] == "middlebury"
    batch = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert batch["calibration"]["file"] == str(src / "calib.txt") and batch["settings"] == frame["settings"]


def test_map_json_records_what_ran(tmp_path):
    from test_map import plane_sequence

    seq_dir = tmp_path / "seq"
    plane_sequence(seq_dir)
    assert main(["map", str(seq_dir), "--out", str(tmp_path / "m"), "--preset", "fast", "--no-progress"]) == 0
    config = strict_json(tmp_path / "m" / "map.json")["config"]
    assert config["settings"]["matcher"] == PRESETS["fast"]["matcher"]  # stages resolved, not null
    assert config["calibration"]["format"] == "middlebury" and config["map"]["poses"] in ("gt", "imu", "icp")


def test_importing_the_library_does_not_load_the_cli():
    code = (
        "import sys, hawkstereo.batch, hawkstereo.mapping.cli, hawkstereo.mapping.build; "
        "print('hawkstereo.cli' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def _import_graph() -> dict[str, set[str]]:
    """Every hawkstereo module -> the hawkstereo modules it imports, at the top or inside a function."""
    modules = {}
    for path in (SRC / "hawkstereo").rglob("*.py"):
        name = ".".join(path.relative_to(SRC).with_suffix("").parts).removesuffix(".__init__")
        modules[name] = path

    def owner(name):
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph = {}
    for name, path in modules.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("hawkstereo"):
                deps |= {owner(f"{node.module}.{alias.name}") for alias in node.names}
            elif isinstance(node, ast.Import):
                deps |= {owner(alias.name) for alias in node.names if alias.name.startswith("hawkstereo")}
        graph[name] = deps - {None, name}
    return graph


def _cycles(graph):
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                on.discard(w)
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in list(graph):
        if v not in index:
            visit(v)
    return found


def test_the_house_has_no_circle():
    assert _cycles(_import_graph()) == []


# Rooms top to bottom (docs/architecture.md); a module may import its own room and the rooms below.
ROOMS = (
    ("command", ("hawkstereo.cli", "hawkstereo.__main__")),
    ("made and measured", ("hawkstereo.bench", "hawkstereo.synth")),
    ("recordings and maps", ("hawkstereo.mapping", "hawkstereo.batch", "hawkstereo.sequences", "hawkstereo.calibrate")),
    (
        "results",
        (
            "hawkstereo.geometry",
            "hawkstereo.outputs",
            "hawkstereo.metrics",
            "hawkstereo.datasets",
            "hawkstereo.evaluation",
        ),
    ),
)


def _room(module: str) -> int:
    for rank, (_, prefixes) in enumerate(ROOMS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return rank
    return len(ROOMS)  # one pair's stages and the foundation


def test_no_module_imports_a_room_above_its_own():
    upward = [
        f"{module} -> {dep}"
        for module, deps in _import_graph().items()
        for dep in deps
        if _room(dep) < _room(module) and dep != "hawkstereo"
    ]
    assert upward == []


def test_json_outputs_are_strict(tmp_path):
    import numpy as np

    from hawkstereo.imageio import write_json

    write_json(tmp_path / "a.json", {"nan": float("nan"), "inf": [np.float32("inf"), np.int64(3)], "ok": 1.5})
    assert strict_json(tmp_path / "a.json") == {"nan": None, "inf": [None, 3], "ok": 1.5}
