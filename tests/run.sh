#!/usr/bin/env bash
# The project's test command (README). Installs what the tests need when it is missing, so it
# works on a fresh machine, then runs every test. Safe to run again: each step checks first.
set -euo pipefail
cd "$(dirname "$0")/.."

bash tests/install-deps.sh

cargo test --locked
