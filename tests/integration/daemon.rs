//! End to end: the daemon against the simulated UR controller and simulated cameras on
//! 127.0.0.1, real sockets and real protocols. Every test asserts what the ROBOT did (its
//! joint speeds and speed slider in the simulator), not only what cellguard says.
//!
//! Waits are for conditions with generous deadlines (a loaded 2-core machine), never fixed
//! sleeps standing in for an assertion; where a property must hold for a while (a latched
//! stop) it is watched continuously over that while.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::Path;
use std::process::{Child, Command as Process, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::watch;

use cellguard::app::{Daemon, DaemonOptions};
use cellguard::config::Config;
use cellguard::demo::{DEMO_CONFIG, sim_config_text};
use cellguard::sim::camera::{Scenario, SimCamera, SimCameraHandle, SimCameraOptions};
use cellguard::sim::robot::{SimPorts, SimRobot, SimRobotHandle, SimRobotOptions, SimState};
use cellguard::tasks::status::{StateEvent, Status};
use cellguard::telemetry::LogHandle;

use crate::util::{Proxy, http, start_daemon_with_camera, start_daemon_with_camera_at, temp_dir};

/// Deadline for any one awaited condition.
const WAIT: Duration = Duration::from_secs(40);

fn moving(s: &SimState) -> bool {
    s.qd.iter().any(|v| v.abs() > 0.02)
}

fn still(s: &SimState) -> bool {
    s.qd.iter().all(|v| v.abs() < 1e-3)
}

fn full_speed(s: &SimState) -> bool {
    moving(s) && s.target_speed_fraction > 0.98
}

fn reduced(s: &SimState) -> bool {
    moving(s) && s.target_speed_fraction < 0.95
}

async fn robot_until(
    sim: &SimRobotHandle,
    what: &str,
    pred: impl FnMut(&SimState) -> bool,
) -> SimState {
    let (state, ok) = sim.wait_for(WAIT, pred).await;
    assert!(
        ok,
        "the robot never became {what} within {WAIT:?}; last state: slider {:.3}, qd {:?}, runtime_state {}, program {:?}",
        state.target_speed_fraction, state.qd, state.runtime_state, state.program
    );
    state
}

/// Waits until the robot is at rest and stays at rest for a second (a momentary zero speed
/// between two waypoints is not a stop).
async fn robot_stops(sim: &SimRobotHandle, what: &str) {
    let deadline = tokio::time::Instant::now() + WAIT;
    loop {
        robot_until(sim, what, still).await;
        let (_, moved) = sim.wait_for(Duration::from_secs(1), moving).await;
        if !moved {
            return;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "the robot never stayed {what}"
        );
    }
}

/// Watches the robot for `span` and fails as soon as `bad` holds.
async fn robot_never(
    sim: &SimRobotHandle,
    span: Duration,
    what: &str,
    mut bad: impl FnMut(&SimState) -> bool,
) {
    let (state, happened) = sim.wait_for(span, |s| bad(s)).await;
    assert!(
        !happened,
        "the robot {what}: slider {:.3}, qd {:?}",
        state.target_speed_fraction, state.qd
    );
}

async fn status_until(
    status: &mut watch::Receiver<Arc<Status>>,
    what: &str,
    mut pred: impl FnMut(&Status) -> bool,
) -> Arc<Status> {
    let result = tokio::time::timeout(WAIT, async {
        loop {
            let current = Arc::clone(&status.borrow_and_update());
            if pred(&current) {
                return current;
            }
            if status.changed().await.is_err() {
                return current;
            }
        }
    })
    .await;
    match result {
        Ok(s) if pred(&s) => s,
        Ok(s) => panic!(
            "status never {what}; last: {} {:?}; state changes: {}",
            s.state,
            s.cause,
            history(&s)
        ),
        Err(_) => {
            let s = status.borrow();
            panic!(
                "status never {what} within {WAIT:?}; last: {} {:?}; state changes: {}",
                s.state,
                s.cause,
                history(&s)
            )
        }
    }
}

/// Waits until the status history holds a state change after `after_ms` that `pred` accepts,
/// and returns the first such. The history is kept by the daemon, so a state that came and
/// went while the test was descheduled still counts, and an earlier unrelated fault (a loaded
/// machine's watchdog trip) does not stand in for the one the test provokes.
async fn event_after(
    status: &mut watch::Receiver<Arc<Status>>,
    what: &str,
    after_ms: u64,
    pred: impl Fn(&StateEvent) -> bool,
) -> StateEvent {
    let s = status_until(status, what, |s| {
        s.events.iter().any(|e| e.t_ms > after_ms && pred(e))
    })
    .await;
    s.events
        .iter()
        .find(|e| e.t_ms > after_ms && pred(e))
        .cloned()
        .expect("the event the wait found")
}

fn camera_fault(e: &StateEvent) -> bool {
    e.state == "fault" && e.cause.as_deref().is_some_and(|c| c.contains("camera"))
}

/// The state changes a status snapshot remembers, for failure messages.
fn history(s: &Status) -> String {
    s.events
        .iter()
        .map(|e| format!("{}ms {} {:?}", e.t_ms, e.state, e.cause))
        .collect::<Vec<_>>()
        .join(", ")
}

/// What the robot did in each safety state, recorded from every simulator tick together with
/// the daemon's state at that moment. A test that waits for one momentary condition after
/// another races the scenario's clock: on a loaded machine a camera goes stale for a moment
/// (a legitimate `fault`, then a slow ramp back up), and the sequential waits can miss a whole
/// phase. The recorder sees every tick, so the assertions hold however the phases are timed.
#[derive(Debug, Default)]
struct Observed {
    full_speed_in_normal: bool,
    slowed_in_reduced_speed: bool,
    /// Longest run of consecutive standstill ticks inside `monitored_stop`.
    longest_still_in_stop: Duration,
    still_since: Option<std::time::Instant>,
    /// Moving in `normal` after having come to rest in `monitored_stop`.
    moving_in_normal_after_stop: bool,
}

impl Observed {
    fn record(&mut self, state: &str, robot: &SimState) {
        let now = std::time::Instant::now();
        match state {
            "normal" if full_speed(robot) => self.full_speed_in_normal = true,
            "reduced_speed" if reduced(robot) => self.slowed_in_reduced_speed = true,
            _ => {}
        }
        if state == "monitored_stop" && still(robot) {
            let since = *self.still_since.get_or_insert(now);
            self.longest_still_in_stop = self.longest_still_in_stop.max(now - since);
        } else {
            self.still_since = None;
        }
        if state == "normal"
            && moving(robot)
            && self.longest_still_in_stop >= Duration::from_secs(1)
        {
            self.moving_in_normal_after_stop = true;
        }
    }
}

/// A scenario: one camera as in the builtin library, one person on the -y axis.
fn scenario(name: &str, waypoints: &str, extra: &str) -> Scenario {
    let text = format!(
        r#"
name = "{name}"
description = "test"
duration_s = 120.0
loop = false

[[cameras]]
id = "cam0"
rate_hz = 30
joint_set = "kinect_v2_25"
pose = {{ x_m = 2.5, y_m = 1.0, z_m = 2.2, alpha_deg = 113.429, beta_deg = -37.403, gamma_deg = -165.254 }}
{extra_camera}

[[people]]
id = 1
height_m = 1.75
waypoints = {waypoints}
{extra}
"#,
        extra_camera = "",
    );
    Scenario::from_toml_str(&text, name).unwrap_or_else(|e| panic!("test scenario {name}: {e}"))
}

fn scenario_with_camera_events(name: &str, waypoints: &str, events: &str) -> Scenario {
    let text = format!(
        r#"
name = "{name}"
description = "test"
duration_s = 120.0
loop = false

[[cameras]]
id = "cam0"
rate_hz = 30
joint_set = "kinect_v2_25"
pose = {{ x_m = 2.5, y_m = 1.0, z_m = 2.2, alpha_deg = 113.429, beta_deg = -37.403, gamma_deg = -165.254 }}
events = {events}

[[people]]
id = 1
height_m = 1.75
waypoints = {waypoints}
"#
    );
    Scenario::from_toml_str(&text, name).unwrap_or_else(|e| panic!("test scenario {name}: {e}"))
}

const FAR: &str = "[{ x_m = 0.0, y_m = -4.5, t_s = 0.0 }]";

struct Cell {
    sim: SimRobotHandle,
    daemon: Daemon,
    camera: Option<SimCameraHandle>,
}

fn start_sim() -> SimRobotHandle {
    SimRobot::start(SimRobotOptions::default()).expect("sim-robot starts")
}

fn config_text(
    scenario: &Scenario,
    ports: &SimPorts,
    edit: impl FnOnce(String) -> String,
) -> String {
    let text = sim_config_text(DEMO_CONFIG, scenario, Some(ports)).expect("sim config");
    let text = set_key(&text, "http", "listen", "127.0.0.1:0".into());
    edit(text)
}

async fn start_cell(scenario: Scenario, edit: impl FnOnce(String) -> String) -> Cell {
    start_cell_on(start_sim(), scenario, edit).await
}

/// A cell on a simulator the test has already set up (fault modes, a pendant program).
async fn start_cell_on(
    sim: SimRobotHandle,
    scenario: Scenario,
    edit: impl FnOnce(String) -> String,
) -> Cell {
    let text = config_text(&scenario, &sim.ports(), edit);
    let (daemon, camera) = start_daemon_with_camera(&text, scenario).await;
    Cell {
        sim,
        daemon,
        camera: Some(camera),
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
        // The daemon's last word is a stop: the robot comes to rest and stays there.
        robot_stops(&self.sim, "still after shutdown").await;
        if let Some(camera) = self.camera.take() {
            camera.stop().await;
        }
        let sim = self.sim;
        let _ = tokio::task::spawn_blocking(move || sim.shutdown()).await;
    }
}

// ---- a tiny HTTP/1.1 client (blocking, run off the runtime) -------------------------------

async fn http_async(
    addr: SocketAddr,
    method: &'static str,
    path: &'static str,
    headers: Vec<(&'static str, String)>,
) -> (u16, String) {
    tokio::task::spawn_blocking(move || {
        let h: Vec<(&str, &str)> = headers.iter().map(|(k, v)| (*k, v.as_str())).collect();
        http(addr, method, path, &h)
    })
    .await
    .expect("http thread")
}

/// The content type `POST /api/reset` requires.
fn json_content() -> Vec<(&'static str, String)> {
    vec![("Content-Type", "application/json".to_owned())]
}

fn with_json(mut headers: Vec<(&'static str, String)>) -> Vec<(&'static str, String)> {
    headers.extend(json_content());
    headers
}

/// Parses Prometheus text exposition strictly enough to catch a malformed line: comments are
/// `# HELP name text` or `# TYPE name type`; samples are `name{labels} value`.
fn parse_prometheus(text: &str) -> Vec<(String, String, f64)> {
    let mut samples = Vec::new();
    for line in text.lines() {
        if line.is_empty() {
            continue;
        }
        if let Some(rest) = line.strip_prefix("# ") {
            let mut parts = rest.splitn(3, ' ');
            let kind = parts.next().unwrap_or("");
            let name = parts.next().unwrap_or("");
            assert!(matches!(kind, "HELP" | "TYPE"), "bad comment line {line:?}");
            assert!(
                name.starts_with("cellguard_"),
                "metric without prefix: {line:?}"
            );
            if kind == "TYPE" {
                let t = parts.next().unwrap_or("");
                assert!(
                    matches!(t, "counter" | "gauge" | "histogram" | "untyped" | "summary"),
                    "bad type {line:?}"
                );
            }
            continue;
        }
        let (series, value) = line
            .rsplit_once(' ')
            .unwrap_or_else(|| panic!("bad sample line {line:?}"));
        let (name, labels) = match series.split_once('{') {
            Some((n, l)) => {
                assert!(l.ends_with('}'), "bad labels {line:?}");
                (n, l.trim_end_matches('}'))
            }
            None => (series, ""),
        };
        assert!(
            name.chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == ':'),
            "bad metric name {line:?}"
        );
        let value: f64 = match value {
            "NaN" => f64::NAN,
            "+Inf" => f64::INFINITY,
            "-Inf" => f64::NEG_INFINITY,
            v => v.parse().unwrap_or_else(|_| panic!("bad value {line:?}")),
        };
        samples.push((name.to_owned(), labels.to_owned(), value));
    }
    samples
}

fn metric(samples: &[(String, String, f64)], name: &str, labels: &str) -> Option<f64> {
    samples
        .iter()
        .find(|(n, l, _)| n == name && l == labels)
        .map(|(_, _, v)| *v)
}

// ---- tests ---------------------------------------------------------------------------------

/// Far for 12 s (full speed), then into the slow zone for 10 s, into the stop zone for 10 s,
/// and away again. Each phase lasts several times the ramp and resume times, so that a camera
/// going stale for a moment on a loaded machine does not swallow a phase.
const APPROACH: &str = "[
  { x_m = 0.0, y_m = -4.5, t_s = 0.0 },
  { x_m = 0.0, y_m = -4.5, t_s = 12.0 },
  { x_m = 0.0, y_m = -1.5, speed_mps = 0.6 },
  { x_m = 0.0, y_m = -1.5, t_s = 27.0 },
  { x_m = 0.0, y_m = -0.3, speed_mps = 0.5 },
  { x_m = 0.0, y_m = -0.3, t_s = 39.0 },
  { x_m = 0.0, y_m = -4.5, speed_mps = 1.0 },
]";

/// Sets `section.key = value` in a config text (`section` may be dotted: `safety.pose_stop`).
fn set_key(text: &str, section: &str, key: &str, value: toml::Value) -> String {
    let mut table: toml::Table = toml::from_str(text).expect("config is TOML");
    let mut current = &mut table;
    for part in section.split('.') {
        current = current
            .entry(part)
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .expect("section is a table");
    }
    current.insert(key.to_owned(), value);
    toml::to_string(&table).expect("serialize")
}

async fn approach_slows_stops_and_resumes(law: &str) {
    let recordings = temp_dir(&format!("recordings-{law}"));
    let _ = std::fs::remove_dir_all(&recordings);
    let dir = recordings.display().to_string();
    let law_owned = law.to_owned();
    let cell = start_cell(scenario("approach", APPROACH, ""), move |t| {
        let t = set_key(&t, "safety", "law", law_owned.into());
        let t = set_key(&t, "recording", "enabled", true.into());
        set_key(&t, "recording", "dir", dir.into())
    })
    .await;
    let observed = std::sync::Mutex::new(Observed::default());
    let done = AtomicBool::new(false);
    let daemon_state = cell.daemon.status.clone();
    let recorder = cell.sim.wait_for(Duration::from_secs(300), |robot| {
        let state = daemon_state.borrow().state.clone();
        if let Ok(mut o) = observed.lock() {
            o.record(&state, robot);
        }
        done.load(Ordering::Relaxed)
    });
    let expected_cause = if law == "zones" {
        "separation_below_stop_distance"
    } else {
        "separation_below_protective_distance"
    };
    let flow = async {
        let mut status = cell.daemon.status.clone();
        // The status keeps its last state changes, so a stop that came and went while this
        // task was descheduled is still seen.
        let stopped = status_until(&mut status, "in monitored_stop", |s| {
            s.events.iter().any(|e| e.state == "monitored_stop")
        })
        .await;
        let stop = stopped
            .events
            .iter()
            .find(|e| e.state == "monitored_stop")
            .cloned()
            .expect("a monitored_stop event");
        assert_eq!(
            stop.cause.as_deref(),
            Some(expected_cause),
            "stopped for the wrong reason; state changes: {}",
            history(&stopped)
        );
        assert_eq!(stopped.zones.law, law);
        // The flight recorder wrote the inputs that led to the stop; the file parses as a
        // recording of the running config.
        let mut written = None;
        until("a flight recording written", || {
            written = std::fs::read_dir(&recordings).ok().and_then(|entries| {
                entries
                    .flatten()
                    .map(|e| e.path())
                    .find(|p| p.extension().is_some_and(|x| x == "ndjson"))
            });
            written.is_some()
        })
        .await;
        let text = std::fs::read_to_string(written.expect("recording")).expect("read recording");
        let recording = cellguard::recording::Recording::parse(&text).expect("recording parses");
        assert_eq!(recording.header.config_sha256, stopped.config.sha256);
        assert!(!recording.events.is_empty());
        // Back to normal after the stop, and the robot observed moving again in it.
        let resumed = status_until(&mut status, "back to normal after the stop", |s| {
            s.state == "normal"
                && s.events
                    .iter()
                    .any(|e| e.t_ms > stop.t_ms && e.state == "normal")
        })
        .await;
        let deadline = tokio::time::Instant::now() + WAIT;
        loop {
            let summary = match observed.lock() {
                Ok(o) if o.moving_in_normal_after_stop => break,
                Ok(o) => format!("{o:?}"),
                Err(_) => "poisoned".to_owned(),
            };
            assert!(
                tokio::time::Instant::now() < deadline,
                "the robot never moved again in normal after resting in the stop: {summary}; \
                 state changes: {}",
                history(&status.borrow())
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        done.store(true, Ordering::Relaxed);
        resumed
    };
    let ((_, recorder_ran), resumed) = tokio::join!(recorder, flow);
    assert!(recorder_ran, "the recorder stopped before the test ended");
    {
        let o = observed.lock().expect("observations");
        let changes = history(&resumed);
        assert!(
            o.full_speed_in_normal,
            "never at full speed in normal; state changes: {changes}"
        );
        assert!(
            o.slowed_in_reduced_speed,
            "never slowed in reduced_speed; state changes: {changes}"
        );
        assert!(
            o.longest_still_in_stop >= Duration::from_secs(1),
            "never at rest for a second in monitored_stop (longest {:?}); state changes: {changes}",
            o.longest_still_in_stop
        );
    }
    cell.stop().await;
    let _ = std::fs::remove_dir_all(&recordings);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn zones_approach_slows_stops_and_resumes() {
    approach_slows_stops_and_resumes("zones").await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn iso15066_approach_slows_stops_and_resumes() {
    approach_slows_stops_and_resumes("iso15066").await;
}

/// At 4.5 m; raises the right hand at 8 s for 2 s.
const HAND: &str = "poses = [
  { t_s = 8.0, right = \"raised\", blend_s = 0.3 },
  { t_s = 10.0, right = \"down\", blend_s = 0.3 },
]";

/// The pose stop's latch is held (the state may be `fault` for a moment on a loaded machine, a
/// stale camera outranks the pose stop, but the latch stays).
fn assert_pose_latched(s: &Status) {
    assert!(
        s.latches.iter().any(|l| l.kind == "pose" && l.manual),
        "the pose stop is not latched: {:?}; state changes: {}",
        s.latches,
        history(s)
    );
}

/// Posts an operator reset until the core accepts it. A reset given while a fault that
/// releases by itself is present is refused ("the fault is still present"); on a loaded
/// machine a camera goes stale for a moment, so a refusal is retried a few times.
async fn reset_until_accepted(addr: SocketAddr, headers: Vec<(&'static str, String)>) {
    let mut last = String::new();
    for _ in 0..10 {
        let (code, body) = http_async(addr, "POST", "/api/reset", headers.clone()).await;
        assert_eq!(code, 200, "{body}");
        if body.contains("\"result\":\"accepted\"") {
            return;
        }
        last = body;
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    panic!("the reset was never accepted; last answer: {last}");
}

async fn hand_raise_latches_until_reset(token: Option<&str>) {
    let token_owned = token.map(str::to_owned);
    let cell = start_cell(scenario("hand", FAR, HAND), move |t| {
        let t = set_key(&t, "safety.restart", "pose_stop", "manual".into());
        match token_owned {
            Some(tok) => set_key(&t, "http", "reset_token", tok.into()),
            None => t,
        }
    })
    .await;
    let mut status = cell.daemon.status.clone();
    robot_until(&cell.sim, "at full speed", full_speed).await;
    status_until(&mut status, "in pose_stop", |s| {
        s.events.iter().any(|e| e.state == "pose_stop")
    })
    .await;
    robot_stops(&cell.sim, "still").await;
    // Latched: the hand goes down at 10 s; the robot must stay stopped without a reset, well past
    // the resume delay.
    robot_never(
        &cell.sim,
        Duration::from_secs(6),
        "moved while the pose stop was latched",
        moving,
    )
    .await;
    assert_pose_latched(&cell.daemon.status.borrow());
    let addr = cell.daemon.http_addr;
    // F9: what an auto-submitted form on another page sends, and a reset without the JSON
    // content type: both 403 and the robot stays stopped.
    let (code, body) = http_async(
        addr,
        "POST",
        "/api/reset",
        vec![
            ("Origin", "http://attacker.example".to_owned()),
            (
                "Content-Type",
                "application/x-www-form-urlencoded".to_owned(),
            ),
        ],
    )
    .await;
    assert_eq!(code, 403, "cross-origin form post: {body}");
    let (code, body) = http_async(addr, "POST", "/api/reset", vec![]).await;
    assert_eq!(code, 403, "reset without a content type: {body}");
    robot_never(
        &cell.sim,
        Duration::from_secs(2),
        "moved after a forbidden reset",
        moving,
    )
    .await;
    assert_pose_latched(&cell.daemon.status.borrow());
    if let Some(token) = token {
        let (code, _) = http_async(addr, "POST", "/api/reset", json_content()).await;
        assert_eq!(code, 401, "reset without the token was not refused");
        let (code, _) = http_async(
            addr,
            "POST",
            "/api/reset",
            with_json(vec![("Authorization", "Bearer wrong-token-x".to_owned())]),
        )
        .await;
        assert_eq!(code, 401, "reset with a wrong token was not refused");
        robot_never(
            &cell.sim,
            Duration::from_secs(2),
            "moved after a refused reset",
            moving,
        )
        .await;
        // The controller's answer: the core released the pose latch.
        reset_until_accepted(
            addr,
            with_json(vec![("Authorization", format!("Bearer {token}"))]),
        )
        .await;
    } else {
        reset_until_accepted(addr, json_content()).await;
    }
    robot_until(&cell.sim, "moving after the reset", moving).await;
    cell.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hand_raise_latches_a_pose_stop_until_an_authorized_reset() {
    hand_raise_latches_until_reset(Some("operator-token-42")).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hand_raise_latches_a_pose_stop_until_a_reset_without_token() {
    hand_raise_latches_until_reset(None).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_silent_or_garbled_camera_stops_the_robot_until_it_recovers() {
    let events = "[
  { kind = \"silence\", from_s = 10.0, to_s = 13.0 },
  { kind = \"bad_frames\", from_s = 22.0, to_s = 25.0, bad = \"malformed_json\" },
]";
    let cell = start_cell(scenario_with_camera_events("faults", FAR, events), |t| t).await;
    let mut status = cell.daemon.status.clone();
    let mut after_ms = 0;
    for fault in ["silence", "garbage"] {
        robot_until(
            &cell.sim,
            &format!("at full speed before the {fault}"),
            full_speed,
        )
        .await;
        let faulted = event_after(
            &mut status,
            &format!("in a camera fault during the {fault}"),
            after_ms,
            camera_fault,
        )
        .await;
        robot_stops(&cell.sim, &format!("still during the {fault}")).await;
        let out = event_after(
            &mut status,
            &format!("out of fault after the {fault}"),
            faulted.t_ms,
            |e| e.state != "fault",
        )
        .await;
        after_ms = out.t_ms;
    }
    robot_until(&cell.sim, "moving after the faults", moving).await;
    // The garbage is counted as rejected frames. (Polled: on a loaded machine the fault the
    // loop saw may have been a momentary stale camera before the garbage began.)
    let deadline = tokio::time::Instant::now() + WAIT;
    loop {
        let (code, body) = http_async(cell.daemon.http_addr, "GET", "/metrics", vec![]).await;
        assert_eq!(code, 200);
        let rejected = parse_prometheus(&body)
            .iter()
            .filter(|(n, l, _)| {
                n == "cellguard_frames_rejected_total" && l.contains("camera=\"cam0\"")
            })
            .map(|(_, _, v)| *v)
            .sum::<f64>();
        if rejected > 0.0 {
            break;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "garbage was not counted as rejected"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    cell.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_frozen_camera_stops_the_robot_until_it_recovers() {
    // A person standing still far away: only the simulated tracker jitter tells a live
    // tracker from the frozen one (same scene, new seq, fresh capture time) from 10 to 13 s.
    let events = "[{ kind = \"freeze\", from_s = 10.0, to_s = 13.0 }]";
    let cell = start_cell(scenario_with_camera_events("frozen", FAR, events), |t| t).await;
    let mut status = cell.daemon.status.clone();
    robot_until(&cell.sim, "at full speed before the freeze", full_speed).await;
    let faulted = event_after(
        &mut status,
        "in a camera fault during the freeze",
        0,
        camera_fault,
    )
    .await;
    robot_stops(&cell.sim, "still during the freeze").await;
    event_after(
        &mut status,
        "out of fault after the freeze",
        faulted.t_ms,
        |e| e.state != "fault",
    )
    .await;
    robot_until(&cell.sim, "moving after the freeze", moving).await;
    let (code, body) = http_async(cell.daemon.http_addr, "GET", "/metrics", vec![]).await;
    assert_eq!(code, 200);
    let frozen = parse_prometheus(&body)
        .iter()
        .filter(|(n, l, _)| {
            n == "cellguard_frames_rejected_total"
                && l.contains("camera=\"cam0\"")
                && l.contains("reason=\"frozen\"")
        })
        .map(|(_, _, v)| *v)
        .sum::<f64>();
    assert!(frozen > 0.0, "the freeze was not counted as frozen");
    cell.stop().await;
}

/// Someone else ends cellguard's task program while the robot may move (here the pendant's
/// stop; the robot's RTDE watchdog on a loaded host does the same). The link does not restart
/// it by itself: the core faults with `robot_program_ended`, and the demo's restart policy
/// (`robot_fault = "auto"`) then sends it again after the resume delay. Before this, the
/// state said `normal` while the arm stood still for good.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_task_program_ended_by_someone_else_faults_and_restarts_only_through_the_policy() {
    let cell = start_cell(scenario("far", FAR, ""), |t| t).await;
    let mut status = cell.daemon.status.clone();
    robot_until(&cell.sim, "at full speed", full_speed).await;
    let ended = |s: &Status| {
        s.events.iter().any(|e| {
            e.state == "fault" && e.cause.as_deref() == Some("robot_program_ended(cellguard_task)")
        })
    };
    // A stop that lands between two waypoints ends a program that had finished anyway, and the
    // link sends the next one: press stop again until one ends a program on its way.
    let mut pressed = 0;
    let faulted = loop {
        assert_eq!(cell.sim.control("stop"), "ok");
        pressed += 1;
        let seen = tokio::time::timeout(Duration::from_secs(5), async {
            loop {
                let current = Arc::clone(&status.borrow_and_update());
                if ended(&current) || status.changed().await.is_err() {
                    return current;
                }
            }
        })
        .await;
        match seen {
            Ok(s) if ended(&s) => break s,
            _ => assert!(
                pressed < 8,
                "no fault(robot_program_ended) after {pressed} stops; state changes: {}",
                history(&status.borrow())
            ),
        }
    };
    let fault_at = faulted
        .events
        .iter()
        .rev()
        .find(|e| e.cause.as_deref() == Some("robot_program_ended(cellguard_task)"))
        .map(|e| e.t_ms)
        .expect("the fault event");
    status_until(&mut status, "back to normal after the fault", |s| {
        s.state == "normal"
            && s.events
                .iter()
                .any(|e| e.t_ms > fault_at && e.state == "normal")
    })
    .await;
    robot_until(&cell.sim, "at full speed again", full_speed).await;
    cell.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_link_drop_faults_and_motion_waits_for_fresh_state_after_reconnect() {
    let sim = start_sim();
    let rtde = Proxy::start(sim.ports().rtde).await;
    let script = Proxy::start(sim.ports().secondary).await;
    let dashboard = Proxy::start(sim.ports().dashboard).await;
    let mut ports = sim.ports();
    ports.rtde = rtde.addr;
    ports.secondary = script.addr;
    ports.dashboard = dashboard.addr;
    let scenario = scenario("link", FAR, "");
    let text = config_text(&scenario, &ports, |t| t);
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
    let camera = SimCamera::start(SimCameraOptions {
        scenario,
        connect: daemon.skeleton_addr,
        depth: None,
        camera_id: None,
        token: None,
    })
    .expect("camera");
    let cell = Cell {
        sim,
        daemon,
        camera: Some(camera),
    };
    let mut status = cell.daemon.status.clone();
    robot_until(&cell.sim, "at full speed", full_speed).await;

    for proxy in [&rtde, &script, &dashboard] {
        proxy.cut();
    }
    // With cellguard's heartbeat gone the controller's watchdog stops the program by itself.
    robot_stops(&cell.sim, "still after the link drop").await;
    let s = status_until(&mut status, "in fault for the link", |s| s.state == "fault").await;
    assert!(
        !s.robot.connected || s.cause.as_deref().is_some_and(|c| c.contains("robot")),
        "{s:?}"
    );

    for proxy in [&rtde, &script, &dashboard] {
        proxy.restore();
    }
    status_until(&mut status, "reconnected", |s| s.robot.connected).await;
    // No motion while cellguard is still in fault or startup: every moment the robot moves,
    // cellguard must already be out of fault.
    let daemon_status = cell.daemon.status.clone();
    let (state, ok) = cell
        .sim
        .wait_for(WAIT, |s| {
            if moving(s) {
                let st = daemon_status.borrow();
                assert!(
                    st.state != "fault" && st.state != "startup",
                    "the robot moved while cellguard was in {}",
                    st.state
                );
                true
            } else {
                false
            }
        })
        .await;
    assert!(
        ok,
        "the robot did not resume after the link returned: {:?}",
        state.qd
    );
    cell.stop().await;
}

// ---- the real binary ------------------------------------------------------------------------

struct Process_ {
    child: Child,
    http: SocketAddr,
    log: Arc<std::sync::Mutex<Vec<String>>>,
}

fn spawn_cellguard(config_path: &Path) -> Process_ {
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
    let log = Arc::new(std::sync::Mutex::new(Vec::new()));
    let (addr_tx, addr_rx) = std::sync::mpsc::channel();
    let log2 = Arc::clone(&log);
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if line.contains("cellguard ready")
                && let Some(addr) = line
                    .split_whitespace()
                    .find_map(|w| w.strip_prefix("http="))
                    .and_then(|a| a.parse::<SocketAddr>().ok())
            {
                let _ = addr_tx.send(addr);
            }
            log2.lock().unwrap_or_else(|p| p.into_inner()).push(line);
        }
    });
    let http = addr_rx.recv_timeout(WAIT).unwrap_or_else(|_| {
        let _ = child.kill();
        panic!(
            "cellguard did not report ready:\n{}",
            log.lock().unwrap_or_else(|p| p.into_inner()).join("\n")
        )
    });
    Process_ { child, http, log }
}

impl Process_ {
    fn log_contains(&self, needle: &str) -> bool {
        self.log
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .iter()
            .any(|l| l.contains(needle))
    }

    fn signal(&self, name: &str) {
        let status = Process::new("kill")
            .arg(format!("-{name}"))
            .arg(self.child.id().to_string())
            .status()
            .expect("run kill");
        assert!(status.success());
    }
}

impl Drop for Process_ {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

async fn until(what: &str, mut check: impl FnMut() -> bool) {
    let deadline = tokio::time::Instant::now() + WAIT;
    while !check() {
        assert!(
            tokio::time::Instant::now() < deadline,
            "never {what} within {WAIT:?}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

async fn scrape(addr: SocketAddr) -> Vec<(String, String, f64)> {
    let (code, body) = http_async(addr, "GET", "/metrics", vec![]).await;
    assert_eq!(code, 200);
    parse_prometheus(&body)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_daemon_process_reloads_on_sighup_and_the_robot_survives_sigkill() {
    let sim = start_sim();
    let scenario = scenario("process", FAR, "");
    let dir = temp_dir("process");
    // The daemon reads `dir/cellguard.toml`, a symlink into `dir/real/`: it watches `dir`, so
    // edits of the target made in place are seen only through SIGHUP, which is what this test
    // is about (the directory watch has its own test in tasks::reload).
    let path = dir.join("cellguard.toml");
    let real = dir.join("real");
    std::fs::create_dir_all(&real).expect("real dir");
    let target = real.join("actual.toml");
    let good = config_text(&scenario, &sim.ports(), |t| t);
    std::fs::write(&target, &good).expect("write config");
    let _ = std::fs::remove_file(&path);
    std::os::unix::fs::symlink(&target, &path).expect("symlink");
    let process = spawn_cellguard(&path);
    // The camera needs the daemon's skeleton port: the daemon listens on a free port, read it
    // from /api/status? No: the config's sensors listen on port 0, so take it from the log.
    let skeleton: SocketAddr = {
        let mut found = None;
        until("the skeleton address logged", || {
            found = process
                .log
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .iter()
                .find_map(|l| {
                    l.split_whitespace()
                        .find_map(|w| w.strip_prefix("skeleton="))
                        .and_then(|a| a.parse().ok())
                });
            found.is_some()
        })
        .await;
        found.expect("skeleton address")
    };
    let camera = SimCamera::start(SimCameraOptions {
        scenario,
        connect: skeleton,
        depth: None,
        camera_id: None,
        token: None,
    })
    .expect("camera");
    robot_until(&sim, "at full speed", full_speed).await;

    // /metrics parses as Prometheus text and carries the spec names.
    let samples = scrape(process.http).await;
    for name in [
        "cellguard_state",
        "cellguard_speed_fraction",
        "cellguard_min_separation_meters",
        "cellguard_protective_separation_meters",
        "cellguard_frames_total",
        "cellguard_camera_frame_age_seconds",
        "cellguard_decision_latency_seconds_bucket",
        "cellguard_capture_latency_seconds_bucket",
        "cellguard_robot_connected",
        "cellguard_robot_state_age_seconds",
        "cellguard_config_reloads_total",
        "cellguard_config_last_reload_successful",
    ] {
        assert!(
            samples.iter().any(|(n, _, _)| n == name),
            "/metrics lacks {name}"
        );
    }
    assert_eq!(
        metric(&samples, "cellguard_state", "state=\"normal\""),
        Some(1.0)
    );
    assert_eq!(metric(&samples, "cellguard_robot_connected", ""), Some(1.0));
    assert!(metric(&samples, "cellguard_frames_total", "camera=\"cam0\"").is_some_and(|v| v > 0.0));

    // SIGHUP with an invalid file: the old config stays, the metric and the log say so.
    std::fs::write(
        &target,
        set_key(&good, "safety.zones", "stop_distance_m", (-3.0).into()),
    )
    .expect("write");
    process.signal("HUP");
    let mut last;
    let addr = process.http;
    let deadline = tokio::time::Instant::now() + WAIT;
    loop {
        last = scrape(addr).await;
        if metric(
            &last,
            "cellguard_config_reloads_total",
            "result=\"failure\"",
        ) == Some(1.0)
        {
            break;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "the failed reload was not counted"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert_eq!(
        metric(&last, "cellguard_config_last_reload_successful", ""),
        Some(0.0)
    );
    until("the rejected reload logged", || {
        process.log_contains("sighup") && process.log_contains("safety.zones.stop_distance_m")
    })
    .await;
    let (code, body) = http_async(addr, "GET", "/api/status", vec![]).await;
    assert_eq!(code, 200);
    let status: Status = serde_json::from_str(&body).expect("status json");
    assert_eq!(
        status.config.sha256,
        cellguard::config::sha256_hex(good.as_bytes()),
        "the running config changed"
    );
    assert!(!status.config.last_reload_successful);
    robot_never(
        &sim,
        Duration::from_secs(2),
        "was slowed after a rejected reload",
        |s| s.target_speed_fraction < 0.98,
    )
    .await;

    // A valid tighter file applies at once: the person at 4.5 m is now inside the slow zone.
    std::fs::write(
        &target,
        set_key(&good, "safety.zones", "slow_distance_m", 8.0.into()),
    )
    .expect("write");
    process.signal("HUP");
    robot_until(&sim, "slowed by the tighter config", reduced).await;
    let samples = scrape(addr).await;
    assert_eq!(
        metric(&samples, "cellguard_config_last_reload_successful", ""),
        Some(1.0)
    );
    assert_eq!(
        metric(
            &samples,
            "cellguard_config_reloads_total",
            "result=\"success\""
        ),
        Some(2.0)
    );

    // SIGKILL: nothing of cellguard runs any more; the controller's RTDE watchdog stops the
    // program because the heartbeat register is no longer refreshed.
    let mut process = process;
    process.child.kill().expect("sigkill");
    let _ = process.child.wait();
    robot_stops(&sim, "still after SIGKILL").await;
    assert_ne!(
        sim.state().runtime_state,
        2,
        "the program is still playing after cellguard died"
    );
    camera.stop().await;
    let _ = tokio::task::spawn_blocking(move || sim.shutdown()).await;
    let _ = std::fs::remove_dir_all(dir);
}

/// Issue 10: another writer wins the speed slider (a second RTDE client, a fieldbus). The
/// readback check faults the daemon with both values, the robot stops, and it resumes only
/// once the slider follows cellguard again.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slider_override_faults_and_stops_the_robot_until_it_follows_again() {
    let cell = start_cell(scenario("far", FAR, ""), |t| t).await;
    let mut status = cell.daemon.status.clone();
    robot_until(&cell.sim, "at full speed", full_speed).await;
    assert_eq!(cell.sim.control("slider pin 0.6"), "ok");
    let faulted = status_until(&mut status, "in fault(slider_not_effective)", |s| {
        s.state == "fault"
            && s.cause
                .as_deref()
                .is_some_and(|c| c.starts_with("slider_not_effective"))
    })
    .await;
    // Both values in the cause (the commanded one is wherever the ramp was).
    let cause = faulted.cause.as_deref().unwrap_or_default();
    assert!(
        cause.starts_with("slider_not_effective(commanded 0.")
            || cause.starts_with("slider_not_effective(commanded 1,"),
        "{cause}"
    );
    assert!(cause.ends_with(", robot 0.6)"), "{cause}");
    robot_stops(&cell.sim, "still while the slider is overridden").await;
    assert_eq!(cell.sim.control("slider unpin"), "ok");
    robot_until(&cell.sim, "moving again", moving).await;
    status_until(&mut status, "back to normal", |s| s.state == "normal").await;
    cell.stop().await;
}

/// Bind, then spawn: a listener that cannot be bound ends the start with its reason before any
/// task runs, so the robot link never opens (nothing talks to the robot of a daemon that
/// failed to start).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_port_in_use_fails_the_start_before_any_task_runs() {
    let mut robot = Vec::new();
    for _ in 0..5 {
        robot.push(TcpListener::bind("127.0.0.1:0").await.expect("robot port"));
    }
    let addr = |i: usize| robot[i].local_addr().expect("robot addr");
    let ports = SimPorts {
        dashboard: addr(0),
        primary: addr(1),
        secondary: addr(2),
        realtime: addr(3),
        rtde: addr(4),
        control: None,
    };
    let taken = TcpListener::bind("127.0.0.1:0").await.expect("taken port");
    let taken_addr = taken.local_addr().expect("taken addr");
    let text = config_text(&scenario("port_in_use", FAR, ""), &ports, |text| {
        set_key(
            &text,
            "sensors",
            "skeleton_listen",
            taken_addr.to_string().into(),
        )
    });
    let config =
        Config::from_toml_str(&text).unwrap_or_else(|e| panic!("{}", e.problem_lines().join("\n")));
    let err = Daemon::start(DaemonOptions {
        config,
        config_path: None,
        http_listen: None,
        log: LogHandle::inert(),
        systemd_watchdog: false,
    })
    .await
    .expect_err("a taken skeleton port must fail the start");
    assert!(
        format!("{err:#}").contains("binding the sensor listeners"),
        "{err:#}"
    );
    // Generous: a spawned robot task would connect within milliseconds.
    for listener in &robot {
        let accepted = tokio::time::timeout(Duration::from_secs(2), listener.accept()).await;
        assert!(
            accepted.is_err(),
            "a daemon that failed to start connected to the robot at {:?}",
            listener.local_addr()
        );
    }
}

/// Issue 10: an e-Series in local control refuses cellguard's stops (dashboard and script
/// ports). The daemon holds the robot stopped with a cause that says why, and starts only once
/// the pendant is switched to remote control.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn local_control_keeps_the_robot_stopped_with_a_clear_cause() {
    let sim = start_sim();
    assert_eq!(sim.control("remote off"), "ok");
    let cell = start_cell_on(sim, scenario("far", FAR, ""), |t| t).await;
    let mut status = cell.daemon.status.clone();
    status_until(&mut status, "in fault(robot_not_in_remote_control)", |s| {
        s.state == "fault" && s.cause.as_deref() == Some("robot_not_in_remote_control")
    })
    .await;
    robot_never(
        &cell.sim,
        Duration::from_secs(3),
        "moved in local mode",
        moving,
    )
    .await;
    assert_eq!(cell.sim.control("remote on"), "ok");
    robot_until(&cell.sim, "moving in remote control", moving).await;
    status_until(&mut status, "normal", |s| s.state == "normal").await;
    assert!(
        cell.daemon
            .robot_stats()
            .mode_changes
            .load(Ordering::Relaxed)
            >= 1
    );
    cell.stop().await;
}

/// Issue 10: a program cellguard sends must be seen running. The controller starts
/// discarding what arrives on the script port (`discard_scripts`): the next task program
/// never runs, and instead of standing still under `normal` the cell faults with
/// `program_not_effective`, and runs again through the restart policy once programs arrive.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_task_program_not_seen_running_faults_with_program_not_effective() {
    let cell = start_cell(scenario("far", FAR, ""), |t| t).await;
    let mut status = cell.daemon.status.clone();
    robot_until(&cell.sim, "at full speed", full_speed).await;
    let states = cell.daemon.robot_stats();
    assert!(
        states.script_states.load(Ordering::Relaxed) > 0,
        "the script socket's robot state is decoded"
    );
    assert_eq!(cell.sim.control("discard_scripts on"), "ok");
    let cause = "program_not_effective(cellguard_task: not seen running 1.0 s after it was sent)";
    let faulted = status_until(&mut status, "in fault(program_not_effective)", |s| {
        s.events
            .iter()
            .any(|e| e.state == "fault" && e.cause.as_deref() == Some(cause))
    })
    .await;
    let fault_at = faulted
        .events
        .iter()
        .rev()
        .find(|e| e.cause.as_deref() == Some(cause))
        .map(|e| e.t_ms)
        .expect("the fault event");
    assert_eq!(cell.sim.control("discard_scripts off"), "ok");
    status_until(&mut status, "back to normal after the fault", |s| {
        s.state == "normal"
            && s.events
                .iter()
                .any(|e| e.t_ms > fault_at && e.state == "normal")
    })
    .await;
    robot_until(&cell.sim, "at full speed again", full_speed).await;
    assert_eq!(states.script_decode_errors.load(Ordering::Relaxed), 0);
    cell.stop().await;
}

/// Counts level changes of standard digital output `n` on the simulated robot until there
/// are `edges` of them (a deadline, not a window: the rate is a benchmark, not a test).
async fn output_toggles(sim: &SimRobotHandle, n: u32, edges: usize) -> bool {
    let mut last = None;
    let mut seen = 0;
    let (_, ok) = sim
        .wait_for(WAIT, |s| {
            let level = s.digital_outputs & (1 << n) != 0;
            if last.is_some_and(|l| l != level) {
                seen += 1;
            }
            last = Some(level);
            seen >= edges
        })
        .await;
    ok
}

/// Issue 10: the permit output (a robot digital output for a timing relay or safety PLC)
/// pulses while the core allows motion and stays low while it stops: here the pendant is
/// switched to local mode (a fault) and back.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_permit_output_pulses_while_motion_is_allowed_and_stays_low_when_stopped() {
    let cell = start_cell(scenario("far", FAR, ""), |t| {
        set_key(&t, "robot", "permit_output", 3.into())
    })
    .await;
    let mut status = cell.daemon.status.clone();
    status_until(&mut status, "normal", |s| s.state == "normal").await;
    robot_until(&cell.sim, "at full speed", full_speed).await;
    assert!(
        output_toggles(&cell.sim, 3, 6).await,
        "the permit output does not pulse while the robot may move"
    );
    assert_eq!(cell.sim.control("remote off"), "ok");
    status_until(&mut status, "in fault", |s| s.state == "fault").await;
    let permit = |s: &SimState| s.digital_outputs & (1 << 3) != 0;
    let (_, ok) = cell.sim.wait_for(WAIT, |s| !permit(s)).await;
    assert!(ok, "the permit output is not low after the stop");
    robot_never(
        &cell.sim,
        Duration::from_secs(2),
        "pulsed the permit output while stopped",
        permit,
    )
    .await;
    assert_eq!(cell.sim.control("remote on"), "ok");
    status_until(&mut status, "normal again", |s| s.state == "normal").await;
    assert!(
        output_toggles(&cell.sim, 3, 4).await,
        "the permit output does not pulse again after the resume"
    );
    cell.stop().await;
}

/// Issue 10, robot identity: a UR10e where the config says `ur10`. The dashboard answers
/// `UR10` for both, so only the TCP check tells them apart: `actual_TCP_pose` is not FK(q)
/// with the config's model and tool. The daemon holds the robot stopped and `/api/status`
/// names both positions.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_that_is_not_the_configs_is_robot_mismatch_in_api_status() {
    let sim = SimRobot::start(SimRobotOptions {
        model: "ur10e".into(),
        ..SimRobotOptions::default()
    })
    .expect("sim-robot starts");
    let cell = start_cell_on(sim, scenario("far", FAR, ""), |t| t).await;
    let mut status = cell.daemon.status.clone();
    let faulted = status_until(&mut status, "in fault(robot_mismatch)", |s| {
        s.state == "fault"
            && s.cause
                .as_deref()
                .is_some_and(|c| c.starts_with("robot_mismatch(tcp: config FK(q)"))
    })
    .await;
    let cause = faulted.cause.clone().unwrap_or_default();
    assert!(
        cause.contains("robot actual_TCP_pose [") && cause.contains(" mm apart)"),
        "{cause}"
    );
    let (code, body) = http_async(cell.daemon.http_addr, "GET", "/api/status", vec![]).await;
    assert_eq!(code, 200, "{body}");
    let json: serde_json::Value = serde_json::from_str(&body).expect("status is JSON");
    assert_eq!(json["state"], "fault", "{body}");
    assert_eq!(json["cause"].as_str(), Some(cause.as_str()), "{body}");
    robot_never(
        &cell.sim,
        Duration::from_secs(2),
        "moved with another robot's kinematics",
        moving,
    )
    .await;
    cell.stop().await;
}

/// Issue 10: a refused `pause` (supervise style) is a fault whose cause carries the
/// controller's exact reply, and the ladder stops the pendant program with `stopj`. Prints the
/// controller time from the refusal to standstill (docs/benchmarks.md, "Stop verification").
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_refused_pause_faults_with_the_reply_and_escalates_to_standstill() {
    let sim = start_sim();
    assert_eq!(sim.control("refuse_pause on"), "ok");
    // Long moves: the arm is at speed whenever cellguard's pause comes.
    let program = "def customer():\n  movej([4.0, -1.57, 1.57, -1.57, -1.57, 0.0], a=1.4, v=0.8)\n  movej([-4.0, -1.57, 1.57, -1.57, -1.57, 0.0], a=1.4, v=0.8)\nend";
    assert_eq!(sim.control(&format!("program {program}")), "ok");
    robot_until(&sim, "running the pendant program", moving).await;
    let cell = start_cell_on(sim, scenario("far", FAR, ""), |t| {
        let mut table: toml::Table = toml::from_str(&t).expect("config is TOML");
        let robot = table
            .get_mut("robot")
            .and_then(|r| r.as_table_mut())
            .expect("[robot]");
        robot.remove("task");
        robot.insert("control_style".into(), "supervise".into());
        toml::to_string(&table).expect("serialize")
    })
    .await;
    let stats = cell.daemon.robot_stats();
    let mut status = cell.daemon.status.clone();
    // The startup stop pauses the PLAYING pendant program: refused.
    let (refused, ok) = cell
        .sim
        .wait_for(WAIT, |_| stats.refusals.load(Ordering::Relaxed) > 0)
        .await;
    assert!(ok, "no refusal");
    let faulted = status_until(&mut status, "in fault(command_refused)", |s| {
        s.state == "fault"
            && s.cause
                .as_deref()
                .is_some_and(|c| c.starts_with("command_refused"))
    })
    .await;
    assert_eq!(
        faulted.cause.as_deref(),
        Some("command_refused(pause: \"Failed to execute: pause\")")
    );
    let still_at = robot_until(&cell.sim, "stopped by the ladder", still).await;
    assert_eq!(still_at.program.as_deref(), Some("cellguard_stop"));
    let v0 = refused.qd.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    // A figure for docs/benchmarks.md (run with --nocapture), not an assertion.
    #[allow(clippy::print_stderr)]
    {
        eprintln!(
            "refused pause -> standstill: {:.3} s controller time (joint speed {v0:.2} rad/s at the refusal)",
            still_at.timestamp - refused.timestamp
        );
    }
    robot_stops(&cell.sim, "still after the escalation").await;
    cell.stop().await;
}

/// Issue 10 (safety review F6): a wedged controller task (the test-only hook) must not leave
/// the robot running on a heartbeat the robot task writes by itself. The link withholds the
/// heartbeat once the controller's liveness token is older than two cycles, the controller's
/// RTDE watchdog (`watchdog_min_frequency_hz`, 5 Hz in the demo config) stops cellguard's
/// program, and the arm comes to rest and stays there. The time from the wedge to standstill
/// is a figure for docs/benchmarks.md (run with --nocapture), compared with the expected
/// liveness age + 1/f + the stop time in the message only.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wedged_controller_task_stops_the_robot_by_its_watchdog() {
    let cell = start_cell(scenario("far", FAR, ""), |t| t).await;
    let mut status = cell.daemon.status.clone();
    status_until(&mut status, "normal", |s| s.state == "normal").await;
    let moving_at = robot_until(&cell.sim, "at full speed", full_speed).await;
    let watchdog = moving_at
        .watchdog
        .clone()
        .expect("cellguard's program arms the watchdog");
    let stats = cell.daemon.robot_stats();
    // A loaded host may already have made the controller late once (a withheld heartbeat is
    // the right answer to that too): count from here.
    let withheld_before = stats.heartbeats_withheld.load(Ordering::Relaxed);

    cell.daemon.wedge_controller_for_tests();
    let wedged = cell.sim.state();
    let v0 = wedged.qd.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    // The final rest: standing still, the program stopped, and no motion for a second after
    // (a momentary zero at a waypoint, with the next program on its way, is not it).
    let deadline = tokio::time::Instant::now() + WAIT;
    let rest = loop {
        let s = robot_until(&cell.sim, "stopped by its watchdog", |s| {
            still(s) && s.runtime_state == 1
        })
        .await;
        let (_, moved) = cell.sim.wait_for(Duration::from_secs(1), moving).await;
        if !moved {
            break s;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "the robot never stayed still after the wedge"
        );
    };
    assert_eq!(
        rest.program.as_deref(),
        Some("cellguard_task"),
        "stopped by the watchdog, not by a stop program"
    );
    // The heartbeat stopped: withheld by the link, and unchanged in the controller.
    assert!(
        stats.heartbeats_withheld.load(Ordering::Relaxed) > withheld_before,
        "the link never withheld the heartbeat"
    );
    let heartbeat = rest.inputs.get(&watchdog.input).cloned();
    assert!(
        heartbeat.is_some(),
        "no heartbeat register {}",
        watchdog.input
    );
    robot_never(
        &cell.sim,
        Duration::from_secs(1),
        "had its heartbeat written or moved while the controller was wedged",
        |s| s.inputs.get(&watchdog.input) != heartbeat.as_ref() || moving(s),
    )
    .await;
    let expected = cellguard::tasks::controller::LIVENESS_MAX_AGE.as_secs_f64()
        + 1.0 / watchdog.min_frequency
        + v0 / cellguard::sim::robot::PROGRAM_STOP_DECELERATION;
    #[allow(clippy::print_stderr)]
    {
        eprintln!(
            "wedged controller -> standstill: {:.3} s controller time (expected about {expected:.3} s: \
             liveness {:.3} s + 1/f {:.3} s + stop {:.3} s from {v0:.2} rad/s)",
            rest.timestamp - wedged.timestamp,
            cellguard::tasks::controller::LIVENESS_MAX_AGE.as_secs_f64(),
            1.0 / watchdog.min_frequency,
            v0 / cellguard::sim::robot::PROGRAM_STOP_DECELERATION,
        );
    }
    cell.stop().await;
}

/// Walks in to 0.3 m from the base (the stop zone) at 8-12 s, stands there until 30 s, then
/// walks out. The tracker loses them (fresh, empty frames) from 16 to 24 s.
const LOST_CLOSE: &str = "[
  { x_m = 0.0, y_m = -4.5, t_s = 0.0 },
  { x_m = 0.0, y_m = -4.5, t_s = 8.0 },
  { x_m = 0.0, y_m = -0.3, speed_mps = 1.0 },
  { x_m = 0.0, y_m = -0.3, t_s = 30.0 },
  { x_m = 0.0, y_m = -4.5, speed_mps = 1.0 },
]";

/// What the robot did while the daemon held a ghost (issue 12), from every simulator tick.
#[derive(Debug, Default)]
struct GhostWatch {
    /// Longest run of standstill ticks while a ghost was held.
    longest_still_with_ghost: Duration,
    still_since: Option<std::time::Instant>,
    /// A state that allows motion (`normal`, `reduced_speed`) seen while a ghost was held
    /// close to the robot: the law did not count it. (A loaded machine can show `fault` for
    /// the whole loss instead of `monitored_stop`, when the camera or the robot link lags.)
    ghost_allowed_motion: Option<String>,
    /// Moving while a ghost was held, after having rested with it for a second: the robot
    /// restarted next to a person the tracker lost.
    moved_with_ghost: bool,
    /// Moving in `normal` with no ghost, after the rest with the ghost.
    moving_in_normal_after: bool,
    /// The longest a ghost had been lost for (its `lost_ms`): a ghost dropped early, before
    /// the person reappeared, shows here as a short hold.
    longest_lost_ms: u64,
}

impl GhostWatch {
    fn record(&mut self, state: &str, ghosts: usize, lost_ms: u64, robot: &SimState) {
        let now = std::time::Instant::now();
        self.longest_lost_ms = self.longest_lost_ms.max(lost_ms);
        let rested = self.longest_still_with_ghost >= Duration::from_secs(1);
        if ghosts > 0 {
            if matches!(state, "normal" | "reduced_speed") {
                self.ghost_allowed_motion
                    .get_or_insert_with(|| state.to_owned());
            }
            if still(robot) {
                let since = *self.still_since.get_or_insert(now);
                self.longest_still_with_ghost = self.longest_still_with_ghost.max(now - since);
            } else {
                self.still_since = None;
                if rested && moving(robot) {
                    self.moved_with_ghost = true;
                }
            }
        } else {
            self.still_since = None;
            if rested && state == "normal" && moving(robot) {
                self.moving_in_normal_after = true;
            }
        }
    }
}

/// Issue 12 end to end: a person walks in, the robot stops, the tracker loses them while its
/// frames stay fresh and empty (the sim camera's `lose_people`); the robot stays stopped all
/// the while (the daemon holds a ghost), and moves again only after they reappear (the tracked
/// body claims the ghost) and walk out. Asserted on what the simulated robot did at every tick.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_person_lost_by_the_tracker_keeps_the_robot_stopped_until_they_reappear_and_leave() {
    let events = "[{ kind = \"lose_people\", from_s = 16.0, to_s = 24.0 }]";
    let cell = start_cell(
        scenario_with_camera_events("lost_close", LOST_CLOSE, events),
        |t| t,
    )
    .await;
    let watch = std::sync::Mutex::new(GhostWatch::default());
    let done = AtomicBool::new(false);
    let daemon_state = cell.daemon.status.clone();
    let recorder = cell.sim.wait_for(Duration::from_secs(300), |robot| {
        let (state, ghosts, lost_ms) = {
            let s = daemon_state.borrow();
            let lost_ms = s.ghosts.iter().map(|g| g.lost_ms).max().unwrap_or(0);
            (s.state.clone(), s.ghosts.len(), lost_ms)
        };
        if let Ok(mut w) = watch.lock() {
            w.record(&state, ghosts, lost_ms, robot);
        }
        done.load(Ordering::Relaxed)
    });
    let flow = async {
        let mut status = cell.daemon.status.clone();
        let stop = event_after(&mut status, "in monitored_stop", 0, |e| {
            e.state == "monitored_stop"
        })
        .await;
        // The loss: a ghost held where they were last seen, close to the robot.
        let lost = status_until(&mut status, "holding a ghost", |s| !s.ghosts.is_empty()).await;
        let ghost = &lost.ghosts[0];
        let xy = ghost.last_position[0].hypot(ghost.last_position[1]);
        assert!(xy < 1.0, "the ghost is not where they stood: {ghost:?}");
        // They reappear (the ghost is claimed) and walk out: normal again, the robot moving.
        status_until(&mut status, "ghost claimed after the reappearance", |s| {
            s.ghosts.is_empty()
        })
        .await;
        status_until(&mut status, "back to normal after they left", |s| {
            s.state == "normal"
                && s.events
                    .iter()
                    .any(|e| e.t_ms > stop.t_ms && e.state == "normal")
        })
        .await;
        let deadline = tokio::time::Instant::now() + WAIT;
        loop {
            let summary = match watch.lock() {
                Ok(w) if w.moving_in_normal_after => break,
                Ok(w) => format!("{w:?}"),
                Err(_) => "poisoned".to_owned(),
            };
            assert!(
                tokio::time::Instant::now() < deadline,
                "the robot never moved again in normal after they left: {summary}; state \
                 changes: {}",
                history(&status.borrow())
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        done.store(true, Ordering::Relaxed);
        Arc::clone(&status.borrow())
    };
    let ((_, recorder_ran), end) = tokio::join!(recorder, flow);
    assert!(recorder_ran, "the recorder stopped before the test ended");
    {
        let w = watch.lock().expect("observations");
        let changes = history(&end);
        assert!(
            !w.moved_with_ghost,
            "the robot moved again while the person was lost: {w:?}; state changes: {changes}"
        );
        assert!(
            w.ghost_allowed_motion.is_none(),
            "a state that allows motion while the ghost was held: {w:?}; state changes: {changes}"
        );
        // Lost for 8 s of scenario time: the ghost was held until they reappeared (not dropped
        // on the way), and the robot rested most of that time with it.
        assert!(
            w.longest_lost_ms >= 6000,
            "the ghost went away before the person reappeared: {w:?}; state changes: {changes}"
        );
        assert!(
            w.longest_still_with_ghost >= Duration::from_secs(4),
            "never at rest for long with the ghost held: {w:?}; state changes: {changes}"
        );
    }
    cell.stop().await;
}

/// A person standing close to the robot: the cell holds a `monitored_stop`.
const NEAR: &str = "[{ x_m = 0.0, y_m = -0.6, t_s = 0.0 }]";

/// Issue 10 (the new user's report): a second client starts a `movej` program while the
/// daemon holds a stop (here a `monitored_stop`: a person close to the robot). The link sees a
/// program playing after the stop had taken effect, which no stop allows: its ladder replaces
/// the program with a `stopj` on the first such sample (the arm stops long before the move's
/// target and stays at rest), and it reports the foreign program to the core, which faults
/// with `stop_not_effective` (manual release: the state stays `fault` after the arm is still).
/// Before, the arm travelled the whole 1.2 rad while the state said stopped.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_foreign_program_while_the_daemon_holds_a_stop_is_stopped_at_once() {
    let cell = start_cell(scenario("near", NEAR, ""), |t| t).await;
    let mut status = cell.daemon.status.clone();
    status_until(&mut status, "in monitored_stop", |s| {
        s.state == "monitored_stop"
    })
    .await;
    robot_stops(&cell.sim, "at rest in the stop").await;
    let before = cell.sim.state();
    let program =
        "def customer():\n  movej([1.2, -1.57, 1.57, -1.57, -1.57, 0.0], a=1.4, v=1.0)\nend";
    assert_eq!(cell.sim.control(&format!("program {program}")), "ok");
    let daemon_status = cell.daemon.status.clone();
    let (rest, ok) = cell
        .sim
        .wait_for(WAIT, |s| {
            let state = daemon_status.borrow().state.clone();
            assert!(
                state == "monitored_stop" || state == "fault",
                "the daemon left its stop while a foreign program ran: {state}"
            );
            still(s) && s.program.as_deref() == Some("cellguard_stop")
        })
        .await;
    assert!(
        ok,
        "the foreign program was not replaced by a stopj: {rest:?}"
    );
    let travelled = (rest.q[0] - before.q[0]).abs();
    assert!(
        travelled < 0.3,
        "the foreign move was not stopped long before its 1.2 rad target: {travelled} rad"
    );
    let faulted = status_until(&mut status, "in fault(stop_not_effective)", |s| {
        s.events
            .iter()
            .any(|e| e.state == "fault" && e.cause.as_deref() == Some("stop_not_effective"))
    })
    .await;
    robot_stops(&cell.sim, "at rest after the foreign program").await;
    // Released only by an operator reset: still the fault with the arm at rest.
    let s = cell.daemon.status.borrow().clone();
    assert_eq!(s.state, "fault", "state changes: {}", history(&s));
    #[allow(clippy::print_stderr)]
    {
        eprintln!(
            "foreign program while the daemon holds a stop: {travelled:.4} rad travelled; state changes: {}",
            history(&faulted)
        );
    }
    cell.stop().await;
}

/// Walks in to 0.3 m from the base at 2-6 s and stays there.
const STAYS_CLOSE: &str = "[
  { x_m = 0.0, y_m = -4.5, t_s = 0.0 },
  { x_m = 0.0, y_m = -4.5, t_s = 2.0 },
  { x_m = 0.0, y_m = -0.3, speed_mps = 1.0 },
]";

/// The joint centroid of the first body the daemon shows, world frame.
fn body_centroid(s: &Status) -> Option<[f64; 3]> {
    let body = s.geometry.bodies.first()?;
    let joints: Vec<[f64; 4]> = body.joints.iter().flatten().copied().collect();
    let n = joints.len() as f64;
    (n > 0.0).then(|| {
        let sum = joints
            .iter()
            .fold([0.0; 3], |a, j| [a[0] + j[0], a[1] + j[1], a[2] + j[2]]);
        [sum[0] / n, sum[1] / n, sum[2] / n]
    })
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Issue 12 (review F11): a camera pose change on reload while someone is close to the robot.
/// The pose is restart-only: the reload (through the config directory watch, the path an
/// editor's save takes) keeps the running pose, so the person does not move in the world
/// frame, `restart_required` names the camera key, and the robot stays stopped; the rest of
/// the same reload (a larger slow distance) applies.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_camera_pose_change_on_reload_is_restart_only_while_someone_is_close() {
    let sim = start_sim();
    let scenario = scenario("pose_reload", STAYS_CLOSE, "");
    let dir = temp_dir("pose_reload");
    let path = dir.join("cellguard.toml");
    let text = config_text(&scenario, &sim.ports(), |t| t);
    std::fs::write(&path, &text).expect("write config");
    let (daemon, camera) = Box::pin(start_daemon_with_camera_at(
        &text,
        scenario,
        Some(path.clone()),
    ))
    .await;
    let cell = Cell {
        sim,
        daemon,
        camera: Some(camera),
    };
    let mut status = cell.daemon.status.clone();
    status_until(&mut status, "stopped with the person close", |s| {
        s.state == "monitored_stop" && body_centroid(s).is_some()
    })
    .await;
    robot_stops(&cell.sim, "at rest with the person close").await;
    let before = status_until(&mut status, "the person seen", |s| {
        body_centroid(s).is_some()
    })
    .await;
    let where_before = body_centroid(&before).expect("a body");
    let camera_before = before.geometry.cameras[0].position;
    let sha_before = before.config.sha256.clone();
    let slow_before = before.zones.slow_distance_m.expect("zones law");

    // The new file: the camera 0.5 m further along x (a recalibration), a slow distance 0.5 m
    // larger (a tightening, which applies at once). Saved by rename, as editors do.
    let mut table: toml::Table = toml::from_str(&text).expect("config toml");
    let camera_pose = table
        .get_mut("cameras")
        .and_then(|c| c.as_array_mut())
        .and_then(|c| c.first_mut())
        .and_then(|c| c.get_mut("pose"))
        .and_then(|p| p.as_table_mut())
        .expect("cameras[0].pose");
    let x = camera_pose
        .get("x_m")
        .and_then(toml::Value::as_float)
        .expect("x_m");
    camera_pose.insert("x_m".into(), (x + 0.5).into());
    let zones = table
        .get_mut("safety")
        .and_then(|s| s.get_mut("zones"))
        .and_then(|z| z.as_table_mut())
        .expect("safety.zones");
    zones.insert("slow_distance_m".into(), (slow_before + 0.5).into());
    let edited = dir.join("cellguard.toml.new");
    std::fs::write(&edited, toml::to_string(&table).expect("toml out")).expect("write edit");
    std::fs::rename(&edited, &path).expect("save by rename");

    let after = status_until(&mut status, "the reload applied", |s| {
        s.config.sha256 != sha_before
    })
    .await;
    assert!(
        after.config.last_reload_successful,
        "the reload failed: {:?}",
        after.config.last_reload_problems
    );
    assert!(
        after
            .config
            .restart_required
            .iter()
            .any(|k| k.contains("cameras[cam0]") && k.contains("pose")),
        "restart_required does not name the camera pose: {:?}",
        after.config.restart_required
    );
    // The rest of the reload applied: the larger slow distance.
    let slow_after = status_until(&mut status, "the new slow distance", |s| {
        s.zones
            .slow_distance_m
            .is_some_and(|d| (d - (slow_before + 0.5)).abs() < 1e-9)
    })
    .await;
    assert_eq!(
        slow_after.geometry.cameras[0].position, camera_before,
        "the dashboard shows the camera moved though the running pose is kept"
    );
    // The person stays where they were in the world frame (a moved camera would move them by
    // about 0.5 m; the jitter of a standing person is millimetres) and the robot stays stopped.
    let deadline = tokio::time::Instant::now() + Duration::from_secs(3);
    while tokio::time::Instant::now() < deadline {
        let s = Arc::clone(&status.borrow());
        if let Some(p) = body_centroid(&s) {
            assert!(
                distance(p, where_before) < 0.1,
                "the person moved in the world frame on reload: {where_before:?} -> {p:?}"
            );
        }
        assert!(
            !matches!(s.state.as_str(), "normal" | "reduced_speed"),
            "the reload released the stop: {}",
            history(&s)
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    robot_never(
        &cell.sim,
        Duration::from_secs(2),
        "moved after the reload",
        moving,
    )
    .await;
    cell.stop().await;
}
