"""Benchmarks, one module per table, each a ``hawkstereo bench NAME`` command (listed in benchmarks/README.md).

Each is laid out as cases -> run -> summary -> report: rows are frozen dataclasses, the summaries are
pure functions of them (tested on hand-written rows in tests/test_bench_tables.py), and the report
writes JSON + markdown (and PNG plots where the benchmark has them) under ``--out``.
"""

from pathlib import Path

import click


def data_option(what: str, dest: str = "data"):
    """``--data``: the shared data folder (default ../shared/data, never copied into the repository)."""
    return click.option(
        "--data", dest, type=click.Path(path_type=Path), default=Path("../shared/data"), show_default=True, help=what
    )


def synthetic_option():
    """``--synthetic``: a folder of `hawkstereo synth orchard` renders, the second set of pairs (none by default)."""
    return click.option(
        "--synthetic",
        type=click.Path(path_type=Path),
        default=None,
        help="folder of `hawkstereo synth orchard` renders (as bench presets --synthetic)",
    )


def out_option(name: str, help: str | None = None, dest: str = "out"):
    """``--out``: the benchmark's output folder, ``out/NAME`` by default (not committed)."""
    return click.option(
        "--out",
        dest,
        type=click.Path(file_okay=False, path_type=Path),
        default=Path("out") / name,
        show_default=True,
        help=help,
    )


def docs_option(default: str, help: str = "also write the markdown here"):
    """``--docs``: where the committed copy goes: a markdown file (``docs/NAME.md``) or a folder (``docs``)."""
    kind = {"dir_okay": False} if Path(default).suffix else {"file_okay": False}
    path_type = click.Path(path_type=Path, **kind)
    return click.option("--docs", type=path_type, default=Path(default), show_default=True, help=help)


def write_page(out_dir: Path, stem: str, payload: dict, markdown: str) -> None:
    """A benchmark's ``stem.json`` and ``stem.md`` under ``out_dir`` (`report.write_results`), and one line saying
    where."""
    from hawkstereo.report import write_results

    write_results(out_dir, stem, payload, markdown)
    click.echo(f"wrote {out_dir}/{stem}.json and .md")


def publish(out_dir: Path, docs: Path, stem: str, page: str, payload: dict, markdown: str) -> None:
    """``stem.json`` and ``stem.md`` under ``out_dir`` (`report.write_results`), and the committed copies:
    ``docs/stem.json`` and ``docs/page``."""
    from hawkstereo.imageio import atomic_write_text
    from hawkstereo.report import write_results

    json_path, _ = write_results(out_dir, stem, payload, markdown)
    docs.mkdir(parents=True, exist_ok=True)
    atomic_write_text(docs / f"{stem}.json", json_path.read_text())
    atomic_write_text(docs / page, markdown)


def table_page(title: str, intro: str, rows: list[dict], columns: dict[str, str]) -> str:
    """A benchmark's page: its title, a paragraph, and one table of its rows (``columns``: key -> header)."""
    from hawkstereo.report import markdown_table

    return f"# {title}\n\n{intro}\n\n" + markdown_table(rows, list(columns), list(columns.values()), digits=3)
