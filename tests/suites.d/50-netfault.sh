#!/usr/bin/env bash
# Network fault matrix (docs/reliability.md): the daemon, sim-robot and two sim-cameras in
# network namespaces, faults from nftables, tc tbf and the userspace proxy. Needs root; where
# namespaces cannot be created it fails (it never skips). CI runs the short form (budget 4
# minutes); the long form is `python3 tests/netfault/matrix.py --long`.
set -euo pipefail
cd "$(dirname "$0")/../.."
# `cargo test` built the binary this uses.
exec python3 tests/netfault/matrix.py --bin target/debug/cellguard
