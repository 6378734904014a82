//! Configuration: `RawConfig` (serde, deny_unknown_fields) validated into `Config`, every problem reported with its key path.

use crate::cli::{CheckConfigArgs, Outcome};

/// One problem found while validating a config, with the TOML key path it concerns.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigProblem {
    /// Dotted key path, e.g. `cameras[0].timeout_ms`.
    pub key_path: String,
    /// Lowercase description of what is wrong.
    pub message: String,
}

/// `cellguard check-config`.
pub fn run_check_cli(_args: &CheckConfigArgs) -> anyhow::Result<Outcome> {
    not_built("cellguard check-config")
}

fn not_built(what: &str) -> anyhow::Result<crate::cli::Outcome> {
    anyhow::bail!("{what} is not built yet")
}
