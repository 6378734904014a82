//! Every shipped config file validates (so the documented example cannot drift), invalid
//! files are refused with every problem and exit 64, and the systemd unit passes
//! `systemd-analyze verify` with an exposure score of at most 2.0.

use std::path::{Path, PathBuf};
use std::process::Command;

use cellguard::config::Config;

use crate::util::{root, temp_dir};

fn config_files() -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(root().join("config"))
        .expect("config/ exists")
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    files
}

#[test]
fn every_config_file_validates() {
    let files = config_files();
    let names: Vec<String> = files
        .iter()
        .filter_map(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
        .collect();
    assert!(names.contains(&"cellguard.toml".to_owned()), "{names:?}");
    assert!(names.contains(&"demo.toml".to_owned()), "{names:?}");
    for file in files {
        if let Err(err) = Config::load(&file) {
            panic!(
                "{} is invalid:\n{}",
                file.display(),
                err.problem_lines().join("\n")
            );
        }
    }
}

#[test]
fn the_example_documents_every_key_it_sets() {
    // Every key line in the example has a comment line above it (or is inside a commented
    // block): a new key cannot land undocumented.
    let text = std::fs::read_to_string(root().join("config/cellguard.toml")).expect("read");
    let lines: Vec<&str> = text.lines().collect();
    let mut undocumented = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        let trimmed = line.trim();
        // Only `key = value` lines are keys (not section headers, comments or the
        // continuation lines of a multi-line array).
        if trimmed.starts_with('#') || trimmed.starts_with('[') || !trimmed.contains('=') {
            continue;
        }
        let mut j = i;
        let mut documented = false;
        while j > 0 {
            j -= 1;
            let above = lines[j].trim();
            if above.starts_with('#') {
                documented = true;
                break;
            }
            if above.is_empty() || above.starts_with('[') {
                break;
            }
        }
        if !documented {
            undocumented.push(format!("line {}: {trimmed}", i + 1));
        }
    }
    assert!(
        undocumented.is_empty(),
        "keys without a comment block in config/cellguard.toml:\n{}",
        undocumented.join("\n")
    );
}

fn example_text() -> String {
    std::fs::read_to_string(root().join("config/cellguard.toml")).expect("read example")
}

fn problems_of(text: &str) -> Vec<String> {
    match Config::from_toml_str(text) {
        Ok(_) => panic!("expected the config to be refused"),
        Err(err) => err.problem_lines(),
    }
}

#[test]
fn a_missing_safety_limit_is_an_error_not_a_default() {
    let text = example_text().replace("stop_distance_m = 0.5\n", "");
    let problems = problems_of(&text);
    assert!(
        problems
            .iter()
            .any(|p| p.starts_with("safety.zones.stop_distance_m")),
        "{problems:?}"
    );
}

#[test]
fn every_problem_of_a_broken_file_is_reported_at_once() {
    let text = example_text()
        .replace("stop_distance_m = 0.5", "stop_distance_m = -0.5")
        .replace("timeout_ms = 150", "timeout_ms = \"soon\"")
        .replace("listen = \"127.0.0.1:9100\"", "listen = \"everywhere\"")
        .replace("tool_radius_m = 0.05", "tool_radius_m = 0.05\nbogus_m = 1");
    let problems = problems_of(&text);
    for prefix in [
        "safety.zones.stop_distance_m",
        "cameras",
        "http.listen",
        "geometry",
    ] {
        assert!(
            problems.iter().any(|p| p.starts_with(prefix)),
            "no problem under {prefix}: {problems:?}"
        );
    }
    assert!(problems.len() >= 4, "{problems:?}");
}

#[test]
fn check_config_exits_64_and_prints_key_paths_for_an_invalid_file() {
    let dir = temp_dir("check-config");
    let bad = dir.join("bad.toml");
    std::fs::write(
        &bad,
        example_text().replace("stop_distance_m = 0.5", "stop_distance_m = -1"),
    )
    .expect("write");
    let output = Command::new(env!("CARGO_BIN_EXE_cellguard"))
        .arg("check-config")
        .arg(&bad)
        .output()
        .expect("run cellguard");
    assert_eq!(output.status.code(), Some(64), "{output:?}");
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        stdout.contains("safety.zones.stop_distance_m: "),
        "{stdout}"
    );

    let good = root().join("config/cellguard.toml");
    let output = Command::new(env!("CARGO_BIN_EXE_cellguard"))
        .arg("check-config")
        .arg(&good)
        .output()
        .expect("run cellguard");
    assert_eq!(output.status.code(), Some(0), "{output:?}");
    let _ = std::fs::remove_dir_all(dir);
}

