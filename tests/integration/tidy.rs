//! Tidy checks (rust-analyzer style): every source file has module docs, the pure layers touch
//! no sockets, files, clocks, threads or hash maps, and no test is ignored or expected to panic.

use std::fs;
use std::path::{Path, PathBuf};

use crate::util::root;

/// Layers that must stay pure (sans-IO, deterministic).
const PURE_DIRS: &[&str] = &[
    "src/core",
    "src/protocol",
    "src/kinematics",
    "src/geometry",
    "src/perception",
];

/// Tokens that betray I/O, clocks, threads or nondeterministic iteration.
const FORBIDDEN_IN_PURE: &[&str] = &[
    "tokio",
    "std::net",
    "std::fs",
    "std::thread",
    "Instant::now",
    "SystemTime",
    "HashMap",
    "HashSet",
    "spawn(",
    "rand::",
];

fn rust_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = fs::read_dir(&d) else {
            continue;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "rs") {
                out.push(path);
            }
        }
    }
    out.sort();
    out
}

#[test]
fn every_source_file_has_module_docs() {
    let mut missing = Vec::new();
    for file in rust_files(&root().join("src")) {
        let text = fs::read_to_string(&file).unwrap_or_default();
        if !text.trim_start().starts_with("//!") {
            missing.push(file.display().to_string());
        }
    }
    assert!(
        missing.is_empty(),
        "files without a `//!` module doc:\n{}",
        missing.join("\n")
    );
}

#[test]
fn pure_layers_use_no_io_clocks_threads_or_hash_maps() {
    let mut offenses = Vec::new();
    for dir in PURE_DIRS {
        for file in rust_files(&root().join(dir)) {
            let text = fs::read_to_string(&file).unwrap_or_default();
            for (n, line) in text.lines().enumerate() {
                let code = line.split("//").next().unwrap_or("");
                for token in FORBIDDEN_IN_PURE {
                    if code.contains(token) {
                        offenses.push(format!(
                            "{}:{}: `{}` in a pure layer",
                            file.display(),
                            n + 1,
                            token
                        ));
                    }
                }
            }
        }
    }
    assert!(
        offenses.is_empty(),
        "purity violations:\n{}",
        offenses.join("\n")
    );
}

#[test]
fn no_ignored_or_should_panic_tests() {
    let mut offenses = Vec::new();
    let mut files = rust_files(&root().join("src"));
    files.extend(rust_files(&root().join("tests")));
    let ignore = ["#[", "ignore]"].concat();
    let should_panic = ["#[", "should_panic"].concat();
    for file in files {
        let text = fs::read_to_string(&file).unwrap_or_default();
        for (n, line) in text.lines().enumerate() {
            if line.contains(&ignore) || line.contains(&should_panic) {
                offenses.push(format!("{}:{}", file.display(), n + 1));
            }
        }
    }
    assert!(
        offenses.is_empty(),
        "ignored or should_panic tests:\n{}",
        offenses.join("\n")
    );
}

#[test]
fn tidy_detects_a_violation() {
    // The checks above must be able to fail: run the purity scan on a synthetic line.
    let line = "let now = std::time::Instant::now();";
    assert!(FORBIDDEN_IN_PURE.iter().any(|t| line.contains(t)));
}
