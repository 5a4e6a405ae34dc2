#!/usr/bin/env bash
# Install (if needed), check the import layers (import-linter, contracts in pyproject.toml) and
# run the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_venv.sh
# Two pytest-xdist workers of one torch thread each (a 2-core machine), a test file per worker so
# every module-scoped fixture is built once; TEST_WORKERS=0 runs the suite in one process.
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
.venv/bin/lint-imports --no-cache
exec .venv/bin/python -m pytest -q -n "${TEST_WORKERS:-2}" --dist loadfile "$@"
