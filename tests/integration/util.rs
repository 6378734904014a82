//! Helpers shared by the integration test modules: the repository root, per-test temporary
//! directories, a tiny blocking HTTP/1.1 client and an in-process daemon with its simulated
//! camera.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::PathBuf;
use std::time::Duration;

use cellguard::app::{Daemon, DaemonOptions};
use cellguard::config::Config;
use cellguard::sim::camera::{Scenario, SimCamera, SimCameraHandle, SimCameraOptions};
use cellguard::telemetry::LogHandle;

/// The repository root (where `Cargo.toml`, `config/` and `docs/` are).
pub(crate) fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A fresh directory under the system temp dir, unique per test tag and per process.
pub(crate) fn temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cellguard-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("create temp dir");
    dir
}

/// One HTTP/1.1 request with `Connection: close` and an empty body; returns the status code
/// (0 when the reply is not HTTP) and the body. Blocking: call it off the async runtime.
pub(crate) fn http(
    addr: SocketAddr,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
) -> (u16, String) {
    let mut stream = TcpStream::connect(addr).expect("connect http");
    stream
        .set_read_timeout(Some(Duration::from_secs(10)))
        .expect("timeout");
    let mut request = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Length: 0\r\n"
    );
    for (k, v) in headers {
        request.push_str(&format!("{k}: {v}\r\n"));
    }
    request.push_str("\r\n");
    stream.write_all(request.as_bytes()).expect("write request");
    let mut response = String::new();
    stream.read_to_string(&mut response).expect("read response");
    let code = response
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = response
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_owned())
        .unwrap_or_default();
    (code, body)
}

/// Starts the daemon in-process from a config text (logs discarded, no systemd watchdog) and a
/// simulated camera playing `scenario` into its skeleton port, with the config's token.
pub(crate) async fn start_daemon_with_camera(
    text: &str,
    scenario: Scenario,
) -> (Daemon, SimCameraHandle) {
    let config =
        Config::from_toml_str(text).unwrap_or_else(|e| panic!("{}", e.problem_lines().join("\n")));
    let token = config.sensors.token.clone();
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
        token,
    })
    .expect("sim camera starts");
    (daemon, camera)
}
