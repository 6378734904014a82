//! Build script: records the git commit the binary is built from, for `cellguard --version` and
//! `cellguard_build_info{git_commit}`.
//!
//! A release tarball or a crate package has no `.git`: then `CELLGUARD_GIT_COMMIT` (set by a
//! packager who knows the commit) is used, else the commit is `unknown`. The build never fails
//! for lack of git, because a missing label is better than a package that cannot be built.

use std::path::Path;
use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let output = Command::new("git").args(args).output().ok()?;
    if !output.status.success() {
        return None;
    }
    let text = String::from_utf8(output.stdout).ok()?;
    let text = text.trim();
    (!text.is_empty()).then(|| text.to_owned())
}

fn main() {
    println!("cargo:rerun-if-env-changed=CELLGUARD_GIT_COMMIT");
    let from_env = std::env::var("CELLGUARD_GIT_COMMIT")
        .ok()
        .filter(|v| !v.trim().is_empty());
    let commit = from_env.or_else(|| {
        // Rebuild when HEAD moves: HEAD itself (branch switch, detached commit) and the ref it
        // points at (a new commit on the branch), which live in different places in a worktree.
        for file in ["HEAD", "packed-refs"] {
            if let Some(path) = git(&["rev-parse", "--git-path", file]) {
                println!("cargo:rerun-if-changed={path}");
            }
        }
        if let Some(reference) = git(&["symbolic-ref", "-q", "HEAD"])
            && let Some(path) = git(&["rev-parse", "--git-path", &reference])
            && Path::new(&path).exists()
        {
            println!("cargo:rerun-if-changed={path}");
        }
        let commit = git(&["rev-parse", "--short=12", "HEAD"])?;
        // Tracked files changed since the commit: say so, so a test build is never mistaken
        // for the release of that commit.
        let dirty = git(&["status", "--porcelain", "--untracked-files=no"]).is_some();
        Some(if dirty {
            format!("{commit}-dirty")
        } else {
            commit
        })
    });
    println!(
        "cargo:rustc-env=CELLGUARD_GIT_COMMIT={}",
        commit.unwrap_or_else(|| "unknown".to_owned())
    );
}
