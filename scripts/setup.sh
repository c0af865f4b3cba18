#!/usr/bin/env bash
# Set up hawkstereo in ./.venv on a fresh Debian machine (Python >= 3.10).
#   bash scripts/setup.sh          runtime only (CLI, demo, inference)
#   bash scripts/setup.sh dev      + training (torch CPU), Mitsuba, test tools
set -euo pipefail
cd "$(dirname "$0")/.."
# Open3D's wheel links libusb; a fresh machine lacks it.
if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0; then
  if [ "$(id -u)" = 0 ]; then apt-get update -qq && apt-get install -y -qq libusb-1.0-0 >/dev/null
  else sudo apt-get update -qq && sudo apt-get install -y -qq libusb-1.0-0 >/dev/null; fi
fi
[ -x .venv/bin/python ] || python3 -m venv .venv
. .venv/bin/activate
python -m pip install -q --upgrade pip >/dev/null
if [ "${1:-}" = dev ]; then
  # The CPU build first: a plain `torch` requirement would pull a multi-GB CUDA build.
  python -m pip install -q torch==2.13.0
  python -m pip install -q -e ".[train,synth,test]"
else
  python -m pip install -q -e .
fi
