#!/usr/bin/env bash
# cargo-deb for tests/suites.d/60-package.sh, from crates.io (a few minutes to compile on two
# cores; the time is printed so the CI budget stays visible). Skipped when already installed.
set -euo pipefail
if cargo deb --version >/dev/null 2>&1; then
  exit 0
fi
echo "installing cargo-deb from crates.io"
start=$(date +%s)
cargo install --locked cargo-deb
echo "cargo install cargo-deb: $(( $(date +%s) - start )) s"
