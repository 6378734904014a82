//! `[realtime]`: the robot link runs on its own thread (it talks RTDE to the simulated
//! controller from there and shuts down as before), `cellguard_realtime` says exactly what the
//! kernel says of that thread, and a refused option with `required = true` ends the start of
//! the real binary with exit 1 and the reason.

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use cellguard::app::{Daemon, DaemonOptions};
use cellguard::config::Config;
use cellguard::demo::{DEMO_CONFIG, sim_config_text};
use cellguard::sim::camera::Scenario;
use cellguard::sim::robot::{SimRobot, SimRobotOptions};
use cellguard::telemetry::LogHandle;

use crate::util::{root, temp_dir};

const WAIT: Duration = Duration::from_secs(20);

/// Sets `section.key` in `table`.
fn set(table: &mut toml::Table, section: &str, key: &str, value: toml::Value) {
    table
        .entry(section)
        .or_insert_with(|| toml::Table::new().into())
        .as_table_mut()
        .expect("a table")
        .insert(key.to_owned(), value);
}

/// `(tid, policy, rt_priority)` of every thread of this process named `name`
/// (`/proc/self/task/*/stat` fields 41 and 40).
fn threads_named(name: &str) -> Vec<(String, u32, u32)> {
    let mut found = Vec::new();
    for task in std::fs::read_dir("/proc/self/task")
        .expect("/proc/self/task")
        .flatten()
    {
        let comm = std::fs::read_to_string(task.path().join("comm")).unwrap_or_default();
        if comm.trim_end() != name {
            continue;
        }
        let stat = std::fs::read_to_string(task.path().join("stat")).unwrap_or_default();
        let rest = stat.rsplit_once(") ").map(|(_, r)| r).unwrap_or_default();
        let fields: Vec<&str> = rest.split_whitespace().collect();
        let field = |i: usize| {
            fields
                .get(i)
                .and_then(|f| f.parse().ok())
                .unwrap_or(u32::MAX)
        };
        found.push((
            task.file_name().to_string_lossy().into_owned(),
            field(38),
            field(37),
        ));
    }
    found
}

