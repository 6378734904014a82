#!/usr/bin/env bash
# python-urx interop test environment (tests/interop/test_urx.py, run by tests/suites.d/35-urx.sh):
# a virtual environment in target/urx-venv with PyPI `urx` 0.11.0 (the release on PyPI),
# `math3d` and pytest. math3d is pinned to 4.0.0: the 3.x releases import
# `collections.Iterable`, which Python 3.10 removed, so urx cannot even build a pose with them;
# with 4.0.0 everything the test uses works except `urx.Robot.getl()` (it calls
# `PoseVector.tolist()`, gone in 4.0), which the test reads through `URRobot.getl` instead.
set -euo pipefail
cd "$(dirname "$0")/../.."

venv=target/urx-venv
if ! python3 -c 'import venv, ensurepip' >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ]; then
    echo "installing Debian packages: python3-venv"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends python3-venv >/dev/null
  else
    echo "missing Debian package (run as root or install by hand): python3-venv" >&2
    exit 1
  fi
fi

if [ -x "$venv/bin/python" ] && "$venv/bin/python" -c 'import urx, math3d, pytest' >/dev/null 2>&1; then
  exit 0
fi
echo "installing the python-urx test environment in $venv"
mkdir -p target
python3 -m venv "$venv"
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check urx==0.11.0 math3d==4.0.0 pytest
