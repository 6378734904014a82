//! Helpers shared by the integration test modules: the repository root and per-test temporary
//! directories.

use std::path::PathBuf;

/// The repository root (where `Cargo.toml`, `config/` and `docs/` are).
pub(crate) fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A fresh directory under the system temp dir, unique per test tag and per process.
pub(crate) fn temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cellguard-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("create temp dir");
    dir
}
