"""SR benchmark (same as ``hawkstereo bench sr``): python benchmarks/bench_sr.py [--data ..] [--out ..]."""

import sys

from hawkstereo.errors import HawkStereoError
from hawkstereo.bench.sr import bench_sr_command

if __name__ == "__main__":
    try:
        bench_sr_command(standalone_mode=True)
    except HawkStereoError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
