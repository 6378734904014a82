//! End to end, issue 11: no unexpected start. The daemon (in process, and the real `cellguard
//! run` binary where a crash matters) against the simulated UR controller and a simulated
//! camera over loopback; the reset button is pressed for real through the simulator's digital
//! inputs, which the daemon reads over RTDE. Every test asserts what the ROBOT did.
//!
//! No race to observe a momentary state: every state waited for here lasts (a latched stop, a
//! held button's fault), and "the robot did not move" is checked on the joint positions over
//! the whole span (any motion changes them), not by sampling speeds now and then. Deadlines
//! are generous (a loaded 2-core machine runs every integration test at once).

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::Path;
use std::process::{Child, Command as Process, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use cellguard::app::Daemon;
use cellguard::demo::{DEMO_CONFIG, sim_config_text};
use cellguard::sim::camera::{Scenario, SimCamera, SimCameraHandle, SimCameraOptions};
use cellguard::sim::robot::{InputBank, SimRobot, SimRobotHandle, SimRobotOptions, SimState};
use serde_json::Value as Json;

use crate::util::{http, start_daemon_with_camera, temp_dir};

/// Deadline for any one awaited condition.
const WAIT: Duration = Duration::from_secs(40);
/// The reset button: standard digital input 3.
const BUTTON: u32 = 3;
const BUTTON_BIT: u64 = 1 << BUTTON;
/// How long the operator holds the button for a press (the rule: 0.1-5 s).
const PRESS: Duration = Duration::from_millis(800);

/// A person standing 4.5 m away on the -y axis.
const FAR: &str = "[{ x_m = 0.0, y_m = -4.5, t_s = 0.0 }]";
/// Raises the right hand at 8 s for 2 s.
const HAND: &str = "poses = [
  { t_s = 8.0, right = \"raised\", blend_s = 0.3 },
  { t_s = 10.0, right = \"down\", blend_s = 0.3 },
]";

fn scenario(name: &str, extra: &str) -> Scenario {
    let text = format!(
        r#"
name = "{name}"
description = "test"
duration_s = 300.0
loop = false

[[cameras]]
id = "cam0"
rate_hz = 30
joint_set = "kinect_v2_25"
pose = {{ x_m = 2.5, y_m = 1.0, z_m = 2.2, alpha_deg = 113.429, beta_deg = -37.403, gamma_deg = -165.254 }}

[[people]]
id = 1
height_m = 1.75
waypoints = {FAR}
{extra}
"#
    );
    Scenario::from_toml_str(&text, name).unwrap_or_else(|e| panic!("test scenario {name}: {e}"))
}

/// The demo's config for `sim`, with `edit` applied to its TOML table: HTTP on a free port,
/// the reset button on DI3, the state directory `state_dir`.
fn config_text(
    sim: &SimRobotHandle,
    scenario: &Scenario,
    state_dir: &Path,
    edit: impl FnOnce(&mut toml::Table),
) -> String {
    let text = sim_config_text(DEMO_CONFIG, scenario, Some(&sim.ports())).expect("sim config");
    let mut table: toml::Table = toml::from_str(&text).expect("toml");
    set(&mut table, "http", "listen", "127.0.0.1:0".into());
    set(
        &mut table,
        "state",
        "dir",
        state_dir.display().to_string().into(),
    );
    let mut button = toml::Table::new();
    button.insert("bank".into(), "standard".into());
    button.insert("index".into(), i64::from(BUTTON).into());
    set(&mut table, "robot", "reset_input", button.into());
    edit(&mut table);
    toml::to_string(&table).expect("render config")
}

/// Sets `section.key` (a dotted section path) in `table`.
fn set(table: &mut toml::Table, section: &str, key: &str, value: toml::Value) {
    let mut t = table;
    for part in section.split('.') {
        t = t
            .entry(part)
            .or_insert_with(|| toml::Table::new().into())
            .as_table_mut()
            .expect("a table");
    }
    t.insert(key.to_owned(), value);
}

fn still(s: &SimState) -> bool {
    s.qd.iter().all(|v| v.abs() < 1e-3)
}

fn moving(s: &SimState) -> bool {
    s.qd.iter().any(|v| v.abs() > 0.02)
}

async fn robot_until(sim: &SimRobotHandle, what: &str, pred: impl FnMut(&SimState) -> bool) {
    let (s, ok) = sim.wait_for(WAIT, pred).await;
    assert!(ok, "the robot never became {what} within {WAIT:?}: {s:?}");
}

/// Waits until the robot is at rest and stays at rest for a second; returns where it stands.
async fn robot_stops(sim: &SimRobotHandle, what: &str) -> [f64; 6] {
    let deadline = tokio::time::Instant::now() + WAIT;
    loop {
        robot_until(sim, what, still).await;
        let (s, moved) = sim.wait_for(Duration::from_secs(1), moving).await;
        if !moved {
            return s.q;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "the robot never stayed {what}"
        );
    }
}

/// The robot has not moved from `q` (within a hundredth of a degree), and is at rest now.
fn assert_not_moved(sim: &SimRobotHandle, q: &[f64; 6], when: &str) {
    let s = sim.state();
    let moved =
        s.q.iter()
            .zip(q)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    assert!(
        moved < 2e-4 && still(&s),
        "the robot moved {moved:.4} rad {when}: qd {:?}, runtime_state {}",
        s.qd,
        s.runtime_state
    );
}

/// Presses the reset button for `hold` and releases it (the simulator reports the level in
/// `actual_digital_input_bits` from its next tick on).
async fn press(sim: &SimRobotHandle, hold: Duration) {
    set_button(sim, true).await;
    // The operator holds the button: this sleep is the press itself, not a wait for a result.
    tokio::time::sleep(hold).await;
    set_button(sim, false).await;
}

async fn set_button(sim: &SimRobotHandle, on: bool) {
    sim.set_digital_input(InputBank::Standard, BUTTON, on);
    let (_, ok) = sim
        .wait_for(WAIT, |s| (s.digital_inputs & BUTTON_BIT != 0) == on)
        .await;
    assert!(ok, "the simulator never showed the button {on}");
}

// ---- status and metrics over HTTP -----------------------------------------------------------

async fn get(addr: SocketAddr, path: &'static str) -> String {
    let (code, body) = tokio::task::spawn_blocking(move || http(addr, "GET", path, &[]))
        .await
        .expect("http thread");
    assert_eq!(code, 200, "GET {path}: {body}");
    body
}

async fn status(addr: SocketAddr) -> Json {
    serde_json::from_str(&get(addr, "/api/status").await).expect("status json")
}

/// Polls `/api/status` until `pred` holds.
async fn status_until(addr: SocketAddr, what: &str, pred: impl Fn(&Json) -> bool) -> Json {
    let deadline = tokio::time::Instant::now() + WAIT;
    loop {
        let s = status(addr).await;
        if pred(&s) {
            return s;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "status never {what} within {WAIT:?}; last: {} {} latches {}",
            s["state"],
            s["cause"],
            s["latches"]
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

fn state_is(s: &Json, state: &str) -> bool {
    s["state"] == state
}

/// The latches of a status as `kind: cause (phase)`.
fn latches(s: &Json) -> Vec<String> {
    s["latches"]
        .as_array()
        .map(|l| {
            l.iter()
                .map(|l| {
                    format!(
                        "{}: {} ({})",
                        l["kind"].as_str().unwrap_or("?"),
                        l["cause"].as_str().unwrap_or("?"),
                        l["phase"].as_str().unwrap_or("?")
                    )
                })
                .collect()
        })
        .unwrap_or_default()
}

fn has_latch(s: &Json, prefix: &str) -> bool {
    latches(s).iter().any(|l| l.starts_with(prefix))
}

/// `name{labels}` from `/metrics` (0 when absent).
async fn metric(addr: SocketAddr, name: &str, labels: &str) -> f64 {
    let text = get(addr, "/metrics").await;
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .filter_map(|l| l.rsplit_once(' '))
        .find(|(series, _)| {
            *series == name || (series.starts_with(name) && series[name.len()..] == *labels)
        })
        .and_then(|(_, v)| v.parse().ok())
        .unwrap_or(0.0)
}

async fn post_reset(addr: SocketAddr) -> (u16, String) {
    tokio::task::spawn_blocking(move || {
        http(
            addr,
            "POST",
            "/api/reset",
            &[("Content-Type", "application/json")],
        )
    })
    .await
    .expect("http thread")
}

/// Presses the button until the status shows `done` (a press can be refused, or void when
/// the machine is so loaded that the robot data had a gap; both are right and both are
/// counted). At most four presses.
async fn press_until(
    sim: &SimRobotHandle,
    addr: SocketAddr,
    what: &str,
    done: impl Fn(&Json) -> bool,
) {
    for _ in 0..4 {
        press(sim, PRESS).await;
        let deadline = tokio::time::Instant::now() + Duration::from_secs(5);
        while tokio::time::Instant::now() < deadline {
            if done(&status(addr).await) {
                return;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
    let s = status(addr).await;
    panic!(
        "four button presses never {what}; last: {} {} latches {:?}",
        s["state"],
        s["cause"],
        latches(&s)
    );
}

// ---- the in-process daemon ------------------------------------------------------------------

struct Cell {
    sim: SimRobotHandle,
    daemon: Daemon,
    camera: SimCameraHandle,
    dir: std::path::PathBuf,
}

async fn start_cell(
    tag: &str,
    sim: SimRobotHandle,
    scenario: Scenario,
    edit: impl FnOnce(&mut toml::Table),
) -> Cell {
    let dir = temp_dir(tag);
    let text = config_text(&sim, &scenario, &dir.join("state"), edit);
    let (daemon, camera) = start_daemon_with_camera(&text, scenario).await;
    Cell {
        sim,
        daemon,
        camera,
        dir,
    }
}

impl Cell {
    async fn stop(mut self) {
        self.daemon.request_shutdown();
        let result = tokio::time::timeout(WAIT, self.daemon.finished()).await;
        assert!(
            matches!(result, Ok(Ok(()))),
            "daemon did not shut down cleanly: {result:?}"
        );
        self.camera.stop().await;
        let sim = self.sim;
        let _ = tokio::task::spawn_blocking(move || sim.shutdown()).await;
        let _ = std::fs::remove_dir_all(self.dir);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_reset_button_held_faults_and_resets_nothing_and_a_press_resets_the_pose_stop() {
    let sim = SimRobot::start(SimRobotOptions::default()).expect("sim-robot starts");
    let cell = start_cell("button", sim, scenario("button", HAND), |t| {
        set(t, "safety.restart", "pose_stop", "manual".into());
    })
    .await;
    let (sim, addr) = (&cell.sim, cell.daemon.http_addr);
    status_until(addr, "in pose_stop", |s| state_is(s, "pose_stop")).await;
    let q = robot_stops(sim, "still in the pose stop").await;
    // The hand is down at 10 s: the latch waits for a reset.
    status_until(addr, "awaiting a reset", |s| {
        has_latch(s, "pose: hand_above_head(cam0 body 1) (awaiting_reset)")
    })
    .await;

    // Held: after 5 s the button is stuck, a fault; the robot stays where it stopped.
    set_button(sim, true).await;
    let s = status_until(addr, "faulted by the stuck button", |s| {
        state_is(s, "fault") && s["cause"] == "reset_input_stuck"
    })
    .await;
    assert!(
        has_latch(&s, "pose: "),
        "the pose latch is still set: {:?}",
        latches(&s)
    );
    assert_not_moved(sim, &q, "while the button was held");
    // Released: the fault clears by itself ([safety.restart] robot_fault = "auto" in the
    // demo config) and leaves the pose stop latched: a stuck button's release is no reset.
    set_button(sim, false).await;
    let s = status_until(addr, "back in the pose stop", |s| state_is(s, "pose_stop")).await;
    assert!(s["reset_required"] == true, "{s}");
    robot_never_moves(
        sim,
        &q,
        Duration::from_secs(2),
        "after the stuck button's release",
    )
    .await;
    assert_eq!(
        metric(
            addr,
            "cellguard_button_reset_presses_total",
            "{result=\"stuck\"}"
        )
        .await,
        1.0
    );
    assert_eq!(
        metric(
            addr,
            "cellguard_button_reset_presses_total",
            "{result=\"accepted\"}"
        )
        .await,
        0.0
    );

    // A press of 0.8 s resets: the robot moves again.
    press_until(sim, addr, "reset the pose stop", |s| {
        !has_latch(s, "pose: ") && s["reset_required"] == false
    })
    .await;
    robot_until(sim, "moving after the button reset", moving).await;
    assert!(
        metric(
            addr,
            "cellguard_button_reset_presses_total",
            "{result=\"accepted\"}"
        )
        .await
            >= 1.0
    );
    cell.stop().await;
}

/// Watches the robot for `span`: it must not move from `q`.
async fn robot_never_moves(sim: &SimRobotHandle, q: &[f64; 6], span: Duration, when: &str) {
    let q0 = *q;
    let (s, moved) = sim
        .wait_for(span, |s| {
            moving(s) || s.q.iter().zip(&q0).any(|(a, b)| (a - b).abs() > 2e-4)
        })
        .await;
    assert!(!moved, "the robot moved {when}: q {:?} qd {:?}", s.q, s.qd);
}

/// A daemon started with every input fresh and `daemon_start = "manual"`: the robot stays
/// still until the operator start, then moves (in task style cellguard starts its cycle, here
/// on a press of the reset button; in supervise style the operator plays the pendant program
/// after the start given over HTTP, and cellguard lets it run).
async fn fresh_start_waits_for_the_operator_start(supervise: bool) {
    let sim = SimRobot::start(SimRobotOptions::default()).expect("sim-robot starts");
    if supervise {
        // A pendant program, paused by the operator before cellguard starts.
        let program = "def pendant():\n  movej([1.2, -1.57, 1.57, -1.57, -1.57, 0.0], a=1.4, v=1.0)\n  movej([-1.2, -1.57, 1.57, -1.57, -1.57, 0.0], a=1.4, v=1.0)\nend\n";
        assert_eq!(
            sim.control(&format!("program {}", program.replace('\n', "\\n"))),
            "ok"
        );
        assert_eq!(sim.control("pause"), "ok");
        robot_until(&sim, "paused on the pendant", |s| {
            s.runtime_state == 4 && still(s)
        })
        .await;
    }
    let tag = if supervise {
        "start-supervise"
    } else {
        "start-task"
    };
    let cell = start_cell(tag, sim, scenario(tag, ""), |t| {
        set(t, "safety.restart", "daemon_start", "manual".into());
        if supervise {
            set(t, "robot", "control_style", "supervise".into());
            if let Some(robot) = t.get_mut("robot").and_then(|r| r.as_table_mut()) {
                robot.remove("task");
            }
        }
    })
    .await;
    let (sim, addr) = (&cell.sim, cell.daemon.http_addr);
    // Every input fresh, nothing limits the speed: still stopped, waiting for the operator.
    let s = status_until(addr, "with every input fresh", |s| {
        s["robot"]["connected"] == true
            && s["cameras"][0]["fresh"] == true
            && s["awaiting_operator_start"] == true
    })
    .await;
    assert!(
        state_is(&s, "startup") && s["reset_required"] == true,
        "{s}"
    );
    let q = robot_stops(sim, "still before the operator start").await;
    robot_never_moves(sim, &q, Duration::from_secs(3), "before the operator start").await;
    assert!(state_is(&status(addr).await, "startup"));
    if supervise {
        let (code, body) = post_reset(addr).await;
        assert_eq!(code, 200, "{body}");
        status_until(addr, "started", |s| s["awaiting_operator_start"] == false).await;
        // Supervise style never starts a program it did not pause itself: after the operator
        // start, the operator plays the pendant program, and cellguard lets it run.
        assert_eq!(sim.control("play"), "ok");
    } else {
        press_until(sim, addr, "gave the operator start", |s| {
            s["awaiting_operator_start"] == false
        })
        .await;
    }
    robot_until(sim, "moving after the operator start", moving).await;
    let s = status(addr).await;
    assert!(!state_is(&s, "startup"), "{s}");
    cell.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fresh_start_stays_still_until_the_operator_start_in_task_style() {
    Box::pin(fresh_start_waits_for_the_operator_start(false)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fresh_start_stays_still_until_the_operator_start_in_supervise_style() {
    Box::pin(fresh_start_waits_for_the_operator_start(true)).await;
}

// ---- the real process: SIGKILL, a corrupt state file, a reload ------------------------------

/// A running `cellguard run`, its HTTP and skeleton addresses and its log.
struct Running {
    child: Child,
    http: SocketAddr,
    skeleton: SocketAddr,
    log: Arc<Mutex<Vec<String>>>,
}

fn spawn_cellguard(config_path: &Path) -> Running {
    let mut child = Process::new(env!("CARGO_BIN_EXE_cellguard"))
        .arg("run")
        .arg("--config")
        .arg(config_path)
        .env("RUST_LOG", "info")
        .env_remove("NOTIFY_SOCKET")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn cellguard");
    let stderr = child.stderr.take().expect("stderr");
    let log = Arc::new(Mutex::new(Vec::new()));
    let (tx, rx) = std::sync::mpsc::channel();
    let log2 = Arc::clone(&log);
    std::thread::spawn(move || {
        let mut skeleton = None;
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let find = |key: &str| {
                line.split_whitespace()
                    .find_map(|w| w.strip_prefix(key))
                    .and_then(|a| a.parse::<SocketAddr>().ok())
            };
            skeleton = skeleton.or_else(|| find("skeleton="));
            if line.contains("cellguard ready")
                && let (Some(http), Some(skeleton)) = (find("http="), skeleton)
            {
                let _ = tx.send((http, skeleton));
            }
            log2.lock().unwrap_or_else(|p| p.into_inner()).push(line);
        }
    });
    let Ok((http, skeleton)) = rx.recv_timeout(WAIT) else {
        let _ = child.kill();
        panic!(
            "cellguard did not report ready:\n{}",
            log.lock().unwrap_or_else(|p| p.into_inner()).join("\n")
        )
    };
    Running {
        child,
        http,
        skeleton,
        log,
    }
}

impl Running {
    fn log_has(&self, needles: &[&str]) -> bool {
        self.log
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .iter()
            .any(|l| needles.iter().all(|n| l.contains(n)))
    }

    fn sigkill(mut self) {
        self.child.kill().expect("sigkill");
        let _ = self.child.wait();
    }

    fn sighup(&self) {
        self.signal("HUP");
    }

    fn signal(&self, name: &str) {
        let ok = Process::new("kill")
            .arg(format!("-{name}"))
            .arg(self.child.id().to_string())
            .status()
            .expect("run kill");
        assert!(ok.success());
    }

    /// A simulated camera showing `scenario` to this process.
    fn camera(&self, scenario: Scenario) -> SimCameraHandle {
        SimCamera::start(SimCameraOptions {
            scenario,
            connect: self.skeleton,
            depth: None,
            camera_id: None,
            token: None,
        })
        .expect("camera")
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Waits until the restarted daemon has fresh data from the robot and the camera.
async fn inputs_fresh(addr: SocketAddr) -> Json {
    status_until(addr, "with fresh inputs", |s| {
        s["robot"]["connected"] == true && s["cameras"][0]["fresh"] == true
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_latched_pose_stop_survives_sigkill_a_deferred_reload_and_a_corrupt_state_file() {
    let sim = SimRobot::start(SimRobotOptions::default()).expect("sim-robot starts");
    let dir = temp_dir("restart");
    let state = dir.join("state");
    let path = dir.join("cellguard.toml");
    let far = scenario("restart-far", "");
    let recordings = dir.join("recordings");
    let text = config_text(&sim, &far, &state, |t| {
        set(t, "safety.restart", "pose_stop", "manual".into());
        set(t, "recording", "enabled", true.into());
        set(
            t,
            "recording",
            "dir",
            recordings.display().to_string().into(),
        );
    });
    std::fs::write(&path, &text).expect("write config");

    // 1. A raised hand latches a manual pose stop; then cellguard is SIGKILLed.
    let first = spawn_cellguard(&path);
    let camera = first.camera(scenario("restart-hand", HAND));
    status_until(first.http, "in pose_stop", |s| state_is(s, "pose_stop")).await;
    let q = robot_stops(&sim, "still in the pose stop").await;
    let file = state.join("latches.json");
    let saved = std::fs::read_to_string(&file).expect("the latch state file");
    assert!(saved.contains("hand_above_head"), "{saved}");
    first.sigkill();
    camera.stop().await;

    // 2. Restarted (nobody raises a hand now): still stopped, the pose stop restored and shown,
    // a reset needed. `daemon_start` is "auto" in this config: the restored latch holds anyway.
    let second = spawn_cellguard(&path);
    let camera = second.camera(far.clone());
    let s = inputs_fresh(second.http).await;
    assert!(
        has_latch(&s, "pose: hand_above_head(cam0 body 1)") && s["reset_required"] == true,
        "{:?}",
        latches(&s)
    );
    let s = status_until(second.http, "in pose_stop after the restart", |s| {
        state_is(s, "pose_stop")
    })
    .await;
    assert!(has_latch(&s, "pose: "), "{:?}", latches(&s));
    robot_never_moves(&sim, &q, Duration::from_secs(3), "after the restart").await;
    assert_not_moved(&sim, &q, "across the SIGKILL and the restart");
    // A flight recording on demand carries the restored latch, and its replay holds it.
    let _ = std::fs::remove_dir_all(&recordings);
    second.signal("USR1");
    let recording = {
        let mut found = None;
        for _ in 0..400 {
            found = std::fs::read_dir(&recordings).ok().and_then(|d| {
                d.flatten()
                    .map(|e| e.path())
                    .find(|p| p.to_string_lossy().ends_with("request.ndjson"))
            });
            if found.is_some() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        found.expect("a flight recording written on SIGUSR1")
    };
    let text_rec = std::fs::read_to_string(&recording).expect("read the recording");
    let parsed = cellguard::recording::Recording::parse(&text_rec).expect("a recording");
    assert!(
        parsed
            .header
            .latches
            .iter()
            .any(|l| l.cause.to_string() == "hand_above_head(cam0 body 1)"),
        "{:?}",
        parsed.header.latches
    );
    let transcript = cellguard::recording::replay(&parsed, None).expect("replay");
    assert!(
        transcript.contains("hand_above_head") && !transcript.contains("\"Resume\""),
        "{transcript}"
    );

    // 3. A reload disabling the pose stop while it is latched: accepted, deferred; still
    // stopped.
    let mut table: toml::Table = toml::from_str(&text).expect("toml");
    set(&mut table, "safety.pose_stop", "enabled", false.into());
    std::fs::write(&path, toml::to_string(&table).expect("toml")).expect("write config");
    second.sighup();
    let s = status_until(second.http, "reporting the reload deferred", |s| {
        s["config_deferred"] == true
    })
    .await;
    // Still stopped (a fault may outrank the pose stop for a moment on a loaded machine), the
    // pose latch still set.
    assert!(
        !state_is(&s, "normal")
            && !state_is(&s, "reduced_speed")
            && has_latch(&s, "pose: ")
            && s["config"]["last_reload_successful"] == true,
        "{} {:?} {}",
        s["state"],
        latches(&s),
        s["config"]
    );
    robot_never_moves(&sim, &q, Duration::from_secs(2), "after the reload").await;

    // 4. SIGKILL again, and the state file is corrupted: restarted latched ("state lost"),
    // still stopped, a reset needed.
    second.sigkill();
    camera.stop().await;
    std::fs::write(&file, "{\"format\":\"cellguard-latches\",\"vers").expect("corrupt");
    let third = spawn_cellguard(&path);
    let camera = third.camera(far);
    let s = inputs_fresh(third.http).await;
    assert!(
        has_latch(&s, "fault: latch_state_lost") && s["reset_required"] == true,
        "{:?}",
        latches(&s)
    );
    assert!(state_is(&s, "fault"), "{} {}", s["state"], s["cause"]);
    robot_never_moves(
        &sim,
        &q,
        Duration::from_secs(2),
        "after the lost state file",
    )
    .await;
    assert_not_moved(&sim, &q, "across the corrupt state file");

    // 5. The reset button releases it: the robot moves, and the log names the button.
    press_until(&sim, third.http, "reset the lost state", |s| {
        s["reset_required"] == false
    })
    .await;
    robot_until(&sim, "moving after the button reset", moving).await;
    let mut found = false;
    for _ in 0..100 {
        found = third.log_has(&[
            "operator reset accepted",
            "input:standard_digital_in[3]",
            "latch_state_lost",
        ]);
        if found {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(
        found,
        "no log line of the accepted button reset:\n{}",
        third
            .log
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .join("\n")
    );
    third.sigkill();
    camera.stop().await;
    let _ = tokio::task::spawn_blocking(move || sim.shutdown()).await;
    let _ = std::fs::remove_dir_all(dir);
}
