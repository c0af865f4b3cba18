"""Benchmarks: one module per table, each writing JSON, markdown and a PNG."""
