//! End-to-end decision latency: skeleton frame received on the daemon's socket → resulting
//! robot command written to the robot link, read from `cellguard_decision_latency_seconds`.
//!
//! Setup: the daemon in-process (its own 2-worker runtime, as `cellguard run`), sim-robot on its
//! own thread at 500 Hz RTDE (controller 5.x), two simulated cameras at 30 Hz on a third thread,
//! all over loopback with the real protocols. A person walks to and fro inside the slow zone so
//! that almost every frame changes the allowed speed and therefore produces a command.
//!
//! Run: `cargo bench --bench e2e_latency` (env `CELLGUARD_BENCH_SECS`, default 60). Not a
//! criterion loop: the figure is the daemon's own histogram, as an operator would read it.

use std::io::Write;
use std::sync::Arc;
use std::time::Duration;

use cellguard::app::{Daemon, DaemonOptions};
use cellguard::config::Config;
use cellguard::demo::{DEMO_CONFIG, sim_config_text};
use cellguard::metrics::DECISION_LATENCY_BUCKETS;
use cellguard::sim::camera::{Scenario, SimCamera, SimCameraOptions};
use cellguard::sim::robot::{SimRobot, SimRobotOptions};
use cellguard::telemetry::LogHandle;

fn scenario() -> Scenario {
    let one = r#"
name = "bench"
description = "two cameras, a person pacing in the slow zone"
duration_s = 6.0
loop = true
[[cameras]]
id = "cam0"
rate_hz = 30
joint_set = "kinect_v2_25"
pose = { x_m = 2.5, y_m = 1.0, z_m = 2.2, alpha_deg = 113.429, beta_deg = -37.403, gamma_deg = -165.254 }
[[people]]
id = 1
waypoints = [
  { x_m = 0.0, y_m = -2.0, t_s = 0.0 },
  { x_m = 0.0, y_m = -1.3, t_s = 3.0 },
  { x_m = 0.0, y_m = -2.0, t_s = 6.0 },
]
"#;
    let first = Scenario::from_toml_str(one, "bench").expect("bench scenario");
    // The second camera mirrors the first across the x = 0 plane: M R M with M = diag(-1, 1, 1)
    // is the quaternion (w, x, -y, -z).
    let pose = first.cameras[0].pose.camera_to_world;
    let q = pose.rotation.quaternion();
    let t = pose.translation.vector;
    let second = format!(
        "[[cameras]]\nid = \"cam1\"\nrate_hz = 30\njoint_set = \"kinect_v2_25\"\n\
         pose = {{ x_m = {}, y_m = {}, z_m = {}, quaternion_wxyz = [{}, {}, {}, {}] }}\n",
        -t.x, t.y, t.z, q.w, q.i, -q.j, -q.k
    );
    let text = one.replace("[[people]]", &format!("{second}[[people]]"));
    Scenario::from_toml_str(&text, "bench").expect("two-camera bench scenario")
}

/// `(le, cumulative count)` of the decision latency histogram.
fn buckets(text: &str) -> Vec<(f64, f64)> {
    text.lines()
        .filter_map(|l| l.strip_prefix("cellguard_decision_latency_seconds_bucket{le=\""))
        .filter_map(|rest| {
            let (le, value) = rest.split_once("\"} ")?;
            let le = if le == "+Inf" {
                f64::INFINITY
            } else {
                le.parse().ok()?
            };
            Some((le, value.trim().parse().ok()?))
        })
        .collect()
}

fn quantile(b: &[(f64, f64)], q: f64) -> f64 {
    let total = b.last().map_or(0.0, |x| x.1);
    let rank = q * total;
    let mut lower = (0.0, 0.0);
    for &(le, cum) in b {
        if cum >= rank {
            if le.is_infinite() {
                return lower.0;
            }
            let span = cum - lower.1;
            let frac = if span > 0.0 {
                (rank - lower.1) / span
            } else {
                1.0
            };
            return lower.0 + frac * (le - lower.0);
        }
        lower = (le, cum);
    }
    f64::NAN
}

fn main() -> std::io::Result<()> {
    let secs: f64 = std::env::var("CELLGUARD_BENCH_SECS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60.0);
    let scenario = scenario();
    let sim = SimRobot::start(SimRobotOptions::default()).expect("sim-robot");
    let text = sim_config_text(DEMO_CONFIG, &scenario, Some(&sim.ports()))
        .expect("config")
        .replace("127.0.0.1:9100", "127.0.0.1:0");
    let config = Config::from_toml_str(&text).expect("valid config");
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    let daemon = runtime
        .block_on(Daemon::start(DaemonOptions {
            config,
            config_path: None,
            http_listen: None,
            log: LogHandle::inert(),
            systemd_watchdog: false,
        }))
        .expect("daemon");
    let metrics = Arc::clone(&daemon.metrics);
    let skeleton = daemon.skeleton_addr;
    let cameras = std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .expect("camera runtime");
        rt.block_on(async {
            let handle = SimCamera::start(SimCameraOptions {
                scenario,
                connect: skeleton,
                depth: None,
                camera_id: None,
                token: None,
            })
            .expect("cameras");
            tokio::time::sleep(Duration::from_secs_f64(secs + 5.0)).await;
            let sent = handle.frames_sent();
            handle.stop().await;
            sent
        })
    });
    // Warm-up: connections, startup, the first ramp.
    std::thread::sleep(Duration::from_secs(4));
    let before = buckets(&metrics.encode());
    std::thread::sleep(Duration::from_secs_f64(secs));
    let after_text = metrics.encode();
    let after = buckets(&after_text);
    let delta: Vec<(f64, f64)> = after
        .iter()
        .zip(before.iter().chain(std::iter::repeat(&(0.0, 0.0))))
        .map(|(a, b)| (a.0, a.1 - b.1))
        .collect();
    let count = delta.last().map_or(0.0, |x| x.1);
    let max_bound = delta
        .iter()
        .find(|(_, cum)| *cum >= count)
        .map_or(f64::NAN, |(le, _)| *le);
    let frames: f64 = after_text
        .lines()
        .filter(|l| l.starts_with("cellguard_frames_total{"))
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .sum();
    let state = daemon.status.borrow().state.clone();
    runtime.block_on(async {
        daemon.request_shutdown();
        let _ = daemon.wait().await;
    });
    let sent = cameras.join().unwrap_or(0);
    sim.shutdown();
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "e2e decision latency over {secs:.0} s (two cameras at 30 Hz, RTDE 500 Hz)"
    )?;
    writeln!(
        out,
        "  decisions with a command: {count:.0} ({:.1}/s)",
        count / secs
    )?;
    writeln!(
        out,
        "  camera frames accepted since start: {frames:.0} (sent {sent})"
    )?;
    writeln!(out, "  state at the end: {state}")?;
    writeln!(out, "  p50 {:.3} ms", quantile(&delta, 0.50) * 1e3)?;
    writeln!(out, "  p99 {:.3} ms", quantile(&delta, 0.99) * 1e3)?;
    writeln!(
        out,
        "  max <= {:.3} ms (upper bound of the highest non-empty bucket; buckets {:?} s)",
        max_bound * 1e3,
        DECISION_LATENCY_BUCKETS
    )?;
    Ok(())
}
