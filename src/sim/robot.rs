//! The simulated UR controller (`cellguard sim-robot`, product spec §3).

use crate::cli::{Outcome, SimRobotArgs};

/// `cellguard sim-robot`.
pub fn run_cli(_args: &SimRobotArgs) -> anyhow::Result<Outcome> {
    not_built("cellguard sim-robot")
}

fn not_built(what: &str) -> anyhow::Result<crate::cli::Outcome> {
    anyhow::bail!("{what} is not built yet")
}
