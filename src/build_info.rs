//! What this binary is: crate version, git commit and the config format it reads.
//!
//! One place for `cellguard --version`, `cellguard_build_info` and `check-config`'s version
//! checks, so the three can never disagree. The commit comes from `build.rs` (git when the
//! source is a checkout, `CELLGUARD_GIT_COMMIT` or `unknown` otherwise).

/// The crate version (`Cargo.toml`).
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// The git commit the binary was built from (12 hex digits, `-dirty` when tracked files had
/// uncommitted changes), or `unknown` for a build outside a checkout.
pub const GIT_COMMIT: &str = env!("CELLGUARD_GIT_COMMIT");

/// The newest `config_version` this binary reads (`CHANGELOG.md`, "Config changes").
pub const CONFIG_VERSION: u32 = 1;

/// Which release introduced each config format version, oldest first.
pub const CONFIG_VERSIONS: &[(u32, &str)] = &[(1, "0.2.0")];

/// Config keys (dotted paths, a section name for a whole section) that appeared after config
/// format 1, with the format version that introduced them. `check-config` names that version
/// when a file that declares an older `config_version` uses one. Format 1 is the baseline:
/// every key of 0.2.0 belongs to it.
pub const KEYS_INTRODUCED: &[(&str, u32)] = &[];

/// The `--version` text: `0.2.0 (commit 1a2b3c4d5e6f, config_version 1)`. A `concat!` so clap
/// can take it as a `&'static str`; a test keeps the config version in step.
pub const VERSION_LINE: &str = concat!(
    env!("CARGO_PKG_VERSION"),
    " (commit ",
    env!("CELLGUARD_GIT_COMMIT"),
    ", config_version 1)"
);

/// The release that introduced config format `version`, when this binary knows it.
pub fn release_of_config_version(version: u32) -> Option<&'static str> {
    CONFIG_VERSIONS
        .iter()
        .find(|(v, _)| *v == version)
        .map(|(_, release)| *release)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_newest_config_version_has_a_release() {
        assert_eq!(
            CONFIG_VERSIONS.last().map(|(v, _)| *v),
            Some(CONFIG_VERSION)
        );
        assert_eq!(release_of_config_version(CONFIG_VERSION), Some(VERSION));
        assert!(
            KEYS_INTRODUCED
                .iter()
                .all(|(_, v)| *v != 1 && release_of_config_version(*v).is_some())
        );
    }

    #[test]
    fn the_version_line_names_version_commit_and_config_format() {
        let line = VERSION_LINE;
        assert!(line.starts_with(VERSION), "{line}");
        assert!(line.contains(&format!("(commit {GIT_COMMIT},")), "{line}");
        assert!(
            line.ends_with(&format!(", config_version {CONFIG_VERSION})")),
            "{line}"
        );
        assert!(!GIT_COMMIT.is_empty());
    }
}
