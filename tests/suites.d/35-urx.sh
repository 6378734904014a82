#!/usr/bin/env bash
# python-urx 0.11 (PyPI `urx`) against `cellguard sim-robot` at 3.1, 3.4 and 5.11: it reads joints
# and cartesian info from the secondary port and runs movej (tests/interop/test_urx.py).
# Environment: tests/deps.d/urx.sh. urx always connects to port 30002, so the simulators use
# the standard ports on their own loopback address (127.0.0.13), away from anything on 127.0.0.1.
set -euo pipefail
cd "$(dirname "$0")/../.."

py="$PWD/target/urx-venv/bin/python"
[ -x "$py" ] || bash tests/deps.d/urx.sh
# The test needs the daemon binary; cargo test has built it already.
[ -x target/debug/cellguard ] || cargo build --locked --quiet
export CELLGUARD_BIN="$PWD/target/debug/cellguard"
# urx 0.11 calls the deprecated Condition.notifyAll() on every package.
"$py" -m pytest -q -p no:cacheprovider -W "ignore:notifyAll:DeprecationWarning" tests/interop/test_urx.py
