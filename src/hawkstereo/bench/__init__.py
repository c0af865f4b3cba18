"""Benchmarks, one module per table, each a ``hawkstereo bench NAME`` command (listed in benchmarks/README.md).

Each is laid out as cases -> run -> summary -> report: rows are frozen dataclasses, the summaries are
pure functions of them (tested on hand-written rows in tests/test_bench_tables.py), and the report
writes JSON + markdown (and PNG plots where the benchmark has them) under ``--out``.
"""
