//! Flight recorder format (product spec §8) and replay of a recording through the pure core.

use crate::cli::{Outcome, ReplayArgs};

/// `cellguard replay`.
pub fn run_cli(_args: &ReplayArgs) -> anyhow::Result<Outcome> {
    not_built("cellguard replay")
}

fn not_built(what: &str) -> anyhow::Result<crate::cli::Outcome> {
    anyhow::bail!("{what} is not built yet")
}
