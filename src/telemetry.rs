//! Tracing setup: human-readable on a terminal, journald-friendly under systemd.
