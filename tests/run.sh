#!/usr/bin/env bash
# The project's test command (README). Installs what the tests need when it is missing, so it
# works on a fresh machine, then runs every test: the cargo tests, then each suite in
# tests/suites.d (bridges, packaging, monitoring, fault matrix...) in name order. Safe to run
# again: each step checks first.
set -euo pipefail
cd "$(dirname "$0")/.."

bash tests/install-deps.sh

cargo test --locked

for suite in tests/suites.d/*.sh; do
  [ -e "$suite" ] || continue
  echo "== suite ${suite##*/}"
  bash "$suite"
done
