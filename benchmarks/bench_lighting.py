"""Thin wrapper: ``python benchmarks/bench_lighting.py [--quick] [--data ../shared/data] [--out out/bench_lighting]``.

Same as ``hawkstereo bench lighting``; see ``hawkstereo.bench.lighting``.
"""

from hawkstereo.bench.lighting import bench_lighting_command

if __name__ == "__main__":
    bench_lighting_command()
