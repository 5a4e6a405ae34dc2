#!/usr/bin/env bash
# Non-editable install check: build the wheel, install it (no deps) into a fresh venv
# that reuses an existing environment's packages, and run `python -m torchrl_dr.run
# experiment=smoke` from a directory outside the repository. Offline; about 2-3 minutes on 2 cores
# (the smoke pipeline itself). The fast part of this check runs in the test suite
# (tests/test_packaging.py).
#
# Usage: bash scripts/check_wheel_install.sh [PYTHON]   (default: .venv/bin/python, else python3)
set -euo pipefail
REPO="$(cd "$(dirname "$0")/.." && pwd)"
PY="${1:-$REPO/.venv/bin/python}"
[ -x "$PY" ] || PY="$(command -v python3)"
SITE="$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
WORK="$(mktemp -d)"
trap 'rm -rf "$WORK"' EXIT
# build from a copy of the sources (setuptools writes build/ and *.egg-info next to them)
mkdir -p "$WORK/src"
cp "$REPO/pyproject.toml" "$REPO/README.md" "$WORK/src/"
cp -r "$REPO/torchrl_dr" "$WORK/src/torchrl_dr"   # torchrl_dr/conf: a link to ../conf, copied as a link
cp -r "$REPO/conf" "$WORK/src/conf"               # the hydra groups, shipped as torchrl_dr.conf
cp -r "$REPO/hydra_plugins" "$WORK/src/hydra_plugins"
find "$WORK/src" -name __pycache__ -prune -exec rm -rf {} +
"$PY" -m pip wheel -q --no-deps --no-build-isolation -w "$WORK/dist" "$WORK/src"
"$PY" -m venv --without-pip "$WORK/venv"
VSITE="$("$WORK/venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
# reuse the dependencies (a path entry: the editable torchrl_dr finder of $SITE is not loaded)
echo "$SITE" > "$VSITE/_reuse_deps.pth"
"$PY" -m pip install -q --no-deps --target "$VSITE" "$WORK"/dist/*.whl
cd "$WORK"
"$WORK/venv/bin/python" -c 'import torchrl_dr, sys; assert "site-packages" in torchrl_dr.__file__, torchrl_dr.__file__; print("installed:", torchrl_dr.__file__)'
OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}" "$WORK/venv/bin/python" -m torchrl_dr.run experiment=smoke hydra.run.dir="$WORK/run"
test -s "$WORK/run/results.csv"
echo "OK: non-editable install ran experiment=smoke ($(($(wc -l < "$WORK/run/results.csv") - 1)) result rows)"
