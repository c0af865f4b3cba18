"""Thin wrapper: ``python benchmarks/bench_ranging.py [--quick] [--out out/bench_ranging] [--cache .hawkstereo_cache]``.

Same as ``hawkstereo bench ranging``; see ``hawkstereo.bench.ranging`` and docs/ranging.md.
"""

from hawkstereo.bench.ranging import bench_ranging_command

if __name__ == "__main__":
    bench_ranging_command()
