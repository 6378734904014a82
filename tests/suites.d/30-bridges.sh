#!/usr/bin/env bash
# The camera bridges (bridges/): their pytest suite (mappings on fixtures, the sender over
# loopback, bad input), then each bridge's fixture stream into `cellguard run` with the
# simulated robot (tests/bridges_e2e.py). Environment: tests/deps.d/bridges.sh.
set -euo pipefail
cd "$(dirname "$0")/../.."

py="$PWD/target/bridges-venv/bin/python"
[ -x "$py" ] || bash tests/deps.d/bridges.sh
# The end-to-end tests need the daemon binary; cargo test has built it already.
[ -x target/debug/cellguard ] || cargo build --locked --quiet
export CELLGUARD_BIN="$PWD/target/debug/cellguard"
cd bridges
"$py" -m pytest -q -p no:cacheprovider tests
