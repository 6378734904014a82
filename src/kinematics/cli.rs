//! `cellguard kin fk` and `cellguard kin ik`: JSON output exactly as the product spec §2 prints it.

use crate::cli::{KinFkArgs, KinIkArgs, Outcome};

/// `cellguard kin fk`.
pub fn fk(_args: &KinFkArgs) -> anyhow::Result<Outcome> {
    not_built("cellguard kin fk")
}

/// `cellguard kin ik`.
pub fn ik(_args: &KinIkArgs) -> anyhow::Result<Outcome> {
    not_built("cellguard kin ik")
}

fn not_built(what: &str) -> anyhow::Result<crate::cli::Outcome> {
    anyhow::bail!("{what} is not built yet")
}
