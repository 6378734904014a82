//! Wiring of the daemon: channels, tasks, supervision and shutdown order (the only file that knows every task); also the `demo` command.

use crate::cli::{DemoArgs, Outcome, RunArgs};

/// `cellguard run`.
pub fn run_daemon(_args: &RunArgs) -> anyhow::Result<Outcome> {
    not_built("cellguard run")
}

/// `cellguard demo`.
pub fn run_demo(_args: &DemoArgs) -> anyhow::Result<Outcome> {
    not_built("cellguard demo")
}

fn not_built(what: &str) -> anyhow::Result<crate::cli::Outcome> {
    anyhow::bail!("{what} is not built yet")
}

/// How long the shutdown may take once requested (final stop written, recordings flushed);
/// `TimeoutStopSec` in the unit is larger.
pub const SHUTDOWN_GRACE: std::time::Duration = std::time::Duration::from_secs(5);
