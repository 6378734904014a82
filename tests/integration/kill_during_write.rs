//! "Nothing lost": the real `cellguard run` is killed with SIGKILL at random moments while it
//! writes flight recordings (asked for over and over with SIGUSR1), and every file it leaves
//! must be complete or absent: each `cellguard-*.ndjson` parses as a whole recording ending in
//! a newline, a temporary from the interrupted write is never mistaken for a recording, and
//! the next start removes it. The kill count is 200 (`CELLGUARD_KILLS` overrides it); the
//! seed is printed so a failure can be replayed with `CELLGUARD_KILL_SEED`.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Write as _};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant, SystemTime};

use cellguard::demo::{DEMO_CONFIG, sim_config_text};
use cellguard::recording::Recording;
use cellguard::sim::camera::Scenario;
use cellguard::sim::robot::{SimRobot, SimRobotOptions};

const WAIT: Duration = Duration::from_secs(40);

/// xorshift64*: the kill moments only need to be spread out and replayable.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

fn scenario() -> Scenario {
    let text = r#"
name = "kill"
description = "one camera that never connects: the daemon holds the robot stopped"
duration_s = 60.0
loop = false

[[cameras]]
id = "cam0"
rate_hz = 30
joint_set = "kinect_v2_25"
pose = { x_m = 2.5, y_m = 1.0, z_m = 2.2, alpha_deg = 113.429, beta_deg = -37.403, gamma_deg = -165.254 }

[[people]]
id = 1
height_m = 1.75
waypoints = [{ x_m = 0.0, y_m = -3.0, t_s = 0.0 }]
"#;
    Scenario::from_toml_str(text, "kill").unwrap_or_else(|e| panic!("scenario: {e}"))
}

fn set_key(text: &str, section: &str, key: &str, value: toml::Value) -> String {
    let mut table: toml::Table = toml::from_str(text).expect("config is TOML");
    table
        .entry(section)
        .or_insert_with(|| toml::Value::Table(toml::Table::new()))
        .as_table_mut()
        .expect("section is a table")
        .insert(key.to_owned(), value);
    toml::to_string(&table).expect("serialize")
}

/// Starts `cellguard run` and returns once it logged "cellguard ready".
fn spawn(config: &Path) -> Child {
    let mut child = Command::new(env!("CARGO_BIN_EXE_cellguard"))
        .arg("run")
        .arg("--config")
        .arg(config)
        .env("RUST_LOG", "info")
        .env_remove("NOTIFY_SOCKET")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn cellguard");
    let stderr = child.stderr.take().expect("stderr");
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if line.contains("cellguard ready") {
                let _ = ready_tx.send(());
            }
        }
    });
    if ready_rx.recv_timeout(WAIT).is_err() {
        let _ = child.kill();
        panic!("cellguard did not report ready");
    }
    child
}

fn signal(child: &Child, name: &str) {
    // The child may already be gone (killed), which is fine here.
    let _ = Command::new("kill")
        .arg(format!("-{name}"))
        .arg(child.id().to_string())
        .status();
}

#[derive(Debug, Default)]
struct Check {
    recordings: usize,
    temporaries: usize,
}

/// Every recording in `dir` must parse completely; counts them and the temporaries. A file
/// already verified with the same length and modification time is not parsed again (the
/// directory grows by hundreds of recordings; a rewrite in place would change both).
fn check_dir(dir: &Path, verified: &mut BTreeMap<String, (u64, SystemTime)>) -> Check {
    let mut check = Check::default();
    for entry in std::fs::read_dir(dir)
        .expect("read recordings dir")
        .flatten()
    {
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') && name.ends_with(".tmp") {
            check.temporaries += 1;
            continue;
        }
        assert!(
            name.starts_with("cellguard-") && name.ends_with(".ndjson"),
            "unexpected file {name}"
        );
        let meta = entry.metadata().expect("stat recording");
        let stamp = (meta.len(), meta.modified().expect("mtime"));
        check.recordings += 1;
        if verified.get(&name) == Some(&stamp) {
            continue;
        }
        let bytes = std::fs::read(entry.path()).expect("read recording");
        assert!(
            bytes.ends_with(b"\n"),
            "{name}: truncated ({} bytes, no final newline)",
            bytes.len()
        );
        let text = std::str::from_utf8(&bytes).unwrap_or_else(|e| panic!("{name}: not UTF-8: {e}"));
        let recording =
            Recording::parse(text).unwrap_or_else(|e| panic!("{name}: corrupt recording: {e}"));
        assert_eq!(recording.header.reason, "request", "{name}");
        verified.insert(name, stamp);
    }
    check
}

#[test]
fn sigkill_during_recording_writes_leaves_every_file_complete_or_absent() {
    let kills: u64 = std::env::var("CELLGUARD_KILLS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(200);
    let seed = std::env::var("CELLGUARD_KILL_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(1, |d| d.as_nanos() as u64)
                | 1
        });
    // The seed goes to stderr (shown when the test fails) so that a failure can be replayed.
    let mut err = std::io::stderr();
    let _ = writeln!(
        err,
        "kill_during_write: {kills} kills, CELLGUARD_KILL_SEED={seed}"
    );
    let mut rng = Rng(seed);

    let base = crate::util::temp_dir("kill-during-write");
    let recordings = base.join("recordings");
    std::fs::create_dir_all(&recordings).expect("create dir");

    // The robot samples at 500 Hz fill the recorder, so every request has something to write.
    let sim = SimRobot::start(SimRobotOptions::default()).expect("sim-robot starts");
    let mut text = sim_config_text(DEMO_CONFIG, &scenario(), Some(&sim.ports())).expect("config");
    text = set_key(&text, "http", "listen", "127.0.0.1:0".into());
    text = set_key(&text, "recording", "enabled", true.into());
    text = set_key(
        &text,
        "recording",
        "dir",
        recordings.to_string_lossy().into_owned().into(),
    );
    text = set_key(&text, "recording", "max_files", 1000.into());
    let config = base.join("cellguard.toml");
    std::fs::write(&config, &text).expect("write config");

    let (mut during_write, mut total_recordings) = (0usize, 0usize);
    let mut verified = BTreeMap::new();
    let started = Instant::now();
    for _ in 0..kills {
        let child = spawn(&config);
        // The previous run's interrupted temporary is gone once the daemon started.
        assert_eq!(
            check_dir(&recordings, &mut verified).temporaries,
            0,
            "stale temporary kept"
        );
        // Requests every few milliseconds keep a writer busy; the kill lands at a random
        // moment among them.
        let deadline = Instant::now() + Duration::from_millis(30 + rng.below(400));
        while Instant::now() < deadline {
            signal(&child, "USR1");
            std::thread::sleep(Duration::from_millis(1 + rng.below(8)));
        }
        let mut child = child;
        let _ = child.kill();
        let _ = child.wait();
        let check = check_dir(&recordings, &mut verified);
        during_write += usize::from(check.temporaries > 0);
        total_recordings = check.recordings;
    }
    let _ = writeln!(
        err,
        "kill_during_write: {kills} kills in {:.1} s, {during_write} during a write (a temporary \
         left), {total_recordings} complete recordings, none corrupt",
        started.elapsed().as_secs_f64()
    );
    // The test must really interrupt writes, or it proves nothing.
    assert!(
        during_write > 0,
        "no kill landed during a write: the test did not exercise what it claims"
    );
    assert!(total_recordings > 0, "no recording was ever completed");
    sim.shutdown();
    let _ = std::fs::remove_dir_all(&base);
}
