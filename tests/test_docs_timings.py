"""The timings and odometry figures quoted in README.md and docs/ are the committed benchmark JSON's numbers."""

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _payload(name: str) -> dict:
    return json.loads((ROOT / "docs" / f"{name}.json").read_text())


def test_batch_throughput_table_is_the_committed_run():
    from hawkstereo.bench.batch import COLUMNS
    from hawkstereo.report import markdown_table

    payload = _payload("bench_batch")
    table = markdown_table(payload["rows"], list(COLUMNS), list(COLUMNS.values()))
    doc = (ROOT / "docs" / "batch.md").read_text()
    assert table in doc
    load = payload["load_average"]
    assert f"1-min load average {load['before']} before / {load['after']} after" in doc


def test_pipeline_table_and_the_x2_cost_are_the_committed_run():
    from hawkstereo.bench.pipeline import COLUMNS
    from hawkstereo.report import markdown_table

    payload = _payload("bench_pipeline")
    rows = payload["rows"]
    assert markdown_table(rows, COLUMNS) in (ROOT / "docs" / "foundation.md").read_text()
    match = {(r["matcher"], r["upscale"]): r["match_ms"] for r in rows}
    sgbm, three_way = (match[(m, "bicubic")] / match[(m, "none")] for m in ("sgbm", "sgbm-3way"))
    for doc in ("README.md", "docs/foundation.md"):
        assert f"costs {sgbm:.1f}x the matching time" in " ".join((ROOT / doc).read_text().split()), doc
    assert f"({three_way:.1f}x for SGBM 3-way" in " ".join((ROOT / "docs" / "foundation.md").read_text().split())


def test_readme_odometry_headline_is_the_committed_run():
    rows = {r["source"]: r for r in _payload("bench_odometry")["rows"] if r["sequence"].startswith("Karlsruhe")}
    vo, base = rows["vo"], rows["frame-to-frame ORB+PnP (baseline)"]
    readme = " ".join((ROOT / "README.md").read_text().split())
    ate = f"ATE {vo['ate_m']:.3f} m ({vo['ate_pct']:.2f} % of the path)"
    assert f"drive of {vo['path_m']:.1f} m reaches {ate}" in readme
    assert f"ORB+PnP baseline on the same frames {base['ate_m']:.3f} m" in readme
