# Sourced by the suites that need the release binary (monitoring, packaging): one
# `cargo build --release --locked` for all of them (a no-op after the first), timed.
# Sets CELLGUARD_RELEASE to the binary. For local iteration only, CELLGUARD_SUITE_BIN names an
# already built binary to use instead (the packaging suite ignores it: a package is release).
release_build() {
  if [ -n "${CELLGUARD_SUITE_BIN:-}" ] && [ "${1:-}" != "--package" ]; then
    CELLGUARD_RELEASE="$CELLGUARD_SUITE_BIN"
    export CELLGUARD_RELEASE
    echo "using CELLGUARD_SUITE_BIN=$CELLGUARD_RELEASE instead of a release build"
    return
  fi
  local start end
  start=$(date +%s)
  cargo build --release --locked --bin cellguard
  end=$(date +%s)
  echo "release build: $((end - start)) s"
  CELLGUARD_RELEASE="$PWD/target/release/cellguard"
  export CELLGUARD_RELEASE
}
