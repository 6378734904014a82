#!/usr/bin/env bash
# Builds and runs the libFuzzer targets on the stable toolchain (docs/reliability.md).
#
#   tests/fuzz/fuzz.sh build                 instrumented build of every target (target/debug)
#   tests/fuzz/fuzz.sh replay                every committed corpus input once (a regression run)
#   tests/fuzz/fuzz.sh smoke [SECONDS]       each target fuzzes SECONDS (default 10) from its corpus
#   tests/fuzz/fuzz.sh run TARGET [SECONDS] [RUNS]
#                                            the long run: until SECONDS (default 3600) or RUNS
#                                            executions (default: no count), whichever comes
#                                            first; new inputs kept in target/fuzz/work/TARGET,
#                                            final stats printed
#   tests/fuzz/fuzz.sh minimize TARGET       merges work/TARGET into a minimised corpus/TARGET
#                                            (named inputs, seed-* and regression-*, are kept)
#
# Findings (crash-*, oom-*, timeout-*, leak-*) are written to target/fuzz/artifacts/TARGET/;
# any of them makes the command fail. Limits: a run fails on an input taking over 10 s
# (a hang), a single allocation over 256 MiB or a resident set over 1.5 GiB (unbounded
# allocation).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
# The dependencies come from the main target directory's dev build (see Cargo.toml); fuzz
# outputs (work corpora, findings, logs) go to target/fuzz.
out="$root/target/fuzz"
mkdir -p "$out"
bin="$root/target/debug"
TARGETS=(sensor_lines depth_frames rtde_from_robot rtde_from_client primary realtime dashboard
  urscript config http)
LIMITS=(-timeout=10 -malloc_limit_mb=256 -rss_limit_mb=1536)

max_len() {
  case "$1" in
    config | urscript | http) echo 16384 ;;
    *) echo 8192 ;;
  esac
}

build() {
  # Not --locked: the lock is main's plus the fuzz-only crates, and cargo may have to follow
  # main (cellguard's own version, a new dependency) without anyone regenerating it; it only
  # changes what it must, so everything else stays on the versions `cargo test` built.
  (cd "$here" && RUSTC_WRAPPER="$here/rustc-sancov.sh" CARGO_TARGET_DIR="$root/target" \
    cargo build --bins --quiet)
}

# Runs one target; extra arguments go to libFuzzer.
fuzz() {
  local t="$1"
  shift
  mkdir -p "$out/artifacts/$t"
  "$bin/fuzz_$t" "${LIMITS[@]}" -max_len="$(max_len "$t")" \
    -artifact_prefix="$out/artifacts/$t/" "$@"
}

corpus() {
  mkdir -p "$here/corpus/$1"
  echo "$here/corpus/$1"
}

cmd="${1:-}"
case "$cmd" in
  build) build ;;
  replay)
    for t in "${TARGETS[@]}"; do
      n=$(find "$(corpus "$t")" -type f | wc -l)
      echo "replay $t: $n inputs"
      fuzz "$t" -runs=0 "$(corpus "$t")" 2>"$out/replay-$t.log" || {
        tail -40 "$out/replay-$t.log"
        exit 1
      }
    done
    ;;
  smoke)
    secs="${2:-10}"
    for t in "${TARGETS[@]}"; do
      scratch="$out/smoke/$t"
      rm -rf "$scratch" && mkdir -p "$scratch"
      fuzz "$t" -max_total_time="$secs" -print_final_stats=1 "$scratch" "$(corpus "$t")" \
        2>"$out/smoke-$t.log" || {
        tail -60 "$out/smoke-$t.log"
        exit 1
      }
      runs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$out/smoke-$t.log" | grep -o '[0-9]*$')
      cov=$(grep -o 'cov: [0-9]*' "$out/smoke-$t.log" | tail -1)
      echo "smoke $t: ${secs}s, $runs execs, $cov"
    done
    ;;
  run)
    t="${2:?target}"
    secs="${3:-3600}"
    runs="${4:--1}"
    mkdir -p "$out/work/$t"
    fuzz "$t" -max_total_time="$secs" -runs="$runs" -print_final_stats=1 "$out/work/$t" \
      "$(corpus "$t")"
    ;;
  minimize)
    t="${2:?target}"
    mkdir -p "$out/work/$t"
    rm -rf "$out/min/$t" && mkdir -p "$out/min/$t"
    fuzz "$t" -merge=1 "$out/min/$t" "$(corpus "$t")" "$out/work/$t"
    # Named inputs (seed-*, regression-*) stay under their names whatever the merge thinks of
    # them: a regression input must keep running in the replay even once other inputs cover
    # its edges. The merge may also have kept one under its content hash; that copy goes.
    find "$(corpus "$t")" -type f -name '*-*' | while read -r f; do
      cp "$f" "$out/min/$t/"
      rm -f "$out/min/$t/$(sha1sum "$f" | cut -d' ' -f1)"
    done
    rm -rf "$here/corpus/$t" && mv "$out/min/$t" "$here/corpus/$t"
    echo "corpus/$t: $(find "$here/corpus/$t" -type f | wc -l) inputs"
    ;;
  *)
    sed -n '2,16p' "$0"
    exit 2
    ;;
esac
