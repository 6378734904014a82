//! Prometheus metrics: one registry with typed handles, no global state (names: product spec §7).