/// F9: a reset reachable from the network without a token is refused by both `check-config`
/// and `run` (exit 64, nothing started), and by `demo --http` on a non-loopback address.
#[test]
fn a_non_loopback_listen_without_a_token_exits_64_in_check_config_run_and_demo() {
    let dir = temp_dir("open-listen");
    let open = dir.join("open.toml");
    std::fs::write(
        &open,
        example_text().replace("listen = \"127.0.0.1:9100\"", "listen = \"0.0.0.0:9100\""),
    )
    .expect("write");
    for args in [&["check-config"][..], &["run", "--config"][..]] {
        let output = Command::new(env!("CARGO_BIN_EXE_cellguard"))
            .args(args)
            .arg(&open)
            .output()
            .expect("run cellguard");
        assert_eq!(output.status.code(), Some(64), "{args:?}: {output:?}");
        let printed = format!(
            "{}{}",
            String::from_utf8_lossy(&output.stdout),
            String::from_utf8_lossy(&output.stderr)
        );
        assert!(
            printed.contains(
                "http.reset_token: required when listen (0.0.0.0:9100) is not a loopback address"
            ),
            "{args:?}: {printed}"
        );
    }
    let output = Command::new(env!("CARGO_BIN_EXE_cellguard"))
        .args(["demo", "--http", "0.0.0.0:0", "--duration", "1"])
        .output()
        .expect("run cellguard");
    assert_eq!(output.status.code(), Some(64), "{output:?}");
    let _ = std::fs::remove_dir_all(dir);
}

fn systemd_analyze() -> PathBuf {
    for dir in ["/usr/bin", "/bin", "/usr/local/bin"] {
        let candidate = Path::new(dir).join("systemd-analyze");
        if candidate.exists() {
            return candidate;
        }
    }
    panic!(
        "systemd-analyze is not installed: run `bash tests/install-deps.sh` (Debian package \
         `systemd`); the unit file checks cannot run without it"
    );
}

/// The unit with ExecStart pointing at the binary just built, so `verify` can check it.
fn unit_for_verify(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(root().join("systemd/cellguard.service")).expect("unit");
    let text = text.replace("/usr/bin/cellguard", env!("CARGO_BIN_EXE_cellguard"));
    let path = dir.join("cellguard.service");
    std::fs::write(&path, text).expect("write unit");
    path
}

#[test]
fn systemd_unit_passes_verify() {
    let tool = systemd_analyze();
    let dir = temp_dir("unit-verify");
    let unit = unit_for_verify(&dir);
    let output = Command::new(tool)
        .arg("verify")
        .arg(&unit)
        .output()
        .expect("run systemd-analyze verify");
    let stderr = String::from_utf8_lossy(&output.stderr);
    // verify also lints units it pulls in from the host; only lines about ours count.
    let ours: Vec<&str> = stderr
        .lines()
        .filter(|l| l.contains("cellguard.service"))
        .collect();
    assert!(
        output.status.success() && ours.is_empty(),
        "systemd-analyze verify failed ({}):\n{stderr}",
        output.status
    );
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn systemd_unit_exposure_is_at_most_2() {
    let tool = systemd_analyze();
    let unit = root().join("systemd/cellguard.service");
    let output = Command::new(tool)
        .args(["security", "--offline=yes", "--no-pager"])
        .arg(&unit)
        .output()
        .expect("run systemd-analyze security");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    let score = text
        .lines()
        .find_map(|l| {
            l.split("Overall exposure level for cellguard.service:")
                .nth(1)
        })
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|n| n.parse::<f64>().ok())
        .unwrap_or_else(|| panic!("no exposure score in systemd-analyze output:\n{text}"));
    assert!(
        score <= 2.0,
        "systemd/cellguard.service exposure {score} > 2.0:\n{text}"
    );
}

#[test]
fn systemd_unit_has_the_agreed_lifecycle_settings() {
    let text = std::fs::read_to_string(root().join("systemd/cellguard.service")).expect("unit");
    for line in [
        "Type=notify",
        "ExecReload=/bin/kill -HUP $MAINPID",
        "Restart=on-failure",
        "RestartPreventExitStatus=64",
    ] {
        assert!(text.lines().any(|l| l.trim() == line), "missing {line}");
    }
    let seconds = |key: &str| -> f64 {
        let value = text
            .lines()
            .find_map(|l| l.trim().strip_prefix(key))
            .unwrap_or_else(|| panic!("missing {key}"));
        value
            .trim_end_matches('s')
            .parse::<f64>()
            .unwrap_or_else(|_| panic!("{key}{value} is not in seconds"))
    };
    let grace = cellguard::app::SHUTDOWN_GRACE.as_secs_f64();
    assert!(
        seconds("TimeoutStopSec=") > grace,
        "TimeoutStopSec must exceed the daemon's grace of {grace} s"
    );
    assert!(seconds("WatchdogSec=") > 0.0);
}

