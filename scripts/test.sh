#!/usr/bin/env bash
# Set up (with the dev extras) and run the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh dev
. .venv/bin/activate
# Lint and format check first (configuration in pyproject.toml): seconds, and it fails before the long tests.
ruff check src tests
ruff format --check -q src tests
python -m pytest -q "$@"
