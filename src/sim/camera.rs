//! Simulated cameras playing scenario files in the sensor protocol (`cellguard sim-camera`).

use crate::cli::{Outcome, SimCameraArgs};

/// `cellguard sim-camera`.
pub fn run_cli(_args: &SimCameraArgs) -> anyhow::Result<Outcome> {
    not_built("cellguard sim-camera")
}

fn not_built(what: &str) -> anyhow::Result<crate::cli::Outcome> {
    anyhow::bail!("{what} is not built yet")
}
