#!/bin/sh
# RUSTC_WRAPPER for the fuzz build: adds libFuzzer's coverage instrumentation (SanitizerCoverage
# through LLVM's sancov pass: 8-bit counters, PC table, comparison tracing) to cellguard and
# the fuzz targets, and to nothing else. Every flag here is a stable `-C` option, so this works
# on the stable toolchain. The dependencies build plainly: they are shared with `cargo test`'s
# own artifacts in target/debug (tests/fuzz/Cargo.toml), which must never be instrumented, and
# that sharing is what keeps the CI build short. The coverage map is our code's.
rustc="$1"
shift
crate=""
prev=""
for arg in "$@"; do
  [ "$prev" = "--crate-name" ] && crate="$arg"
  prev="$arg"
done
case "$crate" in
  cellguard | cellguard_fuzz | \
    fuzz_*)
    exec "$rustc" "$@" \
      -Cpasses=sancov-module \
      -Cllvm-args=-sanitizer-coverage-level=4 \
      -Cllvm-args=-sanitizer-coverage-inline-8bit-counters \
      -Cllvm-args=-sanitizer-coverage-pc-table \
      -Cllvm-args=-sanitizer-coverage-trace-compares \
      --cfg fuzzing
    ;;
  *) exec "$rustc" "$@" ;;
esac
