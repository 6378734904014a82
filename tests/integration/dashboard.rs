//! The dashboard in a real headless browser: Debian's chromium driven by playwright-core
//! (`tests/browser/dashboard.test.mjs`). It runs against a fake daemon for the edge cases (null
//! fields, malformed and silent streams, the token prompt) and against `cellguard demo`, the
//! binary cargo built for this test. It needs node, chromium and `tests/browser/node_modules`
//! (`tests/install-deps.sh` installs them) and fails with a clear message without them.

use std::path::Path;
use std::process::Command;

#[test]
fn dashboard_works_in_headless_chromium() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let browser = root.join("tests/browser");
    let node = Command::new("node").arg("--version").output();
    assert!(
        node.is_ok_and(|o| o.status.success()),
        "node is not installed: run tests/install-deps.sh"
    );
    let chromium =
        std::env::var("CELLGUARD_CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".to_owned());
    assert!(
        Path::new(&chromium).exists(),
        "chromium not found at {chromium}: run tests/install-deps.sh (apt-get install chromium)"
    );
    assert!(
        browser.join("node_modules/playwright-core").is_dir(),
        "tests/browser/node_modules is missing: run tests/install-deps.sh (npm ci in tests/browser)"
    );
    let output = Command::new("node")
        .arg(browser.join("dashboard.test.mjs"))
        .env("CELLGUARD_BIN", env!("CARGO_BIN_EXE_cellguard"))
        .env("CELLGUARD_CHROMIUM", &chromium)
        .current_dir(root)
        .output()
        .expect("node starts");
    assert!(
        output.status.success(),
        "dashboard browser test failed ({}):\n{}\n{}",
        output.status,
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
}
