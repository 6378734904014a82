#!/usr/bin/env bash
# Fuzz suite (docs/reliability.md): builds the libFuzzer targets on the stable toolchain,
# replays every committed corpus input (a regression test of past findings and of the
# coverage reached), then fuzzes each target briefly from its corpus. CI budget: 5 minutes on
# 2 cores including the build; CELLGUARD_FUZZ_SMOKE_S sets the seconds per target (default 6).
set -euo pipefail
cd "$(dirname "$0")/../.."
start=$(date +%s)
bash tests/fuzz/fuzz.sh build
echo "fuzz build: $(($(date +%s) - start)) s"
bash tests/fuzz/fuzz.sh replay
bash tests/fuzz/fuzz.sh smoke "${CELLGUARD_FUZZ_SMOKE_S:-6}"
echo "fuzz suite: $(($(date +%s) - start)) s"
