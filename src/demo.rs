//! `cellguard demo`: the simulated UR controller, simulated cameras and the daemon over
//! loopback, config and scenarios embedded, so the whole story (slow, stop, pose stop, resume)
//! runs with no typing. With `main.rs`, the only module that wires `sim` to the daemon: the
//! control path (`app`, `tasks`, `core`) never imports `sim` (`tests/integration/tidy.rs`).

use std::io::Write as _;
use std::net::SocketAddr;
use std::time::Duration;

use anyhow::Context as _;
use tokio::signal::unix::{SignalKind, signal};

use crate::app::{Daemon, DaemonOptions, runtime};
use crate::cli::{DemoArgs, Outcome};
use crate::config::Config;
use crate::core::config::ResetPolicy;
use crate::sim::camera::{Scenario, SimCamera, SimCameraOptions};
use crate::sim::robot::{SimPorts, SimRobot, SimRobotHandle, SimRobotOptions};
use crate::telemetry::{self, LogHandle};

/// The demo's config, embedded so that the binary works from any directory.
pub const DEMO_CONFIG: &str = include_str!("../config/demo.toml");

/// Rewrites a config text for a simulated cell: `[[cameras]]` become the scenario's cameras
/// (ids, joint sets, units and poses must match what the simulated cameras send), the robot
/// link points at the simulator's ports (when given), and the sensor listeners move to free
/// ports. The result is an ordinary config text, validated as
/// any other (its sha256 is what `/api/status` reports).
pub fn sim_config_text(
    base: &str,
    scenario: &Scenario,
    robot: Option<&SimPorts>,
) -> anyhow::Result<String> {
    let mut table: toml::Table = toml::from_str(base).context("base config is not TOML")?;
    if let Some(ports) = robot
        && let Some(section) = table.get_mut("robot").and_then(|r| r.as_table_mut())
    {
        section.remove("port_base");
        section.insert("host".into(), ports.rtde.ip().to_string().into());
        for (key, addr) in [
            ("rtde_port", ports.rtde),
            ("dashboard_port", ports.dashboard),
            ("script_port", ports.secondary),
        ] {
            section.insert(key.into(), toml::Value::Integer(i64::from(addr.port())));
        }
    }
    let mut cameras = Vec::new();
    for camera in &scenario.cameras {
        let pose = camera.pose.camera_to_world;
        let t = pose.translation.vector;
        let q = pose.rotation.quaternion();
        // Three frame periods plus margin, never below the documented 150 ms.
        let timeout_ms = (4.5 * 1000.0 / camera.rate_hz.max(1.0)).ceil().max(150.0);
        let mut entry = toml::Table::new();
        entry.insert("id".into(), camera.id.clone().into());
        entry.insert(
            "joint_set".into(),
            crate::perception::joints::joint_set_name(camera.joint_set).into(),
        );
        entry.insert("timeout_ms".into(), toml::Value::Integer(timeout_ms as i64));
        entry.insert("required".into(), true.into());
        entry.insert(
            "units".into(),
            if camera.millimetres { "mm" } else { "m" }.into(),
        );
        entry.insert("clock".into(), "synchronized".into());
        let mut pose_table = toml::Table::new();
        pose_table.insert("x_m".into(), t.x.into());
        pose_table.insert("y_m".into(), t.y.into());
        pose_table.insert("z_m".into(), t.z.into());
        pose_table.insert(
            "quaternion_wxyz".into(),
            toml::Value::Array(vec![q.w.into(), q.i.into(), q.j.into(), q.k.into()]),
        );
        entry.insert("pose".into(), pose_table.into());
        cameras.push(toml::Value::Table(entry));
    }
    table.insert("cameras".into(), toml::Value::Array(cameras));
    // A simulated cell keeps its latch state apart from a real one on this machine (and from
    // every other simulated cell: tests run many at once), unless the base names a directory.
    if !table.contains_key("state") {
        let mut state = toml::Table::new();
        state.insert(
            "dir".into(),
            sim_state_dir().to_string_lossy().into_owned().into(),
        );
        table.insert("state".into(), state.into());
    }
    let sensors = table
        .entry("sensors")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    if let Some(sensors) = sensors.as_table_mut() {
        sensors.insert("skeleton_listen".into(), "127.0.0.1:0".into());
        sensors.insert("depth_listen".into(), "127.0.0.1:0".into());
    }
    toml::to_string(&table).context("serializing the demo config")
}

/// `text` with `[cell] id` set to `id` (the demo's `--cell-id`).
fn with_cell_id(text: &str, id: &str) -> anyhow::Result<String> {
    let mut table: toml::Table = toml::from_str(text).context("demo config is not TOML")?;
    let cell = table
        .entry("cell")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    let Some(cell) = cell.as_table_mut() else {
        anyhow::bail!("demo config: [cell] is not a table");
    };
    cell.insert("id".into(), id.into());
    toml::to_string(&table).context("re-encoding the demo config")
}

/// The demo's default HTTP address (the spec's default port), when `--http` is not given.
pub const DEMO_HTTP: &str = "127.0.0.1:9100";