fn realtime_gauge(daemon: &Daemon, option: &str) -> Option<String> {
    let text = daemon.metrics.encode();
    let prefix = format!("cellguard_realtime{{option=\"{option}\"}} ");
    text.lines()
        .find_map(|l| l.strip_prefix(&prefix).map(str::to_owned))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_link_runs_on_its_own_thread_and_its_fifo_claim_matches_the_kernel() {
    let sim = SimRobot::start(SimRobotOptions::default()).expect("sim-robot starts");
    let scenario = Scenario::builtin("approach_retreat").expect("built-in scenario");
    let state = temp_dir("realtime-link");
    let text = sim_config_text(DEMO_CONFIG, &scenario, Some(&sim.ports())).expect("sim config");
    let mut table: toml::Table = toml::from_str(&text).expect("toml");
    set(&mut table, "http", "listen", "127.0.0.1:0".into());
    set(
        &mut table,
        "state",
        "dir",
        state.display().to_string().into(),
    );
    // 21: a priority no other test asks for, so the thread found is this daemon's.
    set(&mut table, "realtime", "link_fifo_priority", 21.into());
    let text = toml::to_string(&table).expect("render");
    let config =
        Config::from_toml_str(&text).unwrap_or_else(|e| panic!("{}", e.problem_lines().join("\n")));
    let daemon = Daemon::start(DaemonOptions {
        config,
        config_path: None,
        http_listen: None,
        log: LogHandle::inert(),
        systemd_watchdog: false,
    })
    .await
    .expect("daemon starts");

    // The link works from its thread: it connects and state packets keep arriving.
    let stats = daemon.robot_stats();
    let deadline = Instant::now() + WAIT;
    while stats.packets.load(Ordering::Relaxed) < 50 {
        assert!(
            Instant::now() < deadline,
            "no RTDE packets from the link thread within {WAIT:?}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(daemon.status.borrow().robot.connected);

    let fifo_21: Vec<_> = threads_named("cellguard-link")
        .into_iter()
        .filter(|(_, policy, priority)| *policy == 1 && *priority == 21)
        .collect();
    match realtime_gauge(&daemon, "link_fifo").as_deref() {
        Some("1") => assert_eq!(fifo_21.len(), 1, "{fifo_21:?}"),
        Some("0") => assert!(fifo_21.is_empty(), "refused, yet {fifo_21:?}"),
        other => panic!("cellguard_realtime{{option=\"link_fifo\"}} is {other:?}"),
    }
    // Only the link thread: no other thread of the process runs at that priority.
    let link: Vec<String> = threads_named("cellguard-link")
        .into_iter()
        .map(|t| t.0)
        .collect();
    for task in std::fs::read_dir("/proc/self/task")
        .expect("/proc/self/task")
        .flatten()
    {
        let tid = task.file_name().to_string_lossy().into_owned();
        let stat = std::fs::read_to_string(task.path().join("stat")).unwrap_or_default();
        let rest = stat.rsplit_once(") ").map(|(_, r)| r).unwrap_or_default();
        let fields: Vec<&str> = rest.split_whitespace().collect();
        if fields.get(38) == Some(&"1") && fields.get(37) == Some(&"21") {
            assert!(
                link.contains(&tid),
                "thread {tid} is not the link yet runs FIFO 21"
            );
        }
    }
    assert_eq!(
        realtime_gauge(&daemon, "memory_lock"),
        None,
        "not asked for"
    );

    // Shutdown goes through the link thread as before: the final stop, then a clean end.
    daemon.request_shutdown();
    tokio::time::timeout(Duration::from_secs(10), daemon.wait())
        .await
        .expect("shutdown within 10 s")
        .expect("a requested shutdown ends Ok");
    let (s, still) = sim
        .wait_for(WAIT, |s| s.qd.iter().all(|v| v.abs() < 1e-3))
        .await;
    assert!(still, "the robot still moves after the shutdown: {s:?}");
    let _ = std::fs::remove_dir_all(state);
}

/// The real binary, with the right to real-time scheduling taken away (`CAP_SYS_NICE` dropped
/// from the bounding set, `RLIMIT_RTPRIO` 0): with `required = true` it must not start.
#[test]
fn a_required_fifo_the_host_refuses_ends_the_start_with_exit_1() {
    let dir = temp_dir("realtime-required");
    let example = std::fs::read_to_string(root().join("config/cellguard.toml")).expect("example");
    let mut table: toml::Table = toml::from_str(&example).expect("toml");
    set(&mut table, "http", "listen", "127.0.0.1:0".into());
    set(
        &mut table,
        "sensors",
        "skeleton_listen",
        "127.0.0.1:0".into(),
    );
    set(&mut table, "sensors", "depth_listen", "127.0.0.1:0".into());
    set(
        &mut table,
        "state",
        "dir",
        dir.join("state").display().to_string().into(),
    );
    set(
        &mut table,
        "recording",
        "dir",
        dir.join("rec").display().to_string().into(),
    );
    set(&mut table, "realtime", "link_fifo_priority", 20.into());
    set(&mut table, "realtime", "required", true.into());
    let path = dir.join("realtime.toml");
    std::fs::write(&path, toml::to_string(&table).expect("render")).expect("write config");

    let root_user = std::fs::read_to_string("/proc/self/status")
        .unwrap_or_default()
        .lines()
        .any(|l| l.starts_with("Uid:") && l.split_whitespace().nth(1) == Some("0"));
    let mut command = std::process::Command::new("prlimit");
    command.arg("--rtprio=0:0").arg("--");
    if root_user {
        // Root keeps its uid; on exec its capabilities become the bounding set, now without
        // CAP_SYS_NICE.
        command.args(["setpriv", "--bounding-set=-sys_nice", "--"]);
    }
    let output = command
        .arg(env!("CARGO_BIN_EXE_cellguard"))
        .args(["run", "--config"])
        .arg(&path)
        .output()
        .expect("prlimit and setpriv (util-linux) run cellguard");
    let printed = format!(
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    assert_eq!(output.status.code(), Some(1), "{printed}");
    assert!(
        printed.contains("[realtime] link_fifo was refused by the host and required = true")
            && printed.contains("EPERM"),
        "{printed}"
    );
    let _ = std::fs::remove_dir_all(dir);
}