#[test]
fn the_demo_config_adapts_to_every_builtin_scenario() {
    use cellguard::sim::camera::Scenario;
    for (name, _) in cellguard::sim::camera::scenario::BUILTIN {
        let scenario = Scenario::builtin(name).unwrap_or_else(|| panic!("builtin {name} loads"));
        let text = cellguard::demo::sim_config_text(cellguard::demo::DEMO_CONFIG, &scenario, None)
            .unwrap_or_else(|e| panic!("{name}: {e:#}"));
        let config = Config::from_toml_str(&text)
            .unwrap_or_else(|e| panic!("{name}: {}", e.problem_lines().join("\n")));
        let ids: Vec<&str> = config.cameras.iter().map(|c| c.id.as_str()).collect();
        let wanted: Vec<&str> = scenario.cameras.iter().map(|c| c.id.as_str()).collect();
        assert_eq!(ids, wanted, "{name}");
        for (camera, spec) in config.cameras.iter().zip(&scenario.cameras) {
            let a = camera.spec.extrinsics.camera_to_world;
            let b = spec.pose.camera_to_world;
            let d = (a.translation.vector - b.translation.vector).norm()
                + a.rotation.angle_to(&b.rotation);
            assert!(d < 1e-9, "{name}: camera {} pose differs by {d}", camera.id);
        }
    }
}

/// The example's commented-out optional tables, uncommented.
fn with_optional_tables_enabled(text: &str) -> String {
    let mut out = Vec::new();
    let mut inside = false;
    for line in text.lines() {
        if line == "# [sensors.pointcloud]"
            || line == "# [cameras.depth]"
            || line == "# [robot.reset_input]"
        {
            inside = true;
        } else if line.trim().is_empty() {
            inside = false;
        }
        match line.strip_prefix("# ") {
            Some(rest) if inside => out.push(rest.to_owned()),
            _ => out.push(line.to_owned()),
        }
    }
    out.join("\n")
}

#[test]
fn the_examples_optional_tables_validate_when_enabled() {
    let text = with_optional_tables_enabled(&example_text());
    assert!(text.contains("\n[sensors.pointcloud]\n") && text.contains("\n[cameras.depth]\n"));
    let config =
        Config::from_toml_str(&text).unwrap_or_else(|e| panic!("{}", e.problem_lines().join("\n")));
    assert!(config.sensors.pointcloud.is_some());
    assert_eq!(
        config.robot.reset_input.map(|r| r.name()).as_deref(),
        Some("configurable_digital_in[0]")
    );
}

#[test]
fn version_prints_the_crate_version_and_the_git_commit() {
    let output = Command::new(env!("CARGO_BIN_EXE_cellguard"))
        .arg("--version")
        .output()
        .expect("run cellguard");
    assert_eq!(output.status.code(), Some(0), "{output:?}");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let prefix = format!("cellguard {} (commit ", env!("CARGO_PKG_VERSION"));
    assert!(stdout.starts_with(&prefix), "{stdout}");
    // Built from a checkout, the commit is HEAD's; outside one, build.rs says `unknown`.
    let head = Command::new("git")
        .args(["rev-parse", "--short=12", "HEAD"])
        .current_dir(root())
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned());
    let expected = head.unwrap_or_else(|| "unknown".to_owned());
    assert!(
        stdout[prefix.len()..].starts_with(&expected),
        "expected commit {expected}: {stdout}"
    );
    assert!(stdout.trim_end().ends_with("config_version 1)"), "{stdout}");
}

#[test]
fn selftest_measures_the_host_and_suggests_timing_bounds() {
    // Timings are not asserted (they depend on the machine and its load): only that every
    // measurement ran, the bounds were printed, and the exit code matches the verdict.
    let output = Command::new(env!("CARGO_BIN_EXE_cellguard"))
        .args(["selftest", "--duration", "0.5", "--config"])
        .arg(root().join("config/demo.toml"))
        .output()
        .expect("run cellguard");
    let stdout = String::from_utf8_lossy(&output.stdout);
    for line in [
        "scheduling latency ",
        "core step ",
        "RTDE round trip ",
        "suggested lower bounds: robot_state_timeout_ms >= ",
        "reaction_time_ms >= ",
    ] {
        assert!(stdout.contains(line), "missing {line:?}:\n{stdout}");
    }
    match output.status.code() {
        Some(0) => assert!(stdout.contains("ok: this host holds 125 Hz"), "{stdout}"),
        Some(1) => assert!(
            stdout.contains("FAIL: this host cannot hold 125 Hz"),
            "{stdout}"
        ),
        other => panic!("exit {other:?}: {output:?}"),
    }
    let output = Command::new(env!("CARGO_BIN_EXE_cellguard"))
        .args(["selftest", "--config", "/nonexistent/cellguard.toml"])
        .output()
        .expect("run cellguard");
    assert_eq!(output.status.code(), Some(64), "{output:?}");
}