/// `cellguard demo`: sim-robot, simulated cameras and the daemon in one process, wired over
/// loopback sockets with the real protocols.
pub fn run_demo(args: &DemoArgs) -> anyhow::Result<Outcome> {
    let scenario_name = args.scenario.as_deref().unwrap_or("demo");
    let scenario = match Scenario::by_name_or_path(scenario_name) {
        Ok(scenario) => scenario,
        Err(err) => return Ok(Outcome::Usage(format!("--scenario {scenario_name}: {err}"))),
    };
    let duration = match args.duration {
        Some(secs) if !(secs.is_finite() && secs > 0.0) => {
            return Ok(Outcome::Usage(format!(
                "--duration {secs}: must be a positive number of seconds"
            )));
        }
        Some(secs) => Some(Duration::from_secs_f64(secs)),
        None => None,
    };
    let demo_config = |robot: Option<&SimPorts>| -> anyhow::Result<Config> {
        let mut text = sim_config_text(DEMO_CONFIG, &scenario, robot)?;
        if let Some(id) = &args.cell_id {
            text = with_cell_id(&text, id)?;
        }
        Config::from_toml_str(&text).map_err(|err| {
            anyhow::anyhow!(
                "the demo config is invalid: {}",
                err.problem_lines().join("; ")
            )
        })
    };
    let config = demo_config(None)?;
    if let Some(http) = args.http
        && !http.ip().is_loopback()
        && config.http.reset_token.is_none()
    {
        return Ok(Outcome::Usage(format!(
            "--http {http}: not a loopback address, and the demo config has no http.reset_token (anyone who reaches the port could acknowledge a stop)"
        )));
    }
    let log = telemetry::init(&config.logging);
    let sim = SimRobot::start(SimRobotOptions {
        model: config.robot_model_name.clone(),
        ..SimRobotOptions::default()
    })
    .context("starting the simulated UR controller")?;
    let config = demo_config(Some(&sim.ports()))?;
    let runtime = runtime()?;
    runtime.block_on(demo(config, scenario, sim, args.http, duration, log))
}

async fn demo(
    config: Config,
    scenario: Scenario,
    sim: SimRobotHandle,
    http: Option<SocketAddr>,
    duration: Option<Duration>,
    log: LogHandle,
) -> anyhow::Result<Outcome> {
    let mut sigterm = signal(SignalKind::terminate()).context("installing SIGTERM handler")?;
    let mut sigint = signal(SignalKind::interrupt()).context("installing SIGINT handler")?;
    let default_http: SocketAddr = DEMO_HTTP.parse().context("demo http address")?;
    let options = |config: Config, http_listen: SocketAddr, log: LogHandle| DaemonOptions {
        config,
        config_path: None,
        http_listen: Some(http_listen),
        log,
        systemd_watchdog: false,
    };
    let mut daemon = match Daemon::start(options(
        config.clone(),
        http.unwrap_or(default_http),
        log.clone(),
    ))
    .await
    {
        Ok(daemon) => daemon,
        // The default port may be taken (a real cellguard on this machine): use a free one.
        Err(err) if http.is_none() => {
            tracing::warn!(error = %format!("{err:#}"), "default demo port busy; using a free port");
            Daemon::start(options(
                config.clone(),
                SocketAddr::from(([127, 0, 0, 1], 0)),
                log,
            ))
            .await?
        }
        Err(err) => return Err(err),
    };
    let camera = SimCamera::start(SimCameraOptions {
        scenario: scenario.clone(),
        connect: daemon.skeleton_addr,
        depth: None,
        camera_id: None,
        token: config.sensors.token.clone(),
    })
    .map_err(|err| anyhow::anyhow!("starting the simulated cameras: {err}"))?;
    {
        let mut out = std::io::stdout().lock();
        writeln!(
            out,
            "cellguard demo: scenario {:?} ({})",
            scenario.name, scenario.description
        )?;
        // The start interlock would hold an unattended demo still, so the demo's own config
        // chooses the automatic start; the banner says so, since a real cell must not copy it.
        if config.core.safety.restart.daemon_start == ResetPolicy::Auto {
            writeln!(
                out,
                "  NOTE       this demo starts and resumes by itself ([safety.restart] in its config is \"auto\");"
            )?;
            writeln!(
                out,
                "             a real cell waits for an operator start and reset (config/cellguard.toml)"
            )?;
        }
        writeln!(out, "  dashboard  http://{}/", daemon.http_addr)?;
        writeln!(out, "  status     http://{}/api/status", daemon.http_addr)?;
        writeln!(out, "  metrics    http://{}/metrics", daemon.http_addr)?;
        writeln!(
            out,
            "  sim-robot  dashboard {} RTDE {}",
            sim.ports().dashboard,
            sim.ports().rtde
        )?;
        match duration {
            Some(d) => writeln!(
                out,
                "  exits after {:.1} s (Ctrl-C to stop earlier)",
                d.as_secs_f64()
            )?,
            None => writeln!(out, "  Ctrl-C to stop")?,
        }
        out.flush()?;
    }
    let timer = async {
        match duration {
            Some(d) => tokio::time::sleep(d).await,
            None => std::future::pending().await,
        }
    };
    let early = tokio::select! {
        _ = sigterm.recv() => None,
        _ = sigint.recv() => None,
        () = timer => None,
        result = daemon.finished() => Some(result),
    };
    // The robot is stopped first (the daemon's final command), then the cameras and the
    // simulated controller go away.
    let result = match early {
        Some(result) => result,
        None => {
            daemon.request_shutdown();
            daemon.finished().await
        }
    };
    camera.stop().await;
    let _ = tokio::task::spawn_blocking(move || sim.shutdown()).await;
    result.map(|()| Outcome::Ok)
}

/// A fresh state directory for one simulated cell: under the temp dir, unique per process and
/// call.
fn sim_state_dir() -> std::path::PathBuf {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    std::env::temp_dir().join(format!("cellguard-sim-state-{}-{n}", std::process::id()))
}
